"""What a draw path hands the renderer (DrawItem), and the small types both paths share."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from mathutils import Matrix

from ...core.subdivision import ReflectedMesh


def as_matrix(m: np.ndarray) -> Matrix:
    """A numpy 4x4 (row-major, column vectors) as the Matrix gpu's uniform_float takes for a MAT4."""
    return Matrix(np.asarray(m, np.float64).tolist())


@dataclass
class Surface:
    """A material's uniforms; a reflector seen in a reflection is a portal (its index)."""

    colour: tuple = (0.8, 0.8, 0.8, 1.0)
    image: object | None = None  # GPUTexture
    portal: int = -1


def _nothing_to_bind(shader):
    pass


@dataclass
class DrawItem:
    """A batch of reflected triangles of one layer and material, with the shader that draws it
    (one of shaders.py's reflected shaders) and ``bind(shader)``, which sets the samplers and
    uniform blocks of this item's own; the renderer sets the ones every reflected shader has."""

    batch: object
    layer: tuple  # the reflector sequence; the first is where the triangles may show
    surface: Surface
    shader: object  # GPUShader
    bind: Callable[[object], None] = _nothing_to_bind
    elements: tuple[int, int] | None = None  # (first, count) of the batch's elements; None: all


@dataclass
class Geometry:
    """Reflected triangles with their groups' surfaces (labels index ``surfaces``)."""

    mesh: ReflectedMesh
    surfaces: list[Surface]

    def vertex_owner(self) -> np.ndarray:
        """Per vertex, the reflector it lies on (its triangles are that reflector's portal), -1
        for ordinary geometry."""
        owner = np.full(len(self.mesh.positions), -1, np.int64)
        portal = np.array([s.portal for s in self.surfaces], np.int64)[self.mesh.labels]
        on = portal >= 0
        owner[self.mesh.triangles[on].ravel()] = np.repeat(portal[on], 3)
        return owner

    def group_slices(self):
        labels = self.mesh.labels
        for g in range(len(self.surfaces)):
            a, b = np.searchsorted(labels, [g, g + 1])
            if b > a:
                yield g, slice(a, b)
