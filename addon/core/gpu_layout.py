"""GPU data layouts, each declared once: uniform structs and texel records.

A layout names its fields in order. From that one list come both the GLSL the shaders include
(``glsl()``) and the numpy packer that fills the buffer or texture (``pack``, with ``unpack``
for reading back and for tests), so the two sides cannot disagree about where a value lives.
A new field is one more line here; the shaders read it by name.

Uniform structs (UniformStruct) are laid out as std140 (uniform blocks on OpenGL and Vulkan),
restricted to what Metal's struct layout agrees with: members of type float, int, vec2, vec4,
nested structs, and arrays of vec4 or of structs. vec3 and arrays of scalars are refused: their
std140 size or stride (16 bytes) differs from Metal's (12, 4). A vec4 member may be given fewer
components (a point's xyz): the rest is zero.

Texel records (TexelRecord) are N RGBA32F texels per item (a vertex, a ray-map texel, a seed
cell): float, vec2, vec3, vec4, mat3 and mat3x2 fields packed one after another in declaration
order (a field may straddle two texels). A matrix is a numpy (3, 3) or (2, 3) array M,
row-major; its GLSL value m (mat3, mat3x2: GLSL names columns first) satisfies m * x == M @ x.
The GLSL declares the struct ``Name``, ``TEXELS_PER_NAME`` (Name in capitals and underscores),
``Name unpack_Name(vec4 t0, ..)``, ``void pack_Name(Name v, out vec4 t0, ..)`` and the macros
``fetch_Name(FETCH, base)`` = ``unpack_Name(FETCH(base + 0), FETCH(base + 1), ..)`` and
``store_Name(STORE, base, v)``, which calls ``STORE(base + k, t_k)`` for each texel.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

# Uniform member types: (bytes, alignment) in std140.
_UNIFORM_TYPES = {"float": (4, 4), "int": (4, 4), "vec2": (8, 8), "vec4": (16, 16)}
# Texel field types: floats per item; matrices' numpy shapes (rows, columns).
_TEXEL_TYPES = {"float": 1, "vec2": 2, "vec3": 3, "vec4": 4, "mat3": 9, "mat3x2": 6}
_MATRICES = {"mat3": (3, 3), "mat3x2": (2, 3)}
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*$")


def _round_up(n: int, to: int) -> int:
    return -(-n // to) * to


def _snake(name: str) -> str:
    """CamelCase as CAMEL_CASE."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).upper()


def _check_name(name: str):
    if not _NAME.match(name) or name.startswith("gl_"):
        raise ValueError(f"'{name}' is not a usable GLSL name")


@dataclass(frozen=True)
class Member:
    """A uniform struct member: ``type`` a type name or a UniformStruct; ``count`` > 0 makes it
    an array."""

    name: str
    type: "str | UniformStruct"
    doc: str
    count: int = 0


