"""Bad input gets a clear message (and nothing is written)."""

import os

import numpy as np
import pytest

from addon.core import (BuildSettings, CacheError, Grid, InputError, MemoryBudgetError, Mesh, build_cache,
                        estimate)
from addon.core.primitives import uv_sphere

BOX = (np.array([-4.0, -4.0, -3.0]), np.array([4.0, 4.0, 3.0]))


def _tri(**kw):
    return dict(vertices=np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), triangles=np.array([[0, 1, 2]]), **kw)


def test_mesh_validation():
    with pytest.raises(InputError, match="NaN"):
        Mesh(np.array([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="degenerate"):
        Mesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]), name="flat")
    with pytest.raises(InputError, match="does not exist"):
        Mesh(np.zeros((3, 3)) + np.eye(3), np.array([[0, 1, 5]]))
    with pytest.raises(InputError, match="normals"):
        Mesh(**_tri(normals=np.ones((2, 3))))
    assert Mesh(**_tri()).corner_normals.shape == (1, 3, 3)


def test_grid_validation():
    with pytest.raises(InputError, match="no extent"):
        Grid([0, 0, 0], [0, 1, 1], (2, 2, 2))
    with pytest.raises(InputError, match="node count along x must be from 1"):
        Grid([0, 0, 0], [1, 1, 1], (0, 2, 2))
    g = Grid([0, 0, 0], [1, 1, 1], (2, 2, 1))
    cell = g.locate([0.5, 0.5, 7.0])
    assert abs(cell.weights.sum() - 1) < 1e-12 and cell.inside  # a flat axis takes any height
    assert not g.locate([2.0, 0.5, 0.5]).inside


def test_no_reflector(tmp_path):
    with pytest.raises(InputError, match="no reflector"):
        build_cache([], [], Grid([2, 0, 0], [3, 1, 1], (2, 2, 2)), path=tmp_path / "c", box=BOX)
    assert not (tmp_path / "c").exists()


def test_location_inside_a_closed_reflector(tmp_path):
    ball = uv_sphere([0, 0, 0], 1.0, 32, 16, name="ball")
    with pytest.raises(InputError, match="inside reflector 'ball'"):
        build_cache([ball], [], Grid([-0.2, -0.2, -0.2], [2.5, 0.2, 0.2], (3, 2, 2)), BuildSettings(ray_map=32),
                    tmp_path / "c", box=BOX)


def test_grid_too_large(tmp_path):
    ball = uv_sphere([0, 0, 0], 1.0, 32, 16)
    with pytest.raises(MemoryBudgetError, match="sampling locations"):
        build_cache([ball], [], Grid([2, -1, -1], [3, 1, 1], (100, 100, 100)), path=tmp_path / "c", box=BOX)
    huge = estimate(Grid([2, -1, -1], [3, 1, 1], (40, 40, 40)), BuildSettings(ray_map=1024, bounces=4), 8)
    assert huge.disk_bytes > 1e12
    with pytest.raises(MemoryBudgetError, match="GB"):
        build_cache([ball] * 8, [], Grid([2, -1, -1], [3, 1, 1], (40, 40, 40)), BuildSettings(ray_map=1024, bounces=4),
                    tmp_path / "c", box=BOX)


def test_read_only_folder(tmp_path):
    ball = uv_sphere([0, 0, 0], 1.0, 32, 16)
    if os.geteuid() == 0:  # root writes anywhere but into a read-only file system
        target = "/proc/reflmorph_test.reflmorph"
    else:
        os.chmod(tmp_path, 0o555)
        target = tmp_path / "c"
    with pytest.raises(CacheError, match="cannot create cache folder|read-only"):
        build_cache([ball], [], Grid([2, -1, -1], [3, 1, 1], (2, 2, 2)), BuildSettings(ray_map=32), target, box=BOX)


def test_location_too_close_to_a_reflector(tmp_path):
    wall = Mesh(np.array([[0, -5, -5], [0, 5, -5], [0, 5, 5], [0, -5, 5.0]]), np.array([[0, 1, 2], [0, 2, 3]]), name="wall")
    with pytest.raises(InputError, match="surrounds"):
        build_cache([wall], [], Grid([0.05, -0.1, -0.1], [0.2, 0.1, 0.1], (2, 2, 2)), BuildSettings(ray_map=32),
                    tmp_path / "c", box=(np.array([-1, -6, -6.0]), np.array([2, 6, 6.0])))
