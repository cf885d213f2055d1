"""Cycles ground truth, headless: a pretty render, and an exact "what does each pixel see" render.

``render_cycles`` is a plain Cycles CPU render of the scene as it is (its materials, lights and world).
``render_positions`` renders, for every pixel, the world position of the diffuse surface point seen
through it, directly or through any number of mirror bounces (the reflectors become perfect mirrors),
whether the pixel's first hit is a reflector, and which diffuse object is seen. The recipe is:

- 1 sample per pixel, Gaussian filter of width 0.01: the camera ray goes through the pixel centre;
- through ``view_layer.material_override``, one temporary material for every object: reflectors
  (``ob.reflmorph.reflector``) a white Principled BSDF with metallic 1 and roughness 0, every other
  object emission only with colour = Geometry Position (strength 1); a second render with colour =
  (object id, 0, 0) names the object. The two branches are told apart by the Object Info node's
  Object Index, a temporary ``pass_index`` (reflectors 1, diffuse object k gets k + 2);
- through ``view_layer.world_override``, a black world; lights hidden from the render; clamps 0,
  Filter Glossy 0, caustics on, glossy bounces for the reflections asked for, view transform Standard;
- a multilayer float32 uncompressed EXR (Combined, Position, Object Index) read back with the numpy
  reader below (Blender 5.0 writes multilayer EXR as multi-part files).

Nothing here leaves a trace: every setting, pass index, override and visibility changed is put back
and the temporary material and world are deleted (the .blend saved afterwards is the same as before).
Needs only bpy and numpy; runs in background mode (the bpy module).

Timings here (2-core x86-64 VM, CPU, the four sample scenes, +-30 %):
- ``render_positions`` (two 1-spp renders and the EXR read-back): 0.07-0.2 s at 256^2, 0.25-0.6 s at 512^2.
- ``render_cycles`` at 64 spp: 2.5-6 s at 256^2, 10-28 s at 512^2 (two_mirrors, many bounces, slowest).

Limitation: objects drawn only through instancing (a collection instance whose objects are not in the
scene) get no id: they read as background.
"""

from __future__ import annotations

import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from ..core.compare import MirrorError, mirror_error
from .scene import is_reflector
from .versions import node_tree, with_media_type

# Everything Cycles renders (a wider set than the add-on reflects, scene.GEOMETRY_TYPES).
RENDERED_TYPES = {"MESH", "CURVE", "SURFACE", "META", "FONT", "CURVES", "POINTCLOUD", "VOLUME"}
MIRROR_PASS_INDEX = 1
FIRST_DIFFUSE_PASS_INDEX = 2
# The object index pass in the multilayer EXR: 5.x writes passes by name, 4.x by short name.
OBJECT_INDEX_CHANNELS = ("Object Index.X", "IndexOB.X")


@dataclass
class PositionFrame:
    """What every pixel sees (row 0 at the bottom, like bpy image pixels)."""

    position: np.ndarray  # (H, W, 3) float32: the diffuse surface point seen; NaN where the ray escapes
    mirror: np.ndarray  # (H, W) bool: the camera ray's first hit is a reflector
    object_index: np.ndarray  # (H, W) int: index into ``objects`` of the object seen, -1 for the background
    objects: list  # names of the diffuse objects
    surface: np.ndarray  # (H, W, 3) float32: the first hit (the mirror point on mirror pixels); NaN on background

    @property
    def judged(self) -> np.ndarray:
        """Mirror pixels that show an object."""
        return self.mirror & (self.object_index >= 0)

    def error_of(self, colour: np.ndarray) -> MirrorError:
        """How far a position-coded frame (H, W, 4; alpha: a point is shown) is from this truth
        on the mirror, including what it shows where the mirror shows only the background."""
        return mirror_error(self.position, self.judged, colour[..., :3], colour[..., 3] > 0.5,
                            sky=self.mirror & (self.object_index < 0))


# -- changing settings and putting them back ------------------------------------------------------

