"""The Blender side of Reflection Morphing: everything that imports bpy."""

from __future__ import annotations

import atexit

import bpy

from ..core import workers
from . import live, operators, panel, props, status

_HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, live.on_depsgraph_update),
    (bpy.app.handlers.load_post, live.on_load),
    (bpy.app.handlers.undo_post, live.on_undo),
    (bpy.app.handlers.redo_post, live.on_undo),
)


def register():
    props.register()
    for cls in operators.CLASSES + panel.CLASSES:
        bpy.utils.register_class(cls)
    for handlers, fn in _HANDLERS:
        if fn not in handlers:
            handlers.append(fn)
    status.touch()


def unregister():
    live.stop(None)
    workers.close()  # the engine's threads end with the add-on
    for handlers, fn in _HANDLERS:
        while fn in handlers:
            handlers.remove(fn)
    for cls in reversed(operators.CLASSES + panel.CLASSES):
        bpy.utils.unregister_class(cls)
    props.unregister()


def is_registered() -> bool:
    return hasattr(bpy.types.Object, "reflmorph")


def register_standalone():
    """Register the add-on in a process that imported the bpy module itself (the command line,
    tests, scripts), unless Blender already did, and unregister it when the interpreter exits:
    with a Python operator still registered then, the bpy module of Blender 4.2 crashes and of
    4.5 hangs. Our exit hook runs before bpy's own (registered at its import), last in, first out."""
    if is_registered():
        return
    register()
    atexit.register(_unregister_at_exit)


def _unregister_at_exit():
    atexit.unregister(_unregister_at_exit)  # once, however often the add-on was registered
    if is_registered():
        unregister()
