"""The parity harness: a GLSL function run in a small compute shader on test vectors, to be
compared with its numpy counterpart.

A kernel reads one ``Args`` record per vector (a TexelRecord: the vector's inputs), runs
``body`` (GLSL with ``a``, the Args, and ``r``, the Results to fill) and writes one ``Results``
record per vector. It is compiled from the same glsl/ files, layouts and constants as the
add-on's shaders; ``constants`` and ``edit`` change one of them on the GPU side only (a test
that the harness notices). Runs on any GPU context: llvmpipe here, a real GPU elsewhere.
"""

from __future__ import annotations

import gpu
import numpy as np

from addon.blender.gpu import sources
from addon.blender.gpu.textures import ROW_WIDTH, read_rows, row_image, row_texture
from addon.core.gpu_layout import Field, TexelRecord

LOCAL_SIZE = 64
# Every kernel's shader, kept to the end: Blender skips binding a shader whose address equals the
# one bound last, so a new shader allocated where a freed one was would run the freed one.
_SHADERS = []

_MAIN = """
#define ARGS_FETCH(k) texelFetch(inputs, row_texel(k), 0)
#define RESULTS_STORE(k, value) imageStore(outputs, row_texel(k), value)

void main()
{
  int i = int(gl_GlobalInvocationID.x);
  if (i >= count) {
    return;
  }
  Args a = fetch_Args(ARGS_FETCH, TEXELS_PER_ARGS * i);
  Results r;
  BODY
  store_Results(RESULTS_STORE, TEXELS_PER_RESULTS * i, r);
}
"""


def record(name: str, fields: dict) -> TexelRecord:
    """A TexelRecord from {field: type}."""
    return TexelRecord(name, [Field(k, t, "test vector") for k, t in fields.items()])


class Kernel:
    def __init__(self, files: tuple, args: dict, results: dict, body: str, records=(), structs=(), maps=False,
                 constants: dict | None = None, edit: dict | None = None):
        """``files``: glsl/ files the body calls (in order); ``records``, ``structs``: layouts
        they use; ``maps``: whether they read the ray maps (``maps``, a 2D array texture)."""
        self.args, self.results = record("Args", args), record("Results", results)
        self.maps = maps
        info = gpu.types.GPUShaderCreateInfo()
        info.local_group_size(LOCAL_SIZE)
        info.push_constant("INT", "count")
        info.sampler(0, "FLOAT_2D", "inputs")
        if maps:
            info.sampler(1, "FLOAT_2D_ARRAY", "maps")
        info.image(0, "RGBA32F", "FLOAT_2D", "outputs", qualifiers={"WRITE"})
        sources.define(info, {**sources.shared_constants(), **(constants or {})}, ROW_WIDTH=ROW_WIDTH)
        source = "\n".join([s.glsl() for s in structs]
                           + [sources.compose("rows", *files, records=tuple(records) + (self.args, self.results)),
                              _MAIN.replace("BODY", body)])
        for old, new in (edit or {}).items():
            assert old in source, f"the edit's text is not in the kernel: {old}"
            source = source.replace(old, new)
        info.compute_source(source)
        self.shader = gpu.shader.create_from_info(info)
        _SHADERS.append(self.shader)

    def run(self, maps=None, **values) -> dict:
        """The Results of each vector (Args fields by name, leading axis: vectors)."""
        packed = self.args.pack(**values)
        n = len(packed)
        inputs, outputs = row_texture(packed), row_image(n * self.results.texels)
        sh = self.shader
        sh.bind()
        sh.uniform_sampler("inputs", inputs)
        if self.maps:
            sh.uniform_sampler("maps", maps)
        sh.image("outputs", outputs)
        # After the samplers: Blender 5.3's uniform_sampler also writes the sampler's unit to
        # uniform location 0 (its OpenGL interface puts every sampler there), which is ``count``.
        sh.uniform_int("count", n)
        gpu.compute.dispatch(sh, -(-n // LOCAL_SIZE), 1, 1)
        return self.results.unpack(read_rows(outputs, n * self.results.texels))


def close(gpu_values, numpy_values, scale=1.0, rtol=1e-4) -> np.ndarray:
    """Per vector, whether the GPU's values equal numpy's at float32 tolerance: within ``rtol``
    of the values' magnitude (at least ``scale``)."""
    n = len(gpu_values)
    if n == 0:
        return np.zeros(0, bool)
    g = np.asarray(gpu_values, np.float64).reshape(n, -1)
    c = np.asarray(numpy_values, np.float64).reshape(n, -1)
    size = np.maximum(np.abs(c).max(axis=1), scale)
    return (np.abs(g - c).max(axis=1) <= rtol * size)