class _Undo:
    """Records every change so that ``restore`` puts the old values back (last change first)."""

    def __init__(self):
        self._steps = []

    def set(self, owner, attr, value):
        old = getattr(owner, attr)
        if hasattr(old, "__len__") and not isinstance(old, str) and not hasattr(old, "bl_rna"):
            old = tuple(old)
        self._steps.append(lambda: setattr(owner, attr, old))
        setattr(owner, attr, value)

    def set_in_order(self, owner, items):
        """Set several dependent properties (e.g. media_type before file_format); they are put back
        in the same order, not reversed."""
        old = [(a, getattr(owner, a)) for a, _ in items]

        def back():
            for a, v in old:
                try:
                    setattr(owner, a, v)
                except (TypeError, ValueError):  # not valid in the restored state: leave it
                    pass

        self._steps.append(back)
        for a, v in items:
            setattr(owner, a, v)

    def call(self, fn):
        self._steps.append(fn)

    def restore(self):
        errors = []
        while self._steps:
            try:
                self._steps.pop()()
            except Exception as e:  # keep restoring the rest
                errors.append(e)
        if errors:
            raise errors[0]


def _target_layer(scene):
    if scene == bpy.context.scene:
        return bpy.context.view_layer
    return scene.view_layers[0]


def _common(undo: _Undo, scene, camera, size, layer):
    """Render settings shared by both renders: engine, size, camera, one view layer, no post-processing."""
    r = scene.render
    if size is None:
        size = (int(r.resolution_x * r.resolution_percentage / 100), int(r.resolution_y * r.resolution_percentage / 100))
    w, h = int(size[0]), int(size[1])
    camera = camera or scene.camera
    if camera is None:
        raise ValueError("the scene has no camera")
    undo.set(scene, "camera", camera)
    undo.set(r, "engine", "CYCLES")
    undo.set(r, "resolution_x", w)
    undo.set(r, "resolution_y", h)
    undo.set(r, "resolution_percentage", 100)
    undo.set(r, "use_border", False)
    undo.set(r, "use_compositing", False)
    undo.set(r, "use_sequencer", False)
    undo.set(r, "use_stamp", False)
    undo.set(r, "use_freestyle", False)
    undo.set(r, "use_single_layer", False)
    undo.set(r, "use_file_extension", True)
    undo.set(r, "use_multiview", False)
    for vl in scene.view_layers:
        undo.set(vl, "use", vl == layer)
    undo.set(layer, "samples", 0)
    cy = scene.cycles
    undo.set(cy, "device", "CPU")
    undo.set(cy, "use_adaptive_sampling", False)
    if hasattr(cy, "use_sample_subset"):  # not in 4.2
        undo.set(cy, "use_sample_subset", False)
    undo.set(cy, "time_limit", 0.0)
    undo.set(cy, "use_layer_samples", "USE")
    return w, h, camera


def _render(scene, path_stem: Path):
    scene.render.filepath = str(path_stem)
    bpy.ops.render.render(write_still=True, scene=scene.name)
    found = sorted(path_stem.parent.glob(path_stem.name + "*.exr"))
    if not found:
        raise RuntimeError(f"Cycles wrote no EXR at {path_stem}*")
    return found[-1]


def _exr_output(undo: _Undo, scene, multilayer: bool):
    s = scene.render.image_settings
    undo.set_in_order(s, with_media_type(s, "MULTI_LAYER_IMAGE" if multilayer else "IMAGE",
                                         [("file_format", "OPEN_EXR_MULTILAYER" if multilayer else "OPEN_EXR"),
                                          ("color_depth", "32"), ("exr_codec", "NONE"), ("color_mode", "RGBA")]))


# -- the pretty render ----------------------------------------------------------------------------

