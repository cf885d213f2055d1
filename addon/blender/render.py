"""Rendering a camera's view offscreen through the same drawing path as the viewport: the
diffuse scene shaded simply, and morphed reflections on the reflectors. Headless-capable."""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import gpu
import numpy as np

from . import scene as scn
from .gpu import shaders
from .gpu.renderer import as_matrix, set_surface
from .gpu.context import ensure_gpu
from .view import ReflectionView, surface_of

@dataclass
class Frame:
    colour: np.ndarray  # (H, W, 4) float32, row 0 at the bottom
    reflector_ids: np.ndarray  # (H, W) int, -1 where no reflector is in front


def camera_matrices(scene, camera, width, height, depsgraph):
    view = np.array(camera.matrix_world.inverted())
    proj = np.array(camera.calc_matrix_camera(depsgraph, x=width, y=height, scale_x=1.0, scale_y=1.0))
    return proj @ view, np.array(camera.matrix_world.translation)


def render_camera(context, cache, camera=None, size=None, mode=shaders.SHADED, view: ReflectionView | None = None) -> Frame:
    """The camera's view with morphed reflections. ``mode`` POSITION writes world positions
    (of the diffuse surface seen, directly or in a mirror) instead of colours."""
    ensure_gpu()
    scene = context.scene
    camera = camera or scene.camera
    if camera is None:
        raise ValueError("the scene has no camera")
    if size is None:
        r = scene.render
        size = (int(r.resolution_x * r.resolution_percentage / 100), int(r.resolution_y * r.resolution_percentage / 100))
    w, h = size
    depsgraph = context.evaluated_depsgraph_get()
    view = view or ReflectionView(context, cache, depsgraph)
    view_proj, eye = camera_matrices(scene, camera, w, h, depsgraph)
    offscreen = gpu.types.GPUOffScreen(w, h, format="RGBA32F")
    try:
        with offscreen.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=view.background if mode == shaders.SHADED else (0.0, 0.0, 0.0, 0.0), depth=1.0)
            _draw_diffuse(context, depsgraph, view_proj, mode)
        # The reflection passes bind their own targets; the composite goes into the offscreen.
        target = view.renderer.reflections(view_proj, (w, h), view.reflectors, view.items(eye, scene.objects),
                                           view.background if mode == shaders.SHADED else (0, 0, 0, 0), mode)
        with offscreen.bind():
            view.renderer.composite(view_proj, view.mirrors, target, passthrough=mode != shaders.SHADED)
            fb = gpu.state.active_framebuffer_get()
            colour = np.empty(w * h * 4, np.float32)
            fb.read_color(0, 0, w, h, 4, 0, "FLOAT", data=gpu.types.Buffer("FLOAT", w * h * 4, colour))
        ids = view.renderer._ids.read()[..., 0].astype(np.int64) - 1
    finally:
        offscreen.free()
    return Frame(colour.reshape(h, w, 4), ids)


def _draw_diffuse(context, depsgraph, view_proj, mode):
    from gpu_extras.batch import batch_for_shader

    mesh, groups = scn.diffuse_geometry(scn.diffuse_objects(context), depsgraph)
    if len(mesh.triangles) == 0:
        return
    sh = shaders.diffuse()
    attrs = {"pos": mesh.positions.astype(np.float32), "nor": mesh.attributes["normal"].astype(np.float32),
             "uv": mesh.attributes["uv"].astype(np.float32)}
    white = gpu.types.GPUTexture((1, 1), format="RGBA32F", data=gpu.types.Buffer("FLOAT", 4, [1.0] * 4))
    gpu.state.depth_test_set("LESS_EQUAL")
    gpu.state.depth_mask_set(True)
    sh.bind()
    sh.uniform_float("view_proj", as_matrix(view_proj))
    for g, group in enumerate(groups):
        tris = mesh.triangles[mesh.labels == g]
        batch = batch_for_shader(sh, "TRIS", attrs, indices=tris.astype(np.int32))
        set_surface(sh, surface_of(group.material), mode, white)
        batch.draw(sh)
    gpu.state.depth_test_set("NONE")
    gpu.state.depth_mask_set(False)


def write_png(path, frame: Frame):
    """Save a frame's colours (0..1, sRGB-encoded by Blender's view transform) as a PNG."""
    from ..core.png import write_png as _write

    rgba = np.clip(frame.colour[::-1], 0.0, 1.0)
    _write(path, (linear_to_srgb(rgba[..., :3]) * 255 + 0.5).astype(np.uint8))


def linear_to_srgb(x):
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)
