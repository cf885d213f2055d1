"""Rendering a camera's view offscreen through the same drawing path as the viewport: the
diffuse scene shaded simply, and morphed reflections on the reflectors. Headless-capable."""

from __future__ import annotations

from dataclasses import dataclass

import bpy
import gpu
import numpy as np

from . import scene as scn
from .gpu import envmap, shaders
from .gpu.context import ensure_gpu
from .gpu.diffuse import DiffusePass
from .view import ReflectionView, surface_of

@dataclass
class Frame:
    colour: np.ndarray  # (H, W, 4) float32, row 0 at the bottom
    reflector_ids: np.ndarray  # (H, W) int: the reflector each pixel shows, -1 where none is visible


def camera_matrices(scene, camera, width, height, depsgraph):
    view = np.array(camera.matrix_world.inverted())
    proj = np.array(camera.calc_matrix_camera(depsgraph, x=width, y=height, scale_x=1.0, scale_y=1.0))
    return proj @ view, np.array(camera.matrix_world.translation)


def render_camera(context, cache, camera=None, size=None, mode=shaders.SHADED, view: ReflectionView | None = None,
                  reflections: str = "morph", envmap_size: int = 512, viewport=None) -> Frame:
    """The camera's view with morphed reflections. ``mode`` POSITION writes world positions
    (of the diffuse surface seen, directly or in a mirror) instead of colours. ``viewport``:
    which of the view's viewports draws (each keeps its own cell).
    ``reflections="envmap"`` shows the environment-map baseline on the mirrors instead (one
    cube map per reflector, from its bounding-box centre)."""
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
    background = view.background if mode == shaders.SHADED else (0.0, 0.0, 0.0, 0.0)
    mesh, groups = scn.diffuse_geometry(scn.diffuse_objects(context), depsgraph)
    diffuse = DiffusePass(mesh, [surface_of(g.material) for g in groups])
    offscreen = gpu.types.GPUOffScreen(w, h, format="RGBA32F")
    try:
        with offscreen.bind():
            fb = gpu.state.active_framebuffer_get()
            fb.clear(color=background, depth=1.0)
            diffuse.draw(view_proj, mode)
            scene_depth = np.empty(w * h, np.float32)
            fb.read_depth(0, 0, w, h, data=gpu.types.Buffer("FLOAT", w * h, scene_depth))
        # The reflection passes bind their own targets; the composite goes into the offscreen.
        target = view.renderer.reflections(view_proj, (w, h), view.reflectors,
                                           view.items(eye, scene.objects, viewport) if reflections == "morph" else [],
                                           background, mode, view.levels)
        if reflections == "envmap":
            probes = [(envmap.render_faces(diffuse, _probe(ob, depsgraph), envmap_size, mode, background), mirror)
                      for ob, mirror in zip(scn.reflector_objects(context), view.envmap_mirrors())]
        with offscreen.bind():
            if reflections == "envmap":
                for faces, mirror in probes:
                    envmap.composite(view_proj, eye, [mirror], faces, mode)
            else:
                view.renderer.composite(view_proj, view.mirrors, target, passthrough=mode != shaders.SHADED)
            colour = np.empty(w * h * 4, np.float32)
            gpu.state.active_framebuffer_get().read_color(0, 0, w, h, 4, 0, "FLOAT",
                                                          data=gpu.types.Buffer("FLOAT", w * h * 4, colour))
        ids = view.renderer.visible_reflectors(scene_depth.reshape(h, w))
    finally:
        offscreen.free()
    return Frame(colour.reshape(h, w, 4), ids)


def _probe(ob, depsgraph) -> np.ndarray:
    """Where an environment map of a reflector is captured: its bounding-box centre."""
    ev = ob.evaluated_get(depsgraph)
    box = np.array([tuple(c) for c in ev.bound_box], float)
    m = np.array(ev.matrix_world)
    return box.mean(axis=0) @ m[:3, :3].T + m[:3, 3]


def write_png(path, frame: Frame):
    """Save a frame's colours (0..1, sRGB-encoded by Blender's view transform) as a PNG."""
    from ..core.png import write_png as _write

    rgba = np.clip(frame.colour[::-1], 0.0, 1.0)
    _write(path, (linear_to_srgb(rgba[..., :3]) * 255 + 0.5).astype(np.uint8))


def linear_to_srgb(x):
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4) - 0.055)
