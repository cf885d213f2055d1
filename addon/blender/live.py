"""Live Reflections: a POST_VIEW draw handler that morphs and draws every redraw, and the
handlers that keep it in step with the scene (edits, undo, file load, unregister)."""

from __future__ import annotations

import traceback

import bpy
import numpy as np

from . import scene as scn
from . import status
from .notice import ViewportNotice
from .view import ReflectionView


class Session:
    def __init__(self, context):
        self.cache = scn.open_current_cache(context)
        self.note = scn.adopt_reflectors(context, self.cache)
        self.path = context.scene.reflmorph.path_mode
        # Static objects not kept refined beside the cache are refined in the background.
        self.view = ReflectionView(context, self.cache, path=self.path, wait=False)
        self.handle = bpy.types.SpaceView3D.draw_handler_add(_draw, (), "WINDOW", "POST_VIEW")
        self.notice = ViewportNotice(self.cache)
        self.dirty_static = False  # undo: everything read again
        self.edited: dict[str, bool] = {}  # static objects moved (False) or reshaped (True) since the last draw
        self.dirty_sync = False  # objects may have been added, deleted, hidden or made moving
        self.dirty_moving: set[str] = set()
        self.paused = ""

    def close(self):
        if self.handle is not None:
            bpy.types.SpaceView3D.draw_handler_remove(self.handle, "WINDOW")
            self.handle = None
        self.notice.close()
        self.view.close()


_session: Session | None = None


def session() -> Session | None:
    return _session


def start(context) -> str:
    """Turn the overlay on; raises ReflMorphError with what to do when it cannot."""
    global _session
    stop(context)
    _session = Session(context)
    context.scene.reflmorph.live = True
    _redraw()
    return _session.view.description + (f"; {_session.note}" if _session.note else "")


def stop(context=None, reason: str = ""):
    global _session
    if _session is not None:
        _session.close()
        _session = None
        if reason:
            print(f"Reflection Morphing: live reflections turned off: {reason}")
    scene = (context or bpy.context).scene
    if scene is not None and hasattr(scene, "reflmorph"):
        scene.reflmorph.live = False
        scene.reflmorph.status = reason
    _redraw()


def _redraw():
    wm = bpy.context.window_manager
    for window in (wm.windows if wm else []):
        for area in window.screen.areas:
            if area.type in {"VIEW_3D", "PROPERTIES"}:
                area.tag_redraw()


def _draw():
    s = _session
    if s is None or s.paused:
        return
    ctx = bpy.context
    rv3d, region = ctx.region_data, ctx.region
    if rv3d is None or region is None or not rv3d.is_perspective:
        return  # orthographic views have no eye point; the panel says so
    try:
        _refresh(ctx, s)
        eye = np.array(rv3d.view_matrix.inverted().translation)
        s.view.retain(_open_viewports(ctx))
        # Each viewport keeps its own cell: two views in neighbouring cells do not re-plan per
        # redraw; a cell not ready yet is prepared in the background, the last one drawn meanwhile.
        s.view.draw(np.array(rv3d.perspective_matrix), (region.width, region.height), eye, ctx.scene.objects,
                    viewport=region.as_pointer(), wait=False)
        if s.view.poll(ctx) and not bpy.app.timers.is_registered(_redraw_later):
            later = UPLOAD_SECONDS if s.view.uploading() else POLL_SECONDS
            bpy.app.timers.register(_redraw_later, first_interval=later)
    except Exception as e:  # a draw callback must never spam: report once, then switch off
        traceback.print_exc()
        s.paused = f"{type(e).__name__}: {e}"
        # Removing a draw handler from inside it is not safe: do it right after.
        bpy.app.timers.register(_stop_paused, first_interval=0.0)


def _open_viewports(context) -> set:
    """The keys (region pointers) of every 3D viewport region open now."""
    wm = context.window_manager
    return {region.as_pointer() for window in (wm.windows if wm else []) for area in window.screen.areas
            if area.type == "VIEW_3D" for region in area.regions if region.type == "WINDOW"}


def _stop_paused():
    if _session is not None and _session.paused:
        stop(None, _session.paused)


# While work remains in the background (refinements, cells, an edit settling), redraw this often;
# while a cell's uploads are under way (a budget's worth a frame), at once.
POLL_SECONDS = 0.1
UPLOAD_SECONDS = 0.0


def _redraw_later():
    _redraw()  # the draw polls the view, and registers this again while work remains


def _refresh(context, s: Session):
    """Apply the edits the depsgraph reported: each touches only its objects, but undo."""
    if s.dirty_static:
        scn.check_current(context, s.cache)  # an undo may have changed the reflectors too
        s.view.close()
        s.view = ReflectionView(context, s.cache, path=s.path, wait=False)
    else:
        if s.edited:
            s.view.edit(context, s.edited)
        if s.dirty_sync:
            s.view.sync(context)
        if s.dirty_moving:
            s.view.refresh_moving(context, s.dirty_moving)
    s.dirty_static = s.dirty_sync = False
    s.edited.clear()
    s.dirty_moving.clear()


@bpy.app.handlers.persistent
def on_depsgraph_update(scene, depsgraph):
    """Edits: a reflector changed -> the cache is stale (pause); a static object moved or
    reshaped -> drawn as moving until it settles (ReflectionView.edit); a moving object
    deformed -> rebuild it (a pure move needs nothing); anything else -> objects may have come
    or gone (sync). The sampling volume only changes the next build: the cache keeps its own
    grid."""
    touched_reflector = False
    s = _session
    for update in depsgraph.updates:
        ob = update.id.original if isinstance(update.id, bpy.types.Object) else None
        if ob is None:
            if isinstance(update.id, bpy.types.Scene):
                status.touch()
            if s is not None:
                s.dirty_sync = True
            continue
        if ob == scene.reflmorph.volume:
            status.touch()
        elif scn.is_reflector(ob):
            if update.is_updated_transform or update.is_updated_geometry:
                touched_reflector = True
        elif s is not None and ob.type in scn.GEOMETRY_TYPES:
            if ob.reflmorph.dynamic:
                if update.is_updated_geometry:
                    s.dirty_moving.add(ob.name)
            elif update.is_updated_transform or update.is_updated_geometry:
                s.edited[ob.name] = s.edited.get(ob.name, False) or update.is_updated_geometry
            if not (update.is_updated_transform or update.is_updated_geometry):
                s.dirty_sync = True  # a property, such as Moving, or visibility
    if touched_reflector:
        status.touch()
        if s is not None:
            s.paused = "the cache is stale (a reflector changed): rebuild it"
            scene.reflmorph.status = s.paused


@bpy.app.handlers.persistent
def on_load(*_args):
    """A new file: whatever was live belonged to the old one."""
    global _session
    if _session is not None:
        _session.close()
        _session = None
    status.touch()


@bpy.app.handlers.persistent
def on_undo(scene, *_args):
    """Undo restores data the overlay may have cached: rebuild it from the scene."""
    status.touch()
    if _session is not None:
        _session.dirty_static = True


