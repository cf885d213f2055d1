"""The shipped sample scenes as files the running Blender opens.

sample_scenes/*.blend are saved by Blender ``SAVED_WITH``: an older Blender cannot read them (4.2:
"not a blend file") or reads them with losses (4.5: "File written by newer Blender binary", no
BLENDER_EEVEE engine). There the scenes are built once by sample_scenes/make_scenes.py in the
running version, into out/scenes/blender-<version>-<digest of SOURCES>/, and reused.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "sample_scenes"
MAKE_SCENES = SCENES / "make_scenes.py"
# What the built scenes are made from: the script and the general mirrors' meshes.
SOURCES = (MAKE_SCENES, ROOT / "addon" / "core" / "primitives.py")
SAVED_WITH = (5, 0)  # bpy 5.0.1 wrote the shipped files


def scene_file(name: str) -> Path:
    """``sample_scenes/<name>.blend``, or where this Blender is older than the shipped files, the
    same scene built by this Blender."""
    import bpy

    if tuple(bpy.app.version[:2]) >= SAVED_WITH:
        return SCENES / f"{name}.blend"
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in SOURCES)).hexdigest()[:12]
    folder = ROOT / "out" / "scenes" / f"blender-{'.'.join(map(str, bpy.app.version))}-{digest}"
    if not folder.is_dir():
        _build(folder)
    return folder / f"{name}.blend"


def _build(folder: Path):
    """All scenes into a fresh folder, renamed into place when complete (a killed build leaves
    only a temporary folder behind)."""
    tmp = folder.with_name(f"{folder.name}.tmp-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    run = subprocess.run([sys.executable, str(MAKE_SCENES), "--out", str(tmp)], cwd=ROOT, capture_output=True,
                         text=True, timeout=600)
    if run.returncode != 0:
        shutil.rmtree(tmp, ignore_errors=True)
        raise RuntimeError(f"make_scenes.py failed ({run.returncode}):\n{run.stdout[-2000:]}{run.stderr[-2000:]}")
    try:
        tmp.rename(folder)
    except OSError:  # another process built it meanwhile
        shutil.rmtree(tmp, ignore_errors=True)
