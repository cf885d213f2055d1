"""Static objects made ready once per cache: culled by the reach grid (never a triangle a mirror
shows), refined, kept beside the cache and reused; a damaged kept file is made again."""

import json

import numpy as np
import pytest

from addon.core import BuildSettings, Grid, build_cache, cachefile
from addon.core.primitives import quad
from addon.core.derived import FOLDER
from addon.core.reach import RESOLUTION, Reach, occupied
from addon.core.refinement import Refinements, _max_edge, _views, refine
from addon.core.subdivision import BOUNDARY_PIXELS
from addon.core.subdivision import ReflectedMesh, chunked


def _triangles(lo, hi, n, size, seed=0):
    """n small random triangles in the box lo..hi, as one mesh."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(lo, hi, (n, 1, 3))
    P = (centres + rng.uniform(-size, size, (n, 3, 3))).reshape(-1, 3)
    T = np.arange(3 * n).reshape(-1, 3)
    return ReflectedMesh(P, T, {"normal": np.tile([0.0, 0.0, 1.0], (len(P), 1)), "uv": np.zeros((len(P), 2))})


@pytest.fixture(scope="module")
def small_mirror_cache(tmp_path_factory, sphere_scene):
    """A 2 x 2 plane mirror facing the sphere scene's grid: most of the box sees no mirror."""
    mirror = quad([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], name="wall")
    return build_cache([mirror], [], sphere_scene.grid(), BuildSettings(ray_map=128),
                       tmp_path_factory.mktemp("c") / "wall.reflmorph", box=sphere_scene.box)


@pytest.mark.parametrize("mirror", ["sphere", "small plane"])
def test_reach_culls_no_triangle_any_location_shows(sphere_cache, small_mirror_cache, mirror):
    cache = sphere_cache if mirror == "sphere" else small_mirror_cache
    lo, hi = cache.box
    mesh = _triangles(lo, hi, 20_000, 0.02)
    reach = Reach.of(cache.box, (cache.location(i).octree for i in range(cache.grid.count)))
    shown = reach.shown(mesh.positions, mesh.triangles)
    seen = np.zeros(len(mesh.positions), bool)
    for i in range(cache.grid.count):
        for p in cache.project(mesh.positions, i):
            seen |= p.valid
    visible = seen[mesh.triangles].any(axis=1)
    assert visible.sum() > 500
    assert shown[visible].all()  # conservative: nothing a location shows is culled
    if mirror == "sphere":
        assert visible.mean() > 0.9  # a sphere shows almost all of its box: nothing to cull
    else:
        # The small mirror shows a frustum of the box: most of the rest is culled.
        assert visible.mean() < 0.2 and (~shown).mean() > 0.4, ((~shown).mean(), visible.mean())


def test_a_leaf_marks_its_voxels(sphere_cache):
    octree = sphere_cache.location(0).octree
    voxels = occupied(octree)
    assert voxels.shape == (RESOLUTION,) * 3 and voxels.any()
    # Every seed's start lies in a marked voxel (the mirror, where every reflected ray starts).
    projector = sphere_cache.location(0)
    starts = projector.seed_table[:3].T.astype(np.float64)
    f = np.floor((starts - octree.lo) / (octree.hi - octree.lo) * RESOLUTION).astype(int)
    f = np.clip(f, 0, RESOLUTION - 1)
    assert voxels[f[:, 0], f[:, 1], f[:, 2]].mean() > 0.99