def render_cycles(scene=None, camera=None, size=None, samples: int = 64, denoise: bool = False,
                  caustics: bool = False) -> np.ndarray:
    """A Cycles CPU render of the scene as it is: (H, W, 4) float32 linear RGBA, row 0 at the bottom.

    ``size`` (W, H) defaults to the scene's output size; ``camera`` to the scene's camera. Only the
    render settings change (engine, size, samples, output), and they are put back. Caustics (the sun
    reflected by a mirror onto the floor: fireflies at low sample counts) are off unless ``caustics``.
    ``denoise`` runs OpenImageDenoise when this build has it.

    Cost here (2-core VM, the sample scenes, 64 spp): 2.5-6 s at 256^2, 10-28 s at 512^2.
    """
    scene = scene or bpy.context.scene
    undo = _Undo()
    with tempfile.TemporaryDirectory(prefix="reflmorph-cycles-") as tmp:
        try:
            undo.set(scene.render, "filepath", scene.render.filepath)
            w, h, _ = _common(undo, scene, camera, size, _target_layer(scene))
            cy = scene.cycles
            undo.set(cy, "samples", int(samples))
            undo.set(cy, "use_denoising", bool(denoise))
            if not caustics:
                undo.set(cy, "caustics_reflective", False)
                undo.set(cy, "caustics_refractive", False)
            _exr_output(undo, scene, multilayer=False)
            try:
                path = _render(scene, Path(tmp) / "pretty")
            except RuntimeError:
                if not denoise:
                    raise
                cy.use_denoising = False  # no denoiser in this build: render without it
                path = _render(scene, Path(tmp) / "pretty")
            ch = read_exr(path)
        finally:
            undo.restore()
    rgba = np.stack([ch[c] for c in ("R", "G", "B", "A")], axis=-1)
    assert rgba.shape == (h, w, 4), rgba.shape
    return np.ascontiguousarray(rgba[::-1], dtype=np.float32)


# -- the position-coded render --------------------------------------------------------------------

