"""A GPU context in background mode."""

from __future__ import annotations

import bpy
import gpu

_GPU_READY = False


def ensure_gpu():
    """In background mode Blender has no GPU context until it renders once: render 4x4 pixels
    with Workbench into a throwaway scene."""
    global _GPU_READY
    if _GPU_READY or not bpy.app.background:
        return
    try:
        gpu.platform.backend_type_get()
        gpu.types.GPUOffScreen(4, 4).free()
        _GPU_READY = True
        return
    except (SystemError, RuntimeError, ImportError):
        pass
    tmp = bpy.data.scenes.new("reflmorph_gpu_init")
    try:
        tmp.render.engine = "BLENDER_WORKBENCH"
        tmp.render.resolution_x = tmp.render.resolution_y = 4
        cam = bpy.data.objects.new("reflmorph_gpu_init", bpy.data.cameras.new("reflmorph_gpu_init"))
        tmp.collection.objects.link(cam)
        tmp.camera = cam
        bpy.ops.render.render(scene=tmp.name)
    finally:
        for ob in list(tmp.objects):
            data = ob.data
            bpy.data.objects.remove(ob)
            bpy.data.cameras.remove(data)
        bpy.data.scenes.remove(tmp)
    _GPU_READY = True
