"""The sidebar tab (3D viewport > N > Reflections) and the object properties panel."""

from __future__ import annotations

import bpy

from ..core import ReflMorphError, estimate
from . import live, notice, operators, scene as scn, status


class REFLMORPH_PT_object(bpy.types.Panel):
    bl_label = "Reflection Morphing"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "object"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type in scn.GEOMETRY_TYPES

    def draw(self, context):
        _object_settings(self.layout, context.object)


def _object_settings(layout, ob):
    s = ob.reflmorph
    row = layout.row(align=True)
    row.prop(s, "reflector")
    sub = row.row()
    sub.enabled = not s.reflector
    sub.prop(s, "dynamic")


class REFLMORPH_PT_sidebar(bpy.types.Panel):
    bl_label = "Reflection Morphing"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Reflections"

    def draw(self, context):
        layout = self.layout
        s = context.scene.reflmorph
        ob = context.object
        if ob is not None and ob.type in scn.GEOMETRY_TYPES:
            box = layout.box()
            box.label(text=ob.name, icon="OBJECT_DATA")
            _object_settings(box, ob)
        n_ref = len(scn.reflector_objects(context))
        layout.label(text=f"{n_ref} reflector{'s' if n_ref != 1 else ''} tagged",
                     icon="CHECKMARK" if n_ref else "ERROR")

        col = layout.column(align=True)
        col.prop(s, "volume")
        col.operator(operators.REFLMORPH_OT_add_volume.bl_idname, icon="CUBE")
        col = layout.column(align=True)
        col.prop(s, "resolution")
        col.prop(s, "ray_map")
        col.prop(s, "octree_depth")
        col.prop(s, "bounces")
        if s.volume is not None and n_ref:
            try:
                est = estimate(scn.sampling_grid(context.scene), scn.build_settings(context.scene), n_ref)
                layout.label(text=f"~{est.disk_bytes / 1e6:.0f} MB, ~{est.seconds:.0f} s on one core", icon="INFO")
            except ReflMorphError as e:
                layout.label(text=str(e), icon="ERROR")

        st = status.current(context)
        box = layout.box()
        icon = {"ready": "CHECKMARK", "differs": "INFO", "stale": "ERROR", "missing": "QUESTION"}.get(st.state, "ERROR")
        box.label(text=f"Cache: {st.message}", icon=icon)
        job = operators.job()
        if s.building and job is not None and job.running:
            box.progress(factor=job.fraction, type="BAR", text=s.status)
            box.operator(operators.REFLMORPH_OT_cancel_build.bl_idname, icon="CANCEL")
        else:
            box.operator(operators.REFLMORPH_OT_build_cache.bl_idname, icon="FILE_REFRESH")
        on = live.session() is not None
        layout.prop(s, "path_mode", expand=True)
        layout.operator(operators.REFLMORPH_OT_live.bl_idname, text="Live Reflections", icon="HIDE_OFF" if on else "HIDE_ON",
                        depress=on)
        if on:
            layout.label(text=live.session().view.description, icon="INFO")
        layout.operator(operators.REFLMORPH_OT_error_map.bl_idname, icon="IMAGE_DATA")
        rv3d = context.region_data
        if on and rv3d is not None and not rv3d.is_perspective:
            layout.label(text="orthographic view: no eye point, reflections hidden", icon="INFO")
        eye = notice.view_eye(rv3d)
        outside = notice.outside_text(live.session().cache.grid, eye) if on and eye is not None else ""
        if outside:
            layout.label(text=f"view {outside}", icon="ERROR")
        if s.status and not (s.building and job is not None and job.running):
            layout.label(text=s.status)


CLASSES = (REFLMORPH_PT_object, REFLMORPH_PT_sidebar)
