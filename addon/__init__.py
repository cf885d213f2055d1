"""Reflection Morphing: parallax-correct curved-mirror reflections in Blender's viewport.

The engine (``core``) needs no Blender; the Blender side is imported only when Blender
registers the extension, so the engine and its command line work without bpy.
"""


def register():
    from . import blender

    blender.register()


def unregister():
    from . import blender

    blender.unregister()