def _override_material(name: str, code: str):
    """One material for every object: a perfect mirror where Object Index == 1 (the reflectors),
    elsewhere emission only with colour = position (``code='position'``) or (pass_index, 0, 0)."""
    m = bpy.data.materials.new(name)
    nt = node_tree(m)
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.target = "CYCLES"
    info = nt.nodes.new("ShaderNodeObjectInfo")
    is_mirror = nt.nodes.new("ShaderNodeMath")
    is_mirror.operation = "COMPARE"
    nt.links.new(info.outputs["Object Index"], is_mirror.inputs[0])
    is_mirror.inputs[1].default_value = float(MIRROR_PASS_INDEX)
    is_mirror.inputs[2].default_value = 0.5
    emission = nt.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    if code == "position":
        geometry = nt.nodes.new("ShaderNodeNewGeometry")
        nt.links.new(geometry.outputs["Position"], emission.inputs["Color"])
    else:
        combine = nt.nodes.new("ShaderNodeCombineXYZ")
        nt.links.new(info.outputs["Object Index"], combine.inputs["X"])
        nt.links.new(combine.outputs["Vector"], emission.inputs["Color"])
    chrome = nt.nodes.new("ShaderNodeBsdfPrincipled")
    chrome.inputs["Base Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    chrome.inputs["Metallic"].default_value = 1.0
    chrome.inputs["Roughness"].default_value = 0.0
    mix = nt.nodes.new("ShaderNodeMixShader")
    nt.links.new(is_mirror.outputs["Value"], mix.inputs["Fac"])
    nt.links.new(emission.outputs["Emission"], mix.inputs[1])
    nt.links.new(chrome.outputs["BSDF"], mix.inputs[2])
    nt.links.new(mix.outputs["Shader"], out.inputs["Surface"])
    m.cycles.emission_sampling = "NONE"  # not a light: negative "light" would upset light sampling
    return m


def _black_world(name):
    w = bpy.data.worlds.new(name)
    w.color = (0.0, 0.0, 0.0)
    bg = node_tree(w).nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
        bg.inputs["Strength"].default_value = 0.0
    return w


def render_positions(scene=None, camera=None, size=None, reflections: int = 8) -> PositionFrame:
    """The diffuse point every pixel sees (directly or via mirrors), the mirror mask and object ids.

    ``size`` (W, H) defaults to the scene's output size; ``camera`` to the scene's camera;
    ``reflections`` is the most mirror reflections followed, as the add-on's ``bounces`` (a ray
    still on a mirror after that is background). Cycles counts one fewer: a mirror seen with 0
    glossy bounces already shows what it reflects.
    Positions are exact against the mesh to ~1e-6 units, except at grazing mirror pixels (reflected
    ray within ~3 degrees of the facet plane) where Cycles bends the shading normal (up to ~0.2 units).

    Cost here (2-core VM, the sample scenes): two 1-spp renders, 0.07-0.2 s at 256^2 and 0.25-0.6 s at
    512^2 in all (the EXR read-back is ~15 ms at 256^2, ~50 ms at 512^2).
    """
    scene = scene or bpy.context.scene
    bounces = reflections - 1
    layer = _target_layer(scene)
    geometry = [ob for ob in scene.objects if ob.type in RENDERED_TYPES]
    diffuse = sorted((ob for ob in geometry if not is_reflector(ob)), key=lambda ob: ob.name)
    undo = _Undo()
    temp = []
    with tempfile.TemporaryDirectory(prefix="reflmorph-cycles-") as tmp:
        try:
            undo.set(scene.render, "filepath", scene.render.filepath)
            w, h, _ = _common(undo, scene, camera, size, layer)
            r, cy = scene.render, scene.cycles
            undo.set(r, "use_motion_blur", False)
            undo.set(r, "film_transparent", True)  # alpha 0 where the camera ray escapes
            for attr, value in (("samples", 1), ("use_denoising", False), ("pixel_filter_type", "GAUSSIAN"),
                                ("filter_width", 0.01), ("seed", 0), ("use_animated_seed", False),
                                ("max_bounces", bounces), ("glossy_bounces", bounces), ("diffuse_bounces", 0),
                                ("transmission_bounces", 0), ("volume_bounces", 0),
                                ("transparent_max_bounces", bounces), ("min_light_bounces", 0),
                                ("min_transparent_bounces", 0), ("sample_clamp_direct", 0.0),
                                ("sample_clamp_indirect", 0.0), ("blur_glossy", 0.0), ("caustics_reflective", True),
                                ("caustics_refractive", True), ("film_exposure", 1.0), ("use_fast_gi", False),
                                ("use_guiding", False), ("use_camera_cull", False), ("use_distance_cull", False)):
                undo.set(cy, attr, value)
            vs = scene.view_settings
            view = [("view_transform", "Standard"), ("look", "None"), ("exposure", 0.0), ("gamma", 1.0),
                    ("use_curve_mapping", False), ("use_white_balance", False)]
            undo.set_in_order(vs, [(a, v) for a, v in view if hasattr(vs, a)])  # no white balance in 4.2
            undo.set(layer, "use_pass_combined", True)
            undo.set(layer, "use_pass_position", True)
            undo.set(layer, "use_pass_object_index", True)
            for ob in scene.objects:
                if ob.type == "LIGHT":
                    undo.set(ob, "hide_render", True)
            for ob in geometry:
                if is_reflector(ob):
                    undo.set(ob, "pass_index", MIRROR_PASS_INDEX)
            for k, ob in enumerate(diffuse):
                undo.set(ob, "pass_index", FIRST_DIFFUSE_PASS_INDEX + k)
            world = _black_world("reflmorph-truth-world")
            temp.append(world)
            undo.set(layer, "world_override", world)
            _exr_output(undo, scene, multilayer=True)
            channels = {}
            for code in ("position", "id"):
                mat = _override_material(f"reflmorph-truth-{code}", code)
                temp.append(mat)
                undo.set(layer, "material_override", mat)
                channels[code] = read_exr(_render(scene, Path(tmp) / code))
        finally:
            undo.restore()
            for idb in temp:
                (bpy.data.materials if isinstance(idb, bpy.types.Material) else bpy.data.worlds).remove(idb)
    pos_ch, id_ch = channels["position"], channels["id"]
    prefix = _layer_prefix(pos_ch, layer.name)
    flip = (slice(None, None, -1),)
    colour = np.stack([pos_ch[prefix + "Combined." + c] for c in "RGB"], axis=-1)[flip]
    alpha = id_ch[prefix + "Combined.A"][flip]
    surface = np.stack([pos_ch[prefix + "Position." + c] for c in "XYZ"], axis=-1)[flip]
    index_name = next((prefix + c for c in OBJECT_INDEX_CHANNELS if prefix + c in id_ch), None)
    if index_name is None:
        raise KeyError(f"no object index pass among {sorted(id_ch)}")
    index_pass = np.rint(id_ch[index_name][flip]).astype(np.int64)
    code = np.rint(id_ch[prefix + "Combined.R"][flip]).astype(np.int64)
    object_index = np.where(code >= FIRST_DIFFUSE_PASS_INDEX, code - FIRST_DIFFUSE_PASS_INDEX, -1)
    object_index[object_index >= len(diffuse)] = -1
    position = np.where((object_index >= 0)[..., None], colour, np.nan).astype(np.float32)
    surface = np.where((alpha > 0.5)[..., None], surface, np.nan).astype(np.float32)
    assert position.shape == (h, w, 3), position.shape
    return PositionFrame(np.ascontiguousarray(position), np.ascontiguousarray(index_pass == MIRROR_PASS_INDEX),
                         np.ascontiguousarray(object_index), [ob.name for ob in diffuse], np.ascontiguousarray(surface))


def _layer_prefix(channels: dict, layer_name: str) -> str:
    if f"{layer_name}.Combined.R" in channels:
        return f"{layer_name}."
    for k in channels:
        if k.endswith("Combined.R"):
            return k[: -len("Combined.R")]
    raise KeyError(f"no Combined pass among {sorted(channels)}")


# -- a small EXR reader ---------------------------------------------------------------------------

def read_exr(path) -> dict:
    """Channels of an uncompressed scanline EXR, single- or multi-part (what Blender writes with
    ``exr_codec='NONE'``; Blender 5.0 writes multilayer EXR as one part per pass).

    Returns {channel name: float32 (H, W)}, row 0 = the TOP of the image (EXR order).
    """
    b = Path(path).read_bytes()
    magic, version = struct.unpack_from("<II", b, 0)
    if magic != 20000630:
        raise ValueError(f"{path}: not an EXR file")
    if version & 0x200:
        raise ValueError(f"{path}: tiled EXR is not supported")
    multipart = bool(version & 0x1000)
    p = 8
    headers = []
    while True:
        hdr = {}
        while b[p] != 0:
            e = b.index(b"\0", p)
            name = b[p:e].decode()
            p = e + 1
            e = b.index(b"\0", p)
            typ = b[p:e].decode()
            p = e + 1
            (size,) = struct.unpack_from("<i", b, p)
            p += 4
            hdr[name] = (typ, b[p:p + size])
            p += size
        p += 1
        headers.append(hdr)
        if not multipart or b[p] == 0:
            break
    if multipart:
        p += 1
    parts = []
    for hdr in headers:
        if hdr["compression"][1][0] != 0:
            raise ValueError(f"{path}: compressed EXR is not supported (write it with exr_codec='NONE')")
        chans, c, q = [], hdr["channels"][1], 0
        while c[q] != 0:
            e = c.index(b"\0", q)
            name = c[q:e].decode()
            q = e + 1
            (pixel_type,) = struct.unpack_from("<i", c, q)
            q += 16  # pixel type, pLinear + reserved, xSampling, ySampling
            chans.append((name, pixel_type))  # 0 uint, 1 half, 2 float
        x0, y0, x1, y1 = struct.unpack("<4i", hdr["dataWindow"][1])
        parts.append((chans, y0, x1 - x0 + 1, y1 - y0 + 1))
        p += 8 * (y1 - y0 + 1)  # offset table: one scanline per chunk when uncompressed
    types = {0: np.uint32, 1: np.float16, 2: np.float32}
    out = {}
    for chans, _, w, h in parts:
        for name, pt in chans:
            out[name] = np.empty((h, w), types[pt])
    for _ in range(sum(part[3] for part in parts)):
        index = 0
        if multipart:
            (index,) = struct.unpack_from("<i", b, p)
            p += 4
        chans, y0, w, _ = parts[index]
        y, _size = struct.unpack_from("<ii", b, p)
        p += 8
        for name, pt in chans:
            out[name][y - y0] = np.frombuffer(b, types[pt], w, p)
            p += w * (2 if pt == 1 else 4)
    return {k: v.astype(np.float32) for k, v in out.items()}
