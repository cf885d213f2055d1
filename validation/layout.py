"""A stand-in for Blender's UILayout, headless: records what a panel's draw() puts on screen
(and checks that every property and operator it names exists)."""

from __future__ import annotations


class RecordingLayout:
    def __init__(self, log: list, depth: int = 0):
        self.log = log
        self.depth = depth
        self.enabled = True

    def prop(self, data, name, text=None, **kw):
        assert name in data.bl_rna.properties, f"no property {name} on {data}"
        prop = data.bl_rna.properties[name]
        value = getattr(data, name)
        label = text if text is not None else prop.name
        if prop.type == "BOOLEAN":
            self.log.append(("prop", name, f"[{'x' if value else ' '}] {label}", self.depth))
            return
        if hasattr(value, "name"):
            value = value.name
        elif prop.type in {"INT", "FLOAT"} and getattr(prop, "array_length", 0):
            value = " x ".join(str(v) for v in value)
        self.log.append(("prop", name, f"{label}: {value}", self.depth))

    def operator(self, idname, text=None, **kw):
        import bpy

        cls = getattr(bpy.types, "REFLMORPH_OT_" + idname.split(".")[1], None)
        assert cls is not None, idname
        self.log.append(("operator", idname, text or cls.bl_label, self.depth))

    def label(self, text="", **kw):
        self.log.append(("label", "", text, self.depth))

    def progress(self, text="", factor=0.0, **kw):
        self.log.append(("progress", "", f"{text} ({100 * factor:.0f}%)", self.depth))

    def row(self, **kw):
        return self

    def column(self, **kw):
        return self

    def box(self, **kw):
        return RecordingLayout(self.log, self.depth + 1)


def draw_panel(panel_cls, context) -> list:
    """What ``panel_cls.draw`` shows: (kind, name, text, depth) rows."""
    log = []
    panel_cls.draw(type("Panel", (), {"layout": RecordingLayout(log)})(), context)
    return log
