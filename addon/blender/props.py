"""Properties the add-on stores in .blend files: per object (is it a mirror, does it move) and
per scene (sampling volume, build settings, live state)."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, IntVectorProperty, PointerProperty, \
    StringProperty

from ..core.settings import LIMITS
from . import status


def _changed(self, context):
    status.touch()


def _is_empty(self, ob):
    return ob.type == "EMPTY"


class REFLMORPH_PG_object(bpy.types.PropertyGroup):
    reflector: BoolProperty(
        name="Reflector", default=False, update=_changed,
        description="A mirror: its reflections are precomputed and morphed in the viewport")
    dynamic: BoolProperty(
        name="Moves", default=False,
        description="The object moves or deforms while viewing: morph its vertices every frame "
                    "(otherwise once per sampling cell)")


class REFLMORPH_PG_scene(bpy.types.PropertyGroup):
    volume: PointerProperty(
        name="Sampling Volume", type=bpy.types.Object, poll=_is_empty, update=_changed,
        description="An empty (cube display) that bounds where the camera moves; its box holds the sampling grid")
    resolution: IntVectorProperty(
        name="Grid", size=3, default=(4, 4, 2), min=1, max=64, update=_changed,
        description="Sampling locations along each axis of the volume")
    # The engine's limits (settings.LIMITS), so that a value the panel takes is one it builds.
    ray_map: IntProperty(
        name="Ray Map", default=256, min=LIMITS["ray_map"][0], max=LIMITS["ray_map"][1], soft_min=32, soft_max=2048,
        update=_changed,
        description="Rays per side shot at each reflector from each sampling location")
    octree_depth: IntProperty(
        name="Octree Depth", default=5, min=LIMITS["octree_depth"][0], max=LIMITS["octree_depth"][1], update=_changed,
        description="Depth of the uniform part of each location's ray octree")
    bounces: IntProperty(
        name="Bounces", default=1, min=LIMITS["bounces"][0], max=LIMITS["bounces"][1], update=_changed,
        description="Reflections followed per ray (2 shows a mirror seen in a mirror)")
    live: BoolProperty(name="Live Reflections", default=False, options={"SKIP_SAVE"},
                       description="Whether the viewport overlay is on")
    path_mode: EnumProperty(
        name="Morph On", default="AUTO",
        items=[("AUTO", "Auto", "The GPU where it can, else the CPU"),
               ("GPU", "GPU", "Project every vertex in the vertex shader"),
               ("CPU", "CPU", "Project on the CPU (static vertices once per cell)")],
        description="Where reflected vertices are projected")
    # Build progress, written by the build's timer on the main thread.
    building: BoolProperty(default=False, options={"SKIP_SAVE"})
    progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR", options={"SKIP_SAVE"})
    status: StringProperty(default="", options={"SKIP_SAVE"})


CLASSES = (REFLMORPH_PG_object, REFLMORPH_PG_scene)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Object.reflmorph = PointerProperty(type=REFLMORPH_PG_object)
    bpy.types.Scene.reflmorph = PointerProperty(type=REFLMORPH_PG_scene)


def unregister():
    del bpy.types.Scene.reflmorph
    del bpy.types.Object.reflmorph
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
