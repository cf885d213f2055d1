"""The cache on disk: round trip, resume after a kill, stale and corrupt files, shards, no pickle."""

import errno
import gc
import json
import os
import stat
import sys
import threading
import zipfile

import numpy as np
import pytest

from addon.core import (BuildCancelled, BuildSettings, CacheError, CorruptCacheError, Grid, InputError,
                        MemoryBudgetError, Mesh, StaleCacheError, build_cache, inputs_hash, load_cache, merge_shards,
                        workers)
from addon.core.cachefile import location_name
from addon.core.primitives import quad, uv_sphere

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


@pytest.mark.parametrize("sliced", [False, True])
def test_static_points_projected_ahead_in_the_background(tmp_path, monkeypatch, sliced):
    """The background's projections (over its helper threads when there are many points:
    ``sliced``) are those made on demand (over the pool)."""
    if sliced:
        monkeypatch.setattr(workers, "PARALLEL_MIN", 1)
    cache = _build(tmp_path / "c")
    workers.close()  # the helper threads start anew, on first use
    P = _points()
    ahead = cache.static(P)
    futures = ahead.prefetch([3, 4, 4])
    assert len(futures) == 2
    for f in futures:
        f.result(timeout=60)
    assert ahead.prefetch([3, 4]) == []  # done: nothing to do again
    assert (workers.WORKERS._helpers is not None) == (sliced and workers._workers() > 1)
    on_demand = cache.static(P)
    for i in (3, 4):
        assert ahead.at(i) is ahead.at(i)  # kept
        assert [p.key for p in ahead.at(i)] == [q.key for q in on_demand.at(i)]
        for p, q in zip(ahead.at(i), on_demand.at(i)):
            assert np.array_equal(p.valid, q.valid)
            assert np.allclose(p.reflection_point[p.valid], q.reflection_point[q.valid], atol=1e-6)


def _small(path, **kw):
    """A quick cache (16^2 ray maps) for the tests of how builds write."""
    return build_cache([_mirror()], [], GRID, BuildSettings(ray_map=16, seed_stride=4), path, box=BOX, workers=2, **kw)


def test_resume_rebuilds_a_damaged_location(tmp_path):
    _small(tmp_path / "c")
    victim = tmp_path / "c" / location_name(2)
    data = bytearray(victim.read_bytes())
    data[-2000] ^= 0xFF  # inside a member's data: the meta record still reads
    victim.write_bytes(bytes(data))
    (tmp_path / "c" / "manifest.json").unlink()  # as after a killed build
    starts = []
    cache = _small(tmp_path / "c", progress=lambda d, t, e: starts.append(d))
    assert starts[0] == GRID.count - 1  # only the damaged file is rebuilt
    assert cache.location(2).rays.eye.tolist() == GRID.locations()[2].tolist()
    assert victim.read_bytes() == (tmp_path / "c" / location_name(2)).read_bytes() != bytes(data)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_fifo_named_like_a_cache_file_is_refused_not_opened(tmp_path):
    os.makedirs(tmp_path / "c")
    os.mkfifo(tmp_path / "c" / location_name(1))
    result = []
    worker = threading.Thread(target=lambda: result.append(_raises(lambda: _small(tmp_path / "c"))), daemon=True)
    worker.start()
    worker.join(60)
    assert not worker.is_alive(), "the build hangs on a FIFO"
    assert isinstance(result[0], CacheError) and "is a FIFO" in str(result[0])


def _raises(fn):
    try:
        fn()
    except Exception as e:  # noqa: BLE001 - returned to the test thread
        return e
    return None


@pytest.mark.skipif(os.name == "nt", reason="POSIX permissions")
def test_files_follow_the_umask(tmp_path):
    for mask, mode in ((0o022, 0o644), (0o002, 0o664)):
        old = os.umask(mask)
        try:
            _small(tmp_path / f"c{mask}")
        finally:
            os.umask(old)
        modes = {stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / f"c{mask}").glob("*.*") if p.name != "build.lock"}
        assert modes == {mode}


def test_temporaries_of_killed_builds_are_removed(tmp_path):
    _small(tmp_path / "c")
    for name in (".tmp_1a2b.npz", ".tmp_3c4d.json"):
        (tmp_path / "c" / name).write_bytes(b"half a file")
    _small(tmp_path / "c")
    assert not list((tmp_path / "c").glob(".tmp_*"))


def test_a_full_disk_gives_one_message(tmp_path, monkeypatch):
    _small(tmp_path / "c")
    for k in (3, 4, 5):
        (tmp_path / "c" / location_name(k)).unlink()
    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(CacheError, match="the disk is full"):
        _small(tmp_path / "c")
    monkeypatch.undo()
    gc.collect()
    assert not unraisable and not list((tmp_path / "c").glob(".tmp_*"))
    _small(tmp_path / "c")  # with space again, the build resumes


def test_free_disk_is_counted_for_what_is_left(tmp_path, monkeypatch):
    from addon.core import build

    _small(tmp_path / "c")
    (tmp_path / "c" / location_name(0)).unlink()
    per_location = build.estimate(GRID, BuildSettings(ray_map=16, seed_stride=4), 1).disk_bytes // GRID.count
    monkeypatch.setattr(build, "free_disk", lambda folder: 2 * per_location)
    _small(tmp_path / "c")  # one location left: it fits
    with pytest.raises(MemoryBudgetError, match=r"need ~\d.* on disk, \d.* is free"):
        _small(tmp_path / "fresh")


