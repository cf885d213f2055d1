"""The command line: build (with overrides and shards), merge, info and render, as a user runs them."""

import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "addon", *map(str, args)], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)


def _scene(tmp_path) -> Path:
    """A .blend with an untagged sphere, a ball and a camera, made in a separate process."""
    script = f"""
import sys; sys.path.insert(0, {str(ROOT / 'tests')!r}); sys.path.insert(0, {str(ROOT)!r})
from blender_support import add_camera, add_sphere, bpy_ready
bpy = bpy_ready()
add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 64, 32)
add_sphere(bpy, "Ball", (1.6, -1.5, 0.6), 0.2, (1, 0, 0, 1))
add_camera(bpy, (5.0, 0.0, 0.4), (0, 0, 0))
bpy.ops.wm.save_as_mainfile(filepath={str(tmp_path / 'cli.blend')!r})
"""
    subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, timeout=300)
    return tmp_path / "cli.blend"


def test_build_info_render(tmp_path):
    blend = _scene(tmp_path)
    grid = ["--grid-lo", "4.8,-0.2,0.2", "--grid-hi", "5.2,0.2,0.6", "--grid-shape", "2,2,2"]
    r = _run("build", blend, *grid, cwd=tmp_path)
    assert r.returncode == 2 and "no reflector" in r.stderr  # nothing tagged yet
    r = _run("build", blend, "--reflectors", "Mirror", *grid, "--ray-map", "64", "--seed-stride", "4", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "8/8 locations" in r.stderr and "cache ready" in r.stdout
    cache = tmp_path / "cli.reflmorph"
    r = _run("info", cache, cwd=tmp_path)
    assert r.returncode == 0 and "8 locations" in r.stdout and "ray map 64^2" in r.stdout and "seed stride 4" in r.stdout
    # The tags given on the command line were not saved: render uses the cache's reflectors, and says so.
    r = _run("render", blend, "--out", tmp_path / "frame.png", "--resolution", "128x96", cwd=tmp_path)
    assert r.returncode == 0 and "using the cache's Mirror" in r.stdout, r.stderr
    data = (tmp_path / "frame.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and int.from_bytes(data[16:20], "big") == 128


def test_shards_then_merge(tmp_path):
    blend = _scene(tmp_path)
    args = ["--reflectors", "Mirror", "--grid-lo", "4.8,-0.2,0.2", "--grid-hi", "5.2,0.2,0.6", "--grid-shape", "2,2,2",
            "--ray-map", "48"]
    for i in range(2):
        r = _run("build", blend, "--shard", f"{i}/2", *args, cwd=tmp_path)
        assert r.returncode == 0 and "run 'merge'" in r.stdout, r.stderr
    r = _run("merge", tmp_path / "cli.reflmorph", cwd=tmp_path)
    assert r.returncode == 0 and "merged 8 locations" in r.stdout
    r = _run("build", blend, "--shard", "3/2", *args, cwd=tmp_path)
    assert r.returncode != 0 and "0 <= i < n" in r.stderr
    assert np.all(np.array([(tmp_path / "cli.reflmorph" / f"loc_{k:06d}.npz").exists() for k in range(8)]))
