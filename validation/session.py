"""Opening a .blend with the add-on registered, for the demo and the benchmarks (bpy module)."""

from __future__ import annotations

import shutil
from pathlib import Path


def open_copy(blend: Path, folder: Path):
    """Copy ``blend`` into ``folder`` (its cache will go next to the copy) and open it."""
    import bpy

    from addon.blender import register_standalone

    folder.mkdir(parents=True, exist_ok=True)
    target = folder / blend.name
    shutil.copy(blend, target)
    bpy.ops.wm.open_mainfile(filepath=str(target.resolve()))
    register_standalone()
    return bpy.context
