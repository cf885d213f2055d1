"""The Blender side of Reflection Morphing: everything that imports bpy."""

from __future__ import annotations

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
