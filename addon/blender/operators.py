"""Operators: add a sampling volume, build (and cancel) the cache, toggle live reflections."""

from __future__ import annotations

import bpy
import numpy as np

from ..core import ReflMorphError
from . import live, scene as scn, status
from .jobs import BuildJob

_job: BuildJob | None = None


def job() -> BuildJob | None:
    return _job


class REFLMORPH_OT_add_volume(bpy.types.Operator):
    """Add a sampling volume (an empty with cube display) around the camera or the view"""

    bl_idname = "reflmorph.add_volume"
    bl_label = "Add Sampling Volume"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        scene = context.scene
        centre = _viewpoint(context)
        mirrors = [np.array(ob.matrix_world.translation) for ob in scn.reflector_objects(context)]
        distance = min((np.linalg.norm(m - centre) for m in mirrors), default=5.0)
        vol = bpy.data.objects.new("Reflection Sampling Volume", None)
        vol.empty_display_type = "CUBE"
        vol.empty_display_size = 1.0
        vol.location = centre
        vol.scale = (0.15 * distance,) * 3  # cells about a tenth of the distance to the mirror
        context.collection.objects.link(vol)
        scene.reflmorph.volume = vol
        status.touch()
        self.report({"INFO"}, f"sampling volume added around {tuple(np.round(centre, 2))}")
        return {"FINISHED"}


def _viewpoint(context):
    rv3d = getattr(context, "region_data", None)
    if context.scene.camera is not None:
        return np.array(context.scene.camera.matrix_world.translation)
    if rv3d is not None:
        return np.array(rv3d.view_matrix.inverted().translation)
    return np.array(context.scene.cursor.location)


class REFLMORPH_OT_build_cache(bpy.types.Operator):
    """Precompute the reflections at every sampling location (next to the .blend file)"""

    bl_idname = "reflmorph.build_cache"
    bl_label = "Build Cache"

    _timer = None

    @classmethod
    def poll(cls, context):
        return _job is None or not _job.running

    def _prepare(self, context):
        try:
            return scn.build_inputs(context), scn.cache_path()
        except ReflMorphError as e:
            self.report({"ERROR"}, str(e))
            return None

    def execute(self, context):
        """Blocking build (scripts, the command line, background mode)."""
        prepared = self._prepare(context)
        if prepared is None:
            return {"CANCELLED"}
        global _job
        _job = BuildJob(*prepared).start()
        _job.wait()
        return self._finish(context)

    def invoke(self, context, event):
        """Interactive build: a worker thread, progress in the status bar, Esc cancels."""
        prepared = self._prepare(context)
        if prepared is None:
            return {"CANCELLED"}
        if live.session() is not None:
            live.stop(context, "the cache is being rebuilt")
        global _job
        _job = BuildJob(*prepared).start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.progress_begin(0, 1000)
        context.scene.reflmorph.building = True
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            _job.cancel.set()
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        s = context.scene.reflmorph
        s.progress = _job.fraction
        eta = "" if np.isnan(_job.eta) else f", {_job.eta:.0f} s left"
        doing = _job.stage or f"building: {_job.done}/{_job.total} locations{eta}"
        s.status = f"{doing} (Esc cancels)"
        context.window_manager.progress_update(int(1000 * _job.fraction))
        context.workspace.status_text_set(f"Reflection Morphing: {s.status}")
        for area in context.screen.areas:
            if area.type in {"VIEW_3D", "PROPERTIES"}:
                area.tag_redraw()
        if _job.running:
            return {"PASS_THROUGH"}
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        return self._finish(context)

    def _finish(self, context):
        s = context.scene.reflmorph
        s.building = False
        status.touch()
        if _job.error is not None:
            s.status = f"build failed: {_job.error}"
            self.report({"ERROR"}, s.status)
            return {"CANCELLED"}
        if _job.cancelled:
            s.status = f"build cancelled at {_job.done}/{_job.total} locations; Build Cache resumes"
            self.report({"WARNING"}, s.status)
            return {"CANCELLED"}
        s.status = _job.summary()
        s.progress = 1.0
        self.report({"INFO"}, s.status)
        return {"FINISHED"}


