"""Builds into one folder from several processes, and builds killed with SIGKILL: one build at a
time writes a folder (the others wait or refuse), and a resumed build ends byte-identical to
one never interrupted."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from addon.core import BuildSettings, Grid, build_cache, load_cache
from addon.core.buildlock import LOCK
from addon.core.cachefile import MANIFEST, location_name
from addon.core.primitives import uv_sphere

ROOT = Path(__file__).resolve().parents[1]
BOX = (np.array([-4.0, -4.0, -3.0]), np.array([4.0, 4.0, 3.0]))
GRID = Grid([2.5, -0.5, 0.0], [3.0, 0.5, 0.5], (3, 3, 2))
# A build in another process; each finished location holds it up a little, so that a second
# build surely meets it (and a kill surely lands mid-build).
BUILD = f"""
import sys, time
sys.path.insert(0, {str(ROOT)!r})
import numpy as np
from addon.core import BuildSettings, Grid, ReflMorphError, build_cache
from addon.core.primitives import uv_sphere
ray_map, folder, pause = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
def progress(done, total, eta):
    print("progress", done, total, flush=True)
    time.sleep(pause)
try:
    build_cache([uv_sphere([0, 0, 0], 1.0, 32, 16, name="ball")], [], Grid({GRID.lo.tolist()}, {GRID.hi.tolist()},
                {GRID.shape}), BuildSettings(ray_map=ray_map, seed_stride=4), folder,
                box=(np.array({BOX[0].tolist()}), np.array({BOX[1].tolist()})), workers=1, progress=progress,
                notice=lambda text: print("notice", text, flush=True))
except ReflMorphError as e:
    print("error:", e, flush=True)
    sys.exit(2)
print("done", flush=True)
"""


def _start(folder, ray_map=32, pause=0.15):
    return subprocess.Popen([sys.executable, "-c", BUILD, str(ray_map), str(folder), str(pause)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _build_here(folder, ray_map=32, **kw):
    return build_cache([uv_sphere([0, 0, 0], 1.0, 32, 16, name="ball")], [], GRID,
                       BuildSettings(ray_map=ray_map, seed_stride=4), folder, box=BOX, workers=1, **kw)


def _holding(proc, folder, timeout=60):
    """Wait until ``proc`` holds the folder's lock and has written a location."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            owner = json.loads((folder / LOCK).read_text() or "null")
        except (OSError, ValueError):
            owner = None
        if owner and owner.get("pid") == proc.pid and list(folder.glob("loc_*.npz")):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError("the first build did not start")


def _consistent(folder, ray_map):
    """One cache: every location file is of the manifest's build (loading checks that)."""
    cache = load_cache(folder)
    assert cache.settings.ray_map == ray_map
    for k in range(cache.grid.count):
        cache.location(k)
    return cache


def test_a_build_of_other_settings_refuses_while_one_runs(tmp_path):
    folder = tmp_path / "c"
    first = _start(folder, ray_map=32)
    _holding(first, folder)
    second = _start(folder, ray_map=24, pause=0)
    out, err = second.communicate(timeout=120)
    assert first.poll() is None, "the first build ended before the second tried: no test"
    assert second.returncode == 2, out + err
    assert f"another build is writing into {folder} (pid {first.pid}" in out and "ray map 32" in out
    assert first.wait(timeout=300) == 0
    _consistent(folder, 32)


def test_a_build_of_the_same_settings_waits_then_finds_it_done(tmp_path):
    folder = tmp_path / "c"
    first = _start(folder)
    _holding(first, folder)
    second = _start(folder, pause=0)
    out, _ = second.communicate(timeout=300)
    assert first.wait(timeout=300) == 0 and second.returncode == 0, out
    assert f"waiting for the build of the same cache by pid {first.pid}" in out
    assert f"progress {GRID.count} {GRID.count}" in out.splitlines()[1]  # it found every location built
    _consistent(folder, 32)


def test_a_lock_left_by_a_dead_build_is_taken_over(tmp_path):
    folder = tmp_path / "c"
    folder.mkdir()
    (folder / LOCK).write_text(json.dumps({"pid": 2 ** 22 + 17, "host": "gone", "inputs": "0" * 64, "builds": "x"}))
    _build_here(folder)
    assert json.loads((folder / LOCK).read_text())["pid"] == os.getpid()
    _consistent(folder, 32)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="no SIGKILL here")
def test_kill_9_then_resume_is_byte_identical(tmp_path):
    folder = tmp_path / "killed"
    victim = _start(folder, pause=0.05)
    deadline = time.monotonic() + 120
    while len(list(folder.glob("loc_*.npz"))) < 4:
        assert time.monotonic() < deadline and victim.poll() is None
        time.sleep(0.005)
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    kept = len(list(folder.glob("loc_*.npz")))
    assert 4 <= kept < GRID.count and not (folder / MANIFEST).exists()
    starts = []
    _build_here(folder, progress=lambda d, t, e: starts.append(d))
    assert starts[0] == kept
    _build_here(tmp_path / "whole")
    for k in range(GRID.count):
        assert (folder / location_name(k)).read_bytes() == (tmp_path / "whole" / location_name(k)).read_bytes()
    a, b = (json.loads((f / MANIFEST).read_text()) for f in (folder, tmp_path / "whole"))
    for m in (a, b):
        m["stats"].pop("seconds_per_location")
        for e in m["locations"]:
            e.pop("seconds")
    assert a == b
    assert not list(folder.glob(".tmp_*"))