def test_the_cache_lists_the_reflectors_seen_in_reflections(tmp_path):
    """A reflector is a portal where a reflected ray meets it, also after the last bounce (where
    it is drawn black): a convex mirror alone is seen in no reflection, two spheres see each
    other, and a mirror folded into two charts facing each other sees itself."""
    grid = Grid([2.5, -0.5, 0.0], [3.0, 0.5, 0.5], (2, 1, 1))
    small = uv_sphere([0.3, 1.6, 0.2], 0.4, 16, 8, name="small")
    down, up = quad([0, -0.7, 0], [1, 0, 0], [0, 0.7, 0.7], subdivisions=4), \
        quad([0, 0.7, 0], [1, 0, 0], [0, -0.7, 0.7], subdivisions=4)
    folded = Mesh(np.vstack([down.vertices, up.vertices]), np.vstack([down.triangles, up.triangles + 25]),
                  name="folded")
    for name, reflectors, portals in (("alone", [_mirror()], []), ("two", [_mirror(), small], [0, 1]),
                                      ("folded", [folded], [0, 1])):
        cache = build_cache(reflectors, [], grid, BuildSettings(ray_map=32), tmp_path / name, box=BOX, workers=2)
        assert cache.portals == portals and load_cache(tmp_path / name).portals == portals, name


def test_a_location_that_sees_its_mirror_edge_on(tmp_path):
    """A node in the plane of a flat mirror sees no reflector: an empty location, not an error."""
    mirror = Mesh(np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]]), np.array([[0, 1, 2], [0, 2, 3]]),
                  name="flat")
    grid = Grid([2.0, 0.0, 0.0], [2.5, 0.0, 2.0], (2, 1, 2))  # the bottom nodes lie in the mirror's plane
    cache = build_cache([mirror], [], grid, BuildSettings(ray_map=32), tmp_path / "c", box=BOX, workers=2)
    layers = [e["layers"] for e in cache.manifest["locations"]]
    assert layers == [[], [], [[0]], [[0]]]
    loaded = load_cache(tmp_path / "c")
    assert loaded.project(np.array([[0.0, 0.0, 1.0]]), 0) == []
    points = np.array([[-0.5, 0.1, 1.0], [-0.9, -0.2, 1.5]])
    high = loaded.morph(points, [2.2, 0.0, 2.0])[0]  # on the top face: both corners see the mirror
    assert high.valid.all()
    exact = points * [1, 1, -1]  # the mirror images in z = 0
    assert np.abs(high.virtual_point - exact).max() < 1e-3
    low = loaded.morph(points, [2.2, 0.0, 0.4])  # 80% of the weight on corners that see nothing
    assert not low[0].valid.any()


def test_settings_and_paths_checked(tmp_path):
    assert BuildSettings(ray_map=8).ray_map == 8  # the documented minimum, with the default seed stride
    for bad in (dict(ray_map=64.0), dict(ray_map=True), dict(bounces=5), dict(octree_depth=0), dict(ray_map=5000)):
        with pytest.raises(InputError, match="must be"):
            BuildSettings(**bad)
    with pytest.raises(InputError, match="whole number"):
        Grid([0, 0, 0], [1, 1, 1], (2.5, 2, 2))
    with pytest.raises(MemoryBudgetError, match="sampling locations"):
        Grid([0, 0, 0], [1, 1, 1], (2000, 2000, 2000))
    with pytest.raises(InputError, match="from 1 to"):
        Grid([0, 0, 0], [1, 1, 1], (10 ** 9, 10 ** 9, 10 ** 9))  # its product would overflow int64
    with pytest.raises(CacheError, match="empty"):
        _small("")
    cache = _small(tmp_path / "c")
    with pytest.raises(InputError, match="not finite"):
        cache.morph(_points()[:5], [np.nan, 0, 0])


def test_an_eye_outside_the_grid_uses_the_nearest_cell(tmp_path):
    cache = _small(tmp_path / "c")
    P = _points()[:500]
    outside = np.array([3.0 + 2.4, 0.2, 0.25])  # 2.4 beyond the grid's +x face
    cell = cache.locate(outside)
    assert not cell.inside and abs(cell.outside - 2.4) < 1e-9
    assert cell.cell == cache.locate([3.0, 0.2, 0.25]).cell
    (far,) = cache.morph(P, outside)
    assert far.valid.mean() > 0.5
    # The ball's exact reflections from there, within a few of the 16^2 map's pixels.
    from validation.exact import sphere_reflection

    A, ok = sphere_reflection((0, 0, 0), 1.0, outside, P)
    seen = far.valid & ok
    to = lambda X: (X - outside) / np.linalg.norm(X - outside, axis=1, keepdims=True)  # noqa: E731
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", to(far.virtual_point[seen]), to(A[seen])), -1, 1))
    assert np.median(angle) < 2 * cache.location(0).rays.cameras[0].pixel_angle


@pytest.mark.skipif(os.name == "nt", reason="Windows does not sync folders")
def test_renames_are_made_durable(tmp_path, monkeypatch):
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(stat.S_ISDIR(os.fstat(fd).st_mode)), real(fd)))
    _small(tmp_path / "c")
    files = GRID.count + 1  # the locations and the manifest
    assert synced.count(False) == files and synced.count(True) == files  # each file, then its folder