def test_refinement_kept_and_reused(small_mirror_cache):
    cache = small_mirror_cache
    lo, hi = cache.box
    floor = _triangles(lo, hi, 500, 0.08, seed=1)
    first = Refinements(cache).get(floor, 1)
    again = Refinements(cache).get(floor, 1)  # a new session: from the cache folder
    assert not first.reused and again.reused
    assert first.culled == again.culled > 0
    for a, b in ((first.mesh.positions, again.mesh.positions), (first.mesh.triangles, again.mesh.triangles),
                 (first.mesh.attributes["normal"], again.mesh.attributes["normal"]), (first.mesh.labels, again.mesh.labels)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    # Refinement split what the mirror shows: more triangles than the ones kept from culling.
    assert len(first.mesh.triangles) > 500 - first.culled
    moved = ReflectedMesh(floor.positions + [0.0, 0.0, 0.01], floor.triangles, floor.attributes)
    assert not Refinements(cache).get(moved, 1).reused  # keyed by the geometry


def test_a_kept_refinement_is_found_by_its_source_without_making_the_triangles(small_mirror_cache):
    """Keyed by a digest of what the triangles are made from (a warm start of a big scene reads
    the mesh and loads its refinement, nothing else): the function making them runs only when
    nothing is kept, and the answer is the one refining them gives."""
    cache = small_mirror_cache
    lo, hi = cache.box
    floor = _triangles(lo, hi, 400, 0.08, seed=5)
    made = []

    def make():
        made.append(1)
        return floor

    first = Refinements(cache).get(make, 1, source="floor, as read")
    again = Refinements(cache).get(make, 1, source="floor, as read")
    assert made == [1] and not first.reused and again.reused
    assert np.array_equal(first.mesh.positions, again.mesh.positions)
    assert np.array_equal(first.mesh.triangles, Refinements(cache).get(floor, 1).mesh.triangles)
    assert not Refinements(cache).get(make, 1, source="floor, moved").reused and made == [1, 1]


def test_refine_of_the_kept_triangles_is_the_same_as_refining_all(sphere_cache):
    """Culling drops only triangles no view shows: refining after it gives what refining
    everything gives, less the culled triangles' own."""
    cache = sphere_cache
    lo, hi = cache.box
    mesh = _triangles(lo, hi, 300, 0.05, seed=3)
    done = Refinements(cache).get(mesh, 1)
    full = refine(cache, mesh)
    assert len(done.mesh.triangles) == len(full.triangles) - done.culled


@pytest.mark.parametrize("damage", ["truncated", "garbage", "labels", "indices", "nan", "other key"])
def test_a_damaged_kept_refinement_is_made_again(sphere_cache, damage, capsys):
    cache = sphere_cache
    lo, hi = cache.box
    mesh = _triangles(lo, hi, 200, 0.2, seed=2)
    first = Refinements(cache).get(mesh, 1)
    path = max((cache.folder / FOLDER).glob("refined_*.npz"), key=lambda p: p.stat().st_mtime_ns)
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:-100])
    elif damage == "garbage":
        path.write_bytes(b"\x00" * path.stat().st_size)
    else:
        # A well-formed file with wrong values: the checks, not the zip reader, must refuse it.
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files if k != "meta"}
            meta = json.loads(str(z["meta"]))
        if damage == "labels":
            arrays["labels"][-1] = 7
        elif damage == "indices":
            arrays["triangles"][0, 0] = len(arrays["positions"])
        elif damage == "nan":
            arrays["positions"][0, 0] = np.nan
        else:
            meta["key"] = "0" * 64
        cachefile.write_location(path, arrays, meta)
    capsys.readouterr()
    again = Refinements(cache).get(mesh, 1)
    assert not again.reused
    assert np.array_equal(again.mesh.triangles, first.mesh.triangles)
    out = capsys.readouterr().out
    assert "is computed again" in out and out.count("\n") == 1, out
    assert Refinements(cache).get(mesh, 1).reused  # written again, whole


@pytest.fixture(scope="module")
def bowl_cache(tmp_path_factory):
    """The inside of a hemispherical bowl seen from above: folds and caustics inside it."""
    from test_charts import _hemisphere_inside

    box = (np.array([-4.0, -4.0, -2.0]), np.array([4.0, 4.0, 6.0]))
    grid = Grid([0.2, 0.0, 3.8], [0.4, 0.2, 4.0], (2, 2, 2))
    return build_cache([_hemisphere_inside()], [], grid, BuildSettings(ray_map=128, bounces=1),
                       tmp_path_factory.mktemp("c") / "bowl.reflmorph", box=box)


@pytest.mark.parametrize("mirror", ["sphere", "bowl"])
def test_the_spacing_bound_is_below_every_footprint_the_probes_see(sphere_cache, bowl_cache, mirror):
    """At points all over the box, the bound is at most the least footprint (ray spacing) any
    probe's view shows the point with, unless both reach the spacing at which refinement splits
    no edge it keeps; and on the sphere it is no trivial bound: within 4x of it for most points
    seen."""
    cache = sphere_cache if mirror == "sphere" else bowl_cache
    lo, hi = cache.box
    points = np.random.default_rng(4).uniform(lo, hi, (6000, 3))
    view, _, spacing = chunked(_views(cache))(points, {"owner": np.full((len(points), 1), -1.0)})
    seen = (view >= 0).any(axis=1)
    footprint = np.where(view >= 0, spacing, np.inf).min(axis=1)[seen]
    bound = Refinements(cache).spacing.at(points)[seen]
    enough = _max_edge(cache) / BOUNDARY_PIXELS
    assert seen.sum() > 1000 and (np.minimum(bound, enough) <= footprint).all(), (bound / footprint).max()
    if mirror == "sphere":
        assert np.median(bound / footprint) > 0.25, np.median(bound / footprint)


