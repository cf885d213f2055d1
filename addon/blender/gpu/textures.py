"""Records (core.gpu_layout) as textures, and read back: ROW_WIDTH texels a row in a 2D
texture (glsl/rows.glsl), or one array layer per texel of a record; and a viewport frame's
budget for making a new cell's textures (Budget)."""

from __future__ import annotations

import time

import gpu
import numpy as np

ROW_WIDTH = 4096
# A viewport's frame spends this long making a new cell's textures (a step, one texture or one
# piece of a part, takes up to ~35 ms on llvmpipe, and a frame takes at least one): the frame
# stays under issue 13's 50 ms and draws the cell it was in until the new one is whole.
UPLOAD_BUDGET_S = 0.015


class Budget:
    """A frame's time for making a new cell's textures: its first step is always taken (every
    frame makes progress), a later one only if it would end within UPLOAD_BUDGET_S, were it as
    long as the longest step so far; ``wait`` (an offscreen render waiting for its cell): no
    limit."""

    def __init__(self, wait: bool):
        self._until = None if wait else time.perf_counter() + UPLOAD_BUDGET_S
        self._started = None  # when the latest step started
        self._longest = 0.0

    def more(self) -> bool:
        """Whether to take another step (counted as taken)."""
        now = time.perf_counter()
        if self._started is not None:
            self._longest = max(self._longest, now - self._started)
            if self._until is not None and now + self._longest > self._until:
                return False
        self._started = now
        return True


def _buffer(data: np.ndarray):
    data = np.ascontiguousarray(data, np.float32).ravel()
    return gpu.types.Buffer("FLOAT", data.size, data)


def row_texture(records: np.ndarray):
    """Records ((n, texels, 4) or (n * texels, 4) float32), texel i at (i % ROW_WIDTH, i //
    ROW_WIDTH) of an RGBA32F texture."""
    texels = np.asarray(records, np.float32).reshape(-1, 4)
    rows = -(-max(len(texels), 1) // ROW_WIDTH)
    data = np.zeros((rows * ROW_WIDTH, 4), np.float32)
    data[: len(texels)] = texels
    return gpu.types.GPUTexture((ROW_WIDTH, rows), format="RGBA32F", data=_buffer(data))


def row_image(texels: int):
    """An RGBA32F texture of ``texels`` texels in rows, for a compute shader to write."""
    return gpu.types.GPUTexture((ROW_WIDTH, -(-max(texels, 1) // ROW_WIDTH)), format="RGBA32F")


def array_texture(layers: np.ndarray):
    """(L, H, W, 4) float32 as an RGBA32F 2D array texture: [l, y, x]."""
    L, H, W, _ = layers.shape
    return gpu.types.GPUTexture((W, H), layers=L, format="RGBA32F", data=_buffer(layers))


def volume_texture(voxels: np.ndarray):
    """(D, H, W, 4) float32 as an RGBA32F 3D texture: [z, y, x]."""
    D, H, W, _ = voxels.shape
    return gpu.types.GPUTexture((W, H, D), format="RGBA32F", data=_buffer(voxels))


def read_rows(texture, texels: int) -> np.ndarray:
    """The first ``texels`` texels of a row texture, (texels, 4) float32."""
    buf = texture.read()
    buf.dimensions = texture.width * texture.height * 4  # a 1-D view: numpy of a 2-D Buffer scrambles
    return np.asarray(buf, np.float32).reshape(-1, 4)[:texels].copy()