class REFLMORPH_OT_cancel_build(bpy.types.Operator):
    """Stop the running build after the locations in progress (they are kept)"""

    bl_idname = "reflmorph.cancel_build"
    bl_label = "Cancel Build"

    @classmethod
    def poll(cls, context):
        return _job is not None and _job.running

    def execute(self, context):
        _job.cancel.set()
        return {"FINISHED"}


class REFLMORPH_OT_live(bpy.types.Operator):
    """Show morphed reflections on the reflectors in the 3D viewport"""

    bl_idname = "reflmorph.live"
    bl_label = "Live Reflections"

    def execute(self, context):
        if live.session() is not None:
            live.stop(context)
            self.report({"INFO"}, "live reflections off")
            return {"FINISHED"}
        try:
            message = live.start(context)
        except ReflMorphError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        self.report({"INFO"}, f"live reflections on ({message})")
        return {"FINISHED"}


class REFLMORPH_OT_error_map(bpy.types.Operator):
    """Render the scene camera's view both ways (Cycles ray tracing and reflection morphing) and
    show, per mirror pixel, how many pixels off the morphed reflection is: where to add sampling
    locations"""

    bl_idname = "reflmorph.error_map"
    bl_label = "Error vs Ray Traced"

    scale: bpy.props.FloatProperty(name="Scale", default=0.5, min=0.05, max=1.0, subtype="FACTOR",
                                   description="Share of the render resolution to compare at")

    def execute(self, context):
        from ..core.compare import heat_map
        from . import groundtruth, render
        from .gpu import shaders

        scene = context.scene
        if scene.camera is None:
            self.report({"ERROR"}, "the scene has no camera to compare from")
            return {"CANCELLED"}
        try:
            cache = scn.open_current_cache(context)
        except ReflMorphError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        note = scn.adopt_reflectors(context, cache)
        if note:
            self.report({"INFO"}, note)
        r = scene.render
        size = tuple(max(16, int(v * r.resolution_percentage / 100 * self.scale)) for v in (r.resolution_x, r.resolution_y))
        truth = groundtruth.render_positions(scene, size=size, reflections=cache.settings.bounces)
        ours = render.render_camera(context, cache, size=size, mode=shaders.POSITION)
        if not truth.judged.any():
            self.report({"WARNING"}, "no mirror pixel shows an object from this camera")
            return {"CANCELLED"}
        err = truth.error_of(ours.colour)
        show_image("Reflection Error", heat_map(err))
        self.report({"INFO"}, f"recall {100 * err.recall():.1f}% (mirror pixels shown within 1 px of Cycles), "
                              f"precision {100 * err.precision():.1f}% (of the reflections drawn, within 1 px of Cycles), "
                              f"{100 * err.misses():.1f}% missed, {100 * err.spurious_share():.1f}% of the sky shown "
                              "as objects: see the image 'Reflection Error' (blue 0 px .. red 8+ px, magenta missed, "
                              "yellow spurious)")
        return {"FINISHED"}


def show_image(name: str, rgb: np.ndarray):
    """Put (H, W, 3) uint8 pixels (row 0 at the top) into an image datablock, replacing it."""
    h, w = rgb.shape[:2]
    image = bpy.data.images.get(name)
    if image is None or tuple(image.size) != (w, h):
        if image is not None:
            bpy.data.images.remove(image)
        image = bpy.data.images.new(name, w, h)
    rgba = np.concatenate([rgb[::-1], np.full((h, w, 1), 255, np.uint8)], axis=2).astype(np.float32) / 255
    image.pixels.foreach_set(rgba.ravel())
    image.update()
    return image


CLASSES = (REFLMORPH_OT_add_volume, REFLMORPH_OT_build_cache, REFLMORPH_OT_cancel_build, REFLMORPH_OT_live,
           REFLMORPH_OT_error_map)