def _fine_floor(z, half, n):
    """An n x n vertex grid at height z: a scanned floor, already finer than the rays."""
    g = np.linspace(-half, half, n)
    X, Y = np.meshgrid(g, g)
    P = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
    a = (np.arange(n - 1)[:, None] * n + np.arange(n - 1)).ravel()
    T = np.concatenate([np.column_stack([a, a + 1, a + n + 1]), np.column_stack([a, a + n + 1, a + n])])
    return ReflectedMesh(P, T, {"normal": np.tile([0.0, 0.0, 1.0], (len(P), 1)), "uv": P[:, :2].copy()})


@pytest.mark.parametrize("mirror, most", [("sphere", 0.7), ("bowl", 1.0)])
def test_the_spacing_bound_changes_no_refinement(sphere_cache, bowl_cache, mirror, most, monkeypatch):
    """Refining with the bound on the rays' spacing gives the very triangles refining without
    it does. Below the sphere 40% of a fine floor's points are never projected; in the bowl
    (charts, folds) the caustics' crossing rays pass every voxel the floor crosses, so there the
    bound spares nothing."""
    cache, floors = (sphere_cache, [(-2.5, 2.5, 181)]) if mirror == "sphere" else (bowl_cache, [(-0.8, 1.4, 121)])
    spacing = Refinements(cache).spacing
    assert np.array_equal(Refinements(cache).spacing.least, spacing.least)  # a new session: kept
    least = spacing.at
    asked = []
    project_at = cache.project_at
    monkeypatch.setattr(cache, "project_at", lambda points, *a: asked.append(len(points)) or project_at(points, *a))
    for z, half, n in floors:
        floor = _fine_floor(z, half, n)
        asked.clear()
        exact = refine(cache, floor)
        everything = sum(asked)
        asked.clear()
        bounded = refine(cache, floor, least=least)
        assert sum(asked) <= most * everything, (sum(asked), everything)
        assert len(exact.triangles) > len(floor.triangles)  # refined somewhere: the test has teeth
        for a, b in ((exact.positions, bounded.positions), (exact.triangles, bounded.triangles),
                     (exact.labels, bounded.labels)):
            assert np.array_equal(a, b)


def test_the_grids_stop_when_the_build_is_cancelled(bowl_cache, tmp_path, monkeypatch):
    """Esc while a build makes its grids: the spacing bound stops between chunks of its work and
    is not kept, the cache stays whole, and made later (by the first start, here make_grids
    again) it is the bound an uncancelled build makes."""
    import shutil
    import threading

    from addon.core import load_cache, spacing
    from addon.core.refinement import make_grids

    folder = tmp_path / "bowl.reflmorph"
    shutil.copytree(bowl_cache.folder, folder, ignore=shutil.ignore_patterns(FOLDER))  # no grids kept
    monkeypatch.setattr(spacing, "PAIRS", 20_000)  # many chunks a probe
    esc, chunks, expand = threading.Event(), [], spacing._expand

    def chunk(*args):
        chunks.append(args)
        esc.set()  # during the first
        return expand(*args)

    monkeypatch.setattr(spacing, "_expand", chunk)
    assert make_grids(folder, esc) == "the cache's grids were not made (cancelled); the first start makes them"
    assert 1 <= len(chunks) <= spacing.PROBES_AT_ONCE  # the probes running each finished a chunk
    assert not list((folder / FOLDER).glob("spacing*"))
    chunks.clear()
    assert make_grids(folder) is None and len(chunks) > 4 * spacing.PROBES_AT_ONCE
    assert list((folder / FOLDER).glob("spacing*"))
    assert np.array_equal(Refinements(load_cache(folder)).spacing.least, Refinements(bowl_cache).spacing.least)