class UniformStruct:
    """A uniform block's struct, std140 (see the module docstring for the members allowed)."""

    def __init__(self, name: str, members: list[Member]):
        _check_name(name)
        self.name = name
        self.members = list(members)
        self.offsets: dict[str, int] = {}
        offset = 0
        for m in self.members:
            _check_name(m.name)
            size, align = self._size_align(m)
            offset = _round_up(offset, align)
            self.offsets[m.name] = offset
            offset += size
        self.nbytes = _round_up(offset, 16)
        if len(self.offsets) != len(self.members):
            raise ValueError(f"{name} names a member twice")

    @staticmethod
    def _size_align(m: Member) -> tuple[int, int]:
        if isinstance(m.type, UniformStruct):
            size = m.type.nbytes
        elif m.type in _UNIFORM_TYPES:
            size, align = _UNIFORM_TYPES[m.type]
            if m.count == 0:
                return size, align
            if size != 16:
                raise ValueError(f"{m.name}: arrays of {m.type} lay out differently on Metal; use vec4[{-(-m.count * size // 16)}]")
        else:
            raise ValueError(f"{m.name}: type {m.type} is not allowed in a uniform struct (see gpu_layout)")
        return size * max(m.count, 1), 16

    @property
    def floats(self) -> int:
        return self.nbytes // 4

    def glsl(self) -> str:
        """The struct's declaration, after those of the structs it holds."""
        out, seen = [], set()
        self._declare(out, seen)
        return "\n".join(out)

    def _declare(self, out: list, seen: set):
        for m in self.members:
            if isinstance(m.type, UniformStruct) and m.type.name not in seen:
                m.type._declare(out, seen)
        lines = [f"struct {self.name} {{"]
        for m in self.members:
            type_name = m.type.name if isinstance(m.type, UniformStruct) else m.type
            array = f"[{m.count}]" if m.count else ""
            lines.append(f"  {type_name} {m.name}{array};  /* {m.doc} */")
        lines.append("};")
        out.append("\n".join(lines))
        seen.add(self.name)

    def pack(self, **values) -> np.ndarray:
        """Every member's value by name: a float32 buffer of ``floats`` (ints bit-cast)."""
        buf = np.zeros(self.floats, np.float32)
        self._write(buf, 0, values)
        return buf

    def set(self, buf: np.ndarray, **values):
        """Change some members of a packed buffer in place (the rest stays)."""
        members = {m.name: m for m in self.members}
        for name, v in values.items():
            self._write_member(buf, 0, members[name], v)

    def _write(self, buf: np.ndarray, base: int, values: dict):
        extra = set(values) - set(self.offsets)
        missing = set(self.offsets) - set(values)
        if extra or missing:
            raise KeyError(f"{self.name}: missing {sorted(missing)}, unknown {sorted(extra)}")
        for m in self.members:
            self._write_member(buf, base, m, values[m.name])

    def _write_member(self, buf: np.ndarray, base: int, m: Member, v):
        at = (base + self.offsets[m.name]) // 4
        if isinstance(m.type, UniformStruct):
            items = [v] if m.count == 0 else [{k: x[i] for k, x in v.items()} for i in range(m.count)]
            for i, item in enumerate(items):
                m.type._write(buf, base + self.offsets[m.name] + i * m.type.nbytes, item)
        elif m.type == "int":
            buf[at: at + 1].view(np.int32)[0] = int(v)
        else:
            width = _UNIFORM_TYPES[m.type][0] // 4
            rows = np.asarray(v, np.float32).reshape(max(m.count, 1), -1)
            if rows.shape[1] > width:
                raise ValueError(f"{self.name}.{m.name}: {rows.shape[1]} components for a {m.type}")
            block = buf[at: at + width * max(m.count, 1)].reshape(-1, width)
            block[:, : rows.shape[1]] = rows

    def unpack(self, buf: np.ndarray, base: int = 0) -> dict:
        """The members' values from a packed buffer (arrays of structs: a dict of stacked fields)."""
        buf = np.asarray(buf, np.float32)
        out = {}
        for m in self.members:
            at = base + self.offsets[m.name]
            if isinstance(m.type, UniformStruct):
                items = [m.type.unpack(buf, at + i * m.type.nbytes) for i in range(max(m.count, 1))]
                out[m.name] = items[0] if m.count == 0 else {k: np.stack([d[k] for d in items]) for k in items[0]}
            elif m.type == "int":
                out[m.name] = int(buf[at // 4: at // 4 + 1].view(np.int32)[0])
            else:
                width = _UNIFORM_TYPES[m.type][0] // 4
                block = buf[at // 4: at // 4 + width * max(m.count, 1)].reshape(-1, width)
                out[m.name] = float(block[0, 0]) if m.type == "float" else (block if m.count else block[0])
        return out


@dataclass(frozen=True)
class Field:
    """A texel record's field."""

    name: str
    type: str
    doc: str


class TexelRecord:
    """N RGBA32F texels per item (see the module docstring)."""

    def __init__(self, name: str, fields: list[Field]):
        _check_name(name)
        self.name = name
        self.fields = list(fields)
        self.offsets: dict[str, int] = {}
        offset = 0
        for f in self.fields:
            _check_name(f.name)
            if f.type not in _TEXEL_TYPES:
                raise ValueError(f"{name}.{f.name}: type {f.type} is not a texel field type")
            self.offsets[f.name] = offset
            offset += _TEXEL_TYPES[f.type]
        if len(self.offsets) != len(self.fields):
            raise ValueError(f"{name} names a field twice")
        self.texels = -(-offset // 4)

    def _slots(self, f: Field) -> list[str]:
        """The GLSL expression of each of the field's floats, in numpy order."""
        at = self.offsets[f.name]
        return [f"t{(at + k) // 4}.{'xyzw'[(at + k) % 4]}" for k in range(_TEXEL_TYPES[f.type])]

    @staticmethod
    def _components(f: Field) -> list[str]:
        """Each float of the field in GLSL, numpy order (a matrix's row-major M[i][k] is m[k][i])."""
        if f.type == "float":
            return [f"v.{f.name}"]
        if f.type in _MATRICES:
            rows, cols = _MATRICES[f.type]
            return [f"v.{f.name}[{k}][{i}]" for i in range(rows) for k in range(cols)]
        return [f"v.{f.name}.{'xyzw'[k]}" for k in range(_TEXEL_TYPES[f.type])]

    def glsl(self) -> str:
        texels = range(self.texels)
        params = ", ".join(f"vec4 t{k}" for k in texels)
        lines = [f"#define TEXELS_PER_{_snake(self.name)} {self.texels}", f"struct {self.name} {{"]
        lines += [f"  {f.type} {f.name};  /* {f.doc} */" for f in self.fields]
        lines += ["};", "", f"{self.name} unpack_{self.name}({params})", "{", f"  {self.name} v;"]
        for f in self.fields:
            slots = self._slots(f)
            if f.type == "float":
                lines.append(f"  v.{f.name} = {slots[0]};")
            elif f.type in _MATRICES:  # numpy row-major -> GLSL column-major
                rows, cols = _MATRICES[f.type]
                columns = [slots[i * cols + k] for k in range(cols) for i in range(rows)]
                lines.append(f"  v.{f.name} = {f.type}({', '.join(columns)});")
            else:
                lines.append(f"  v.{f.name} = {f.type}({', '.join(slots)});")
        lines += ["  return v;", "}", ""]
        lines += [f"void pack_{self.name}({self.name} v, {', '.join(f'out vec4 t{k}' for k in texels)})", "{"]
        lines += [f"  t{k} = vec4(0.0);" for k in texels]
        for f in self.fields:
            lines += [f"  {slot} = {value};" for slot, value in zip(self._slots(f), self._components(f))]
        lines += ["}", ""]
        fetches = ", ".join(f"FETCH((base) + {k})" for k in texels)
        lines.append(f"#define fetch_{self.name}(FETCH, base) unpack_{self.name}({fetches})")
        temps = ", ".join(f"store_t{k}" for k in texels)
        stores = " ".join(f"STORE((base) + {k}, store_t{k});" for k in texels)
        lines.append(f"#define store_{self.name}(STORE, base, v) {{ vec4 {temps}; pack_{self.name}(v, {temps}); {stores} }}")
        return "\n".join(lines)

    def pack(self, **values) -> np.ndarray:
        """Every field's per-item values by name (leading axis: items): (items, texels, 4) float32."""
        extra = set(values) - set(self.offsets)
        missing = set(self.offsets) - set(values)
        if extra or missing:
            raise KeyError(f"{self.name}: missing {sorted(missing)}, unknown {sorted(extra)}")
        n = len(np.asarray(values[self.fields[0].name]))
        flat = np.zeros((n, self.texels * 4), np.float32)
        for f in self.fields:
            width = _TEXEL_TYPES[f.type]
            v = np.asarray(values[f.name], np.float32).reshape(n, width)
            at = self.offsets[f.name]
            flat[:, at: at + width] = v
        return flat.reshape(n, self.texels, 4)

    def unpack(self, texels: np.ndarray) -> dict:
        """The fields of packed items ((items, texels, 4) or (items * texels, 4))."""
        flat = np.asarray(texels, np.float32).reshape(-1, self.texels * 4)
        out = {}
        for f in self.fields:
            at, width = self.offsets[f.name], _TEXEL_TYPES[f.type]
            v = flat[:, at: at + width]
            out[f.name] = v[:, 0] if f.type == "float" else v.reshape(-1, *_MATRICES[f.type]) if f.type in _MATRICES else v
        return out


# -- the layouts ---------------------------------------------------------------------------------

MAP_CAMERA = UniformStruct("MapCamera", [
    Member("origin", "vec4", "xyz: the sampling location (raymap.RayMapCamera)"),
    Member("forward", "vec4", "xyz: unit axis of the map"),
    Member("right", "vec4", "xyz: unit, along columns j"),
    Member("up", "vec4", "xyz: unit, along rows i"),
    Member("window", "vec4", "x0, x1, y0, y1 on the image plane at distance 1"),
])

CELL = UniformStruct("CellParams", [
    Member("location", "vec4", "xyz: corner c's sampling location (grid.CORNER_OFFSETS order)", 8),
    Member("weight", "vec4", "corner c's trilinear weight at [c / 4][c % 4]", 2),
    Member("order", "vec4", "the corners, heaviest first: k-th at [k / 4][k % 4]", 2),
    Member("eye", "vec4", "xyz: the eye"),
])

BLEND_PARAMS = UniformStruct("BlendParams", [
    Member("cell", CELL, "the eye's cell"),
    Member("camera", MAP_CAMERA, "corner c's ray map of the layer's reflector (the polish's)", 8),
    Member("has_map", "vec4", "1 where corner c has this layer's ray map, at [c / 4][c % 4]", 2),
    Member("agree_angle", "float", "corners show the same image within this angle (morph.agreeing)"),
    Member("trivial_distance", "float", "below this path after the reflector a point is its own image"),
    Member("image", "int", "the layer's image drawn (projection.IMAGES)"),
    Member("polish", "int", "1: a first-bounce layer, polished at the eye (morph.polish); 0: blended only"),
])

MORPH_PARAMS = UniformStruct("MorphParams", [
    Member("cell", CELL, "the eye's cell"),
    Member("camera", MAP_CAMERA, "corner c's ray map of the layer's first reflector", 8),
    Member("has_layer", "vec4", "1 where corner c has this layer and image, at [c / 4][c % 4]", 2),
    Member("has_map", "vec4", "1 where corner c has this layer's ray maps (any image), at [c / 4][c % 4]", 2),
    Member("box_lo", "vec4", "xyz: the scene box (the coarse seed grid)"),
    Member("box_hi", "vec4", "xyz"),
    Member("fine_lo", "vec4", "xyz: the fine seed grid's box, around the reflectors (gpu_data.fine_box)"),
    Member("fine_hi", "vec4", "xyz"),
    Member("vertex_count", "int", "vertices of the mesh morphed"),
    Member("bounces", "int", "bounces of the layer: ray maps per corner in the maps texture"),
    Member("trivial_distance", "float", "below this path after the last bounce a point is its own image"),
    Member("agree_angle", "float", "corners show the same image within this angle (morph.agreeing)"),
    Member("image", "int", "the layer's image this dispatch solves for (projection.IMAGES)"),
])

# Corner projections of static vertices (the CPU path): per vertex and corner.
CORNER_PROJECTION = TexelRecord("CornerProjection", [
    Field("reflection_point", "vec3", "A, on the first reflector"),
    Field("path_after", "float", "path length from A to the point; gpu_data.UNSEEN where the corner does not see it"),
    Field("path_gradient", "vec3", "d path_after / d eye"),
    Field("eye_jacobian", "mat3", "d A / d eye"),
])

# One texel of a layer's ray map (patches.PatchTable.texels).
RAY_SEGMENT = TexelRecord("RaySegment", [
    Field("start", "vec3", "S: where the segment starts (on the last reflector)"),
    Field("path_before", "float", "path length from the sampling location to S"),
    Field("direction", "vec3", "R: the segment's direction (not unit)"),
    Field("length", "float", "segment length; gpu_data.flag_invalid(length) where the patch cell "
          "starting at this texel is not valid"),
])

# A seed grid cell (gpu_data.seed_grids): where Newton starts for a point in it.
SEED_CELL = TexelRecord("SeedCell", [
    Field("pixel", "vec2", "ray-map coordinates (ci, cj) to start from"),
    Field("status", "float", "gpu_data.SEED_SOLVED, SEED_CLOSEST or SEED_NONE"),
    Field("pixel_gradient", "mat3x2", "rows d ci / dP, d cj / dP at the cell centre (SEED_SOLVED only)"),
])

# A mesh vertex on the GPU path (object space).
MESH_VERTEX = TexelRecord("MeshVertex", [
    Field("position", "vec3", "object space"),
    Field("normal", "vec3", "object space"),
    Field("uv", "vec2", "texture coordinates"),
    Field("owner", "float", "the reflector the vertex lies on, -1 for none (its own image is no reflection)"),
])

MESH_TRIANGLE = TexelRecord("MeshTriangle", [
    Field("vertices", "vec3", "the three vertex indices (exact in float32 below 2^24)"),
])

# What the GPU morph writes per vertex and layer, and its draw reads.
MORPHED_VERTEX = TexelRecord("MorphedVertex", [
    Field("virtual_point", "vec3", "where the vertex is drawn: on the eye's ray through A, at the path length"),
    Field("seen", "float", "1 where the blend shows the vertex, gpu_data.SETTLED where it is settled, else 0"),
    Field("pixel", "vec2", "the heaviest corner's ray-map coordinates of the blended A (the straddle test)"),
    Field("mapped", "float", "1 where that pixel is known (A in front of that map), else 0"),
    Field("uv", "vec2", "texture coordinates"),
    Field("world", "vec3", "world position (shading, and the position output mode)"),
    Field("normal", "vec3", "world normal"),
])
