"""The cache on disk: round trip, resume after a kill, stale and corrupt files, shards, no pickle."""

import json
import threading
import zipfile

import numpy as np
import pytest

from addon.core import (BuildCancelled, BuildSettings, CacheError, CorruptCacheError, Grid, StaleCacheError,
                        build_cache, inputs_hash, load_cache, merge_shards)
from addon.core.cachefile import location_name
from addon.core.primitives import uv_sphere

SETTINGS = BuildSettings(ray_map=64)
BOX = (np.array([-4.0, -4.0, -3.0]), np.array([4.0, 4.0, 3.0]))
GRID = Grid([2.5, -0.5, 0.0], [3.0, 0.5, 0.5], (2, 3, 2))


def _mirror(shift=0.0):
    return uv_sphere([shift, 0, 0], 1.0, 48, 24, name="ball")


def _build(path, **kw):
    return build_cache([_mirror()], [], GRID, SETTINGS, path, box=BOX, workers=2, **kw)


def _points():
    rng = np.random.default_rng(2)
    d = rng.normal(size=(3000, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.5, 3, (3000, 1))


def _same(a, b):
    for p, q in zip(a, b):
        assert p.layer == q.layer
        assert np.array_equal(p.valid, q.valid)
        assert np.array_equal(p.reflection_point[p.valid], q.reflection_point[q.valid])


def test_round_trip_and_manifest(tmp_path):
    built = _build(tmp_path / "c")
    loaded = load_cache(tmp_path / "c")
    P = _points()
    _same(built.morph(P, [2.7, 0.1, 0.2]), loaded.morph(P, [2.7, 0.1, 0.2]))
    _same(built.project(P, 5), loaded.project(P, 5))
    manifest = json.loads((tmp_path / "c" / "manifest.json").read_text())
    assert manifest["inputs"] == inputs_hash([_mirror()], GRID, SETTINGS, BOX)
    assert len(manifest["locations"]) == GRID.count
    assert manifest["stats"]["rays_per_leaf_avg"] > 0


def test_files_load_without_pickle(tmp_path):
    _build(tmp_path / "c")
    for k in range(GRID.count):
        with np.load(tmp_path / "c" / location_name(k), allow_pickle=False) as z:
            for name in z.files:
                assert z[name].dtype != object


def test_cancel_then_resume(tmp_path):
    stop = threading.Event()
    seen = []

    def progress(done, total, eta):
        seen.append(done)
        if done >= 4:
            stop.set()

    with pytest.raises(BuildCancelled, match="resumes"):
        _build(tmp_path / "c", progress=progress, cancel=stop)
    kept = sorted(p.name for p in (tmp_path / "c").glob("loc_*.npz"))
    assert 4 <= len(kept) < GRID.count
    with pytest.raises(CacheError, match="resume the build"):
        load_cache(tmp_path / "c")
    # A kill mid-write leaves a temporary and perhaps a truncated file: resume redoes only those.
    (tmp_path / "c" / ".tmp_abc.npz").write_bytes(b"partial")
    victim = tmp_path / "c" / kept[0]
    victim.write_bytes(victim.read_bytes()[:1000])
    starts = []
    cache = _build(tmp_path / "c", progress=lambda d, t, e: starts.append(d))
    assert starts[0] == len(kept) - 1  # the truncated file is rebuilt, the others kept
    _same(cache.project(_points(), 0), _build(tmp_path / "fresh").project(_points(), 0))


def test_stale_when_the_mirror_moves(tmp_path):
    cache = _build(tmp_path / "c")
    moved = inputs_hash([_mirror(0.01)], GRID, SETTINGS, BOX)
    assert cache.is_stale(moved)
    assert not cache.is_stale(inputs_hash([_mirror()], GRID, SETTINGS, BOX))
    with pytest.raises(StaleCacheError, match="rebuild"):
        load_cache(tmp_path / "c", expect_inputs=moved)
    other = inputs_hash([_mirror()], GRID, BuildSettings(ray_map=128), BOX)
    assert cache.is_stale(other)


def test_corrupt_files_are_named(tmp_path):
    _build(tmp_path / "c")
    f = tmp_path / "c" / location_name(3)
    data = bytearray(f.read_bytes())
    f.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(CorruptCacheError, match=location_name(3)):
        load_cache(tmp_path / "c")
    # Same size, garbled content: the zip checksum catches it when the location is read.
    data[len(data) // 2: len(data) // 2 + 64] = b"\0" * 64
    f.write_bytes(bytes(data))
    cache = load_cache(tmp_path / "c")
    with pytest.raises(CorruptCacheError, match=location_name(3)):
        cache.project(_points(), 3)
    (tmp_path / "c" / "manifest.json").write_text("{not json")
    with pytest.raises(CorruptCacheError, match="manifest.json"):
        load_cache(tmp_path / "c")


def test_missing_cache_and_old_format(tmp_path):
    with pytest.raises(CacheError, match="build the cache"):
        load_cache(tmp_path / "nothing")
    _build(tmp_path / "c")
    m = json.loads((tmp_path / "c" / "manifest.json").read_text())
    m["version"] = 999
    (tmp_path / "c" / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(CorruptCacheError, match="version"):
        load_cache(tmp_path / "c")


def test_shards_merge_to_the_same_cache(tmp_path):
    for i in range(3):
        assert _build(tmp_path / "farm", shard=(i, 3)) is None
    merged = merge_shards(tmp_path / "farm")
    whole = _build(tmp_path / "whole")
    P = _points()
    _same(merged.morph(P, [2.8, -0.2, 0.3]), whole.morph(P, [2.8, -0.2, 0.3]))
    a = json.loads((tmp_path / "farm" / "manifest.json").read_text())
    b = json.loads((tmp_path / "whole" / "manifest.json").read_text())
    strip = lambda m: [{k: v for k, v in e.items() if k != "seconds"} for e in m["locations"]]  # noqa: E731
    assert strip(a) == strip(b) and a["inputs"] == b["inputs"]
    merge_shards(tmp_path / "farm")
    assert json.loads((tmp_path / "farm" / "manifest.json").read_text()) == a  # deterministic
    with zipfile.ZipFile(tmp_path / "farm" / location_name(0)) as z:
        assert z.testzip() is None


def test_prefetch_loads_the_neighbouring_cells(tmp_path):
    cache = _build(tmp_path / "c")
    fresh = load_cache(tmp_path / "c")
    cell = fresh.locate([2.6, -0.4, 0.1])
    around = fresh.neighbours(cell)
    assert around and not set(around) & set(cell.corners.tolist())
    assert len(around) + len(set(cell.corners.tolist())) == GRID.count  # a 2x3x2 grid: all of it
    seen = []
    fresh.prefetch(around, seen.append).result(timeout=60)
    assert sorted(p.rays.eye.tolist() for p in seen) == sorted(GRID.locations()[around].tolist())
    assert all(fresh.location(i) is p for i, p in zip(around, seen))  # kept, not read again


def test_the_cell_ahead_of_a_moving_eye():
    eye = np.array([2.6, -0.4, 0.1])  # cell (0, 0, 0) of the 2x3x2 grid: one cell along x and z, two along y
    assert GRID.ahead(eye, [0.0, 0.01, 0.0]) == (0, 1, 0)
    assert GRID.ahead(eye, [0.0, 0.01, 0.002]) == (0, 1, 0)  # reaches the y face first
    assert GRID.ahead([2.6, 0.1, 0.1], [0.0, -0.01, 0.0]) == (0, 0, 0)
    assert GRID.ahead(eye, [0.0, -0.01, 0.0]) is None  # leaves the grid
    assert GRID.ahead(eye, [0.01, 0.0, 0.0]) is None  # no second cell along x
    assert GRID.ahead(eye, [0.0, 0.0, 0.0]) is None


def test_static_points_projected_ahead_in_the_background(tmp_path):
    cache = _build(tmp_path / "c")
    P = _points()
    ahead = cache.static(P)
    futures = ahead.prefetch([3, 4, 4])
    assert len(futures) == 2
    for f in futures:
        f.result(timeout=60)
    assert ahead.prefetch([3, 4]) == []  # done: nothing to do again
    on_demand = cache.static(P)
    for i in (3, 4):
        assert ahead.at(i) is ahead.at(i)  # kept
        for p, q in zip(ahead.at(i), on_demand.at(i)):
            assert np.array_equal(p.valid, q.valid)
            assert np.allclose(p.reflection_point[p.valid], q.reflection_point[q.valid], atol=1e-6)
