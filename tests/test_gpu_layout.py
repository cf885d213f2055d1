"""The layouts of core.gpu_layout without a GPU: numpy packs and unpacks every field back,
std140 offsets, the GLSL each declares, and declarations the layout refuses."""

import numpy as np
import pytest

from addon.core import gpu_layout
from addon.core.gpu_layout import Field, Member, TexelRecord, UniformStruct

_SHAPES = {"float": (), "int": (), "vec2": (2,), "vec3": (3,), "vec4": (4,), "mat3": (3, 3), "mat3x2": (2, 3)}
RECORDS = [r for r in vars(gpu_layout).values() if isinstance(r, TexelRecord)]
STRUCTS = [s for s in vars(gpu_layout).values() if isinstance(s, UniformStruct)]


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.name)
def test_record_round_trip(record):
    rng = np.random.default_rng(1)
    values = {f.name: rng.normal(size=(7,) + _SHAPES[f.type]).astype(np.float32) for f in record.fields}
    packed = record.pack(**values)
    assert packed.shape == (7, record.texels, 4)
    back = record.unpack(packed)
    for f in record.fields:
        assert np.array_equal(back[f.name], values[f.name]), f.name
    glsl = record.glsl()
    assert f"struct {record.name} {{" in glsl and f"unpack_{record.name}(" in glsl and f"store_{record.name}(" in glsl
    assert all(f"  {f.type} {f.name};" in glsl for f in record.fields)


def _random(struct, rng):
    out = {}
    for m in struct.members:
        if isinstance(m.type, UniformStruct):
            one = [_random(m.type, rng) for _ in range(max(m.count, 1))]
            out[m.name] = one[0] if m.count == 0 else {k: np.stack([o[k] for o in one]) for k in one[0]}
        elif m.type == "int":
            out[m.name] = int(rng.integers(-100, 100))
        elif m.type == "float":
            out[m.name] = float(np.float32(rng.normal()))
        else:
            out[m.name] = rng.normal(size=(m.count,) + _SHAPES[m.type] if m.count else _SHAPES[m.type]).astype(np.float32)
    return out


def _equal(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    return np.array_equal(np.asarray(a, np.float64), np.asarray(b, np.float64))


@pytest.mark.parametrize("struct", STRUCTS, ids=lambda s: s.name)
def test_struct_round_trip(struct):
    values = _random(struct, np.random.default_rng(2))
    packed = struct.pack(**values)
    assert packed.dtype == np.float32 and packed.size * 4 == struct.nbytes and struct.nbytes % 16 == 0
    assert _equal(struct.unpack(packed), values)
    assert f"struct {struct.name} {{" in struct.glsl()


def test_std140_offsets():
    s = UniformStruct("S", [Member("a", "float", ""), Member("b", "vec2", ""), Member("c", "vec4", "", 2),
                            Member("d", "int", ""), Member("e", "vec2", ""), Member("f", "float", "")])
    assert s.offsets == {"a": 0, "b": 8, "c": 16, "d": 48, "e": 56, "f": 64} and s.nbytes == 80
    nested = UniformStruct("T", [Member("x", "float", ""), Member("s", s, "", 2), Member("y", "float", "")])
    assert nested.offsets == {"x": 0, "s": 16, "y": 176} and nested.nbytes == 192
    assert nested.glsl().index("struct S {") < nested.glsl().index("struct T {")


def test_a_short_vec4_is_padded_and_a_scalar_set_in_place():
    s = UniformStruct("S", [Member("p", "vec4", "xyz"), Member("n", "int", ""), Member("w", "float", "")])
    buf = s.pack(p=[1.0, 2.0, 3.0], n=5, w=0.5)
    assert buf[:4].tolist() == [1.0, 2.0, 3.0, 0.0]
    s.set(buf, n=9, w=1.5)
    assert s.unpack(buf)["n"] == 9 and s.unpack(buf)["w"] == 1.5


def test_matrices_in_numpy_order():
    """A mat3 is stored row-major, M[i][k] at float 3 i + k (GLSL gets m * x == M @ x)."""
    r = TexelRecord("M", [Field("m", "mat3", ""), Field("g", "mat3x2", "")])
    M, G = np.arange(9.0).reshape(1, 3, 3), np.arange(6.0).reshape(1, 2, 3) + 10
    flat = r.pack(m=M, g=G).reshape(-1)
    assert flat[:15].tolist() == list(range(9)) + list(range(10, 16))
    glsl = r.glsl()
    assert "v.m = mat3(t0.x, t0.w, t1.z, t0.y, t1.x, t1.w, t0.z, t1.y, t2.x);" in glsl  # columns of M
    assert "v.g = mat3x2(t2.y, t3.x, t2.z, t3.y, t2.w, t3.z);" in glsl


def test_refused_declarations():
    with pytest.raises(ValueError, match="Metal"):
        UniformStruct("S", [Member("a", "float", "", 8)])
    with pytest.raises(ValueError, match="not allowed"):
        UniformStruct("S", [Member("a", "vec3", "")])
    with pytest.raises(ValueError, match="twice"):
        TexelRecord("R", [Field("a", "float", ""), Field("a", "vec2", "")])
    with pytest.raises(KeyError, match="missing"):
        gpu_layout.MESH_TRIANGLE.pack()
