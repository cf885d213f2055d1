"""Small analytic scenes for tests, benchmarks and the demo (engine meshes, no Blender)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from addon.core import Grid
from addon.core.primitives import quad, uv_sphere


@dataclass
class SphereScene:
    """A unit sphere mirror at the origin in a 12 x 12 x 6 box, eyes ~5 away; cells are one
    tenth of the eye-to-mirror distance (the accuracy targets' setting)."""

    segments: int = 200
    rings: int = 100

    centre = np.zeros(3)
    radius = 1.0
    box = (np.array([-6.0, -6.0, -3.0]), np.array([6.0, 6.0, 3.0]))

    def mirror(self):
        return uv_sphere(self.centre, self.radius, self.segments, self.rings, name="sphere")

    @staticmethod
    def grid(nodes: int = 3, spacing: float = 0.5) -> Grid:
        lo = np.array([4.5, -0.5, 0.0])
        return Grid(lo, lo + spacing * (nodes - 1), (nodes, nodes, nodes))

    def points(self, n: int, seed: int = 1, near: float = 1.5, far: float = 4.0) -> np.ndarray:
        """Random points 1.5-4 radii from the centre (where environment maps fail most)."""
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        p = d * rng.uniform(near, far, size=(n, 1)) * self.radius + self.centre
        lo, hi = self.box
        return p[np.all((p > lo) & (p < hi), axis=1)]


def wall_mirror(x: float = 0.0, half: float = 3.0, name: str = "wall"):
    """A planar mirror in the plane x = const, facing +x."""
    return quad([x, 0.0, 0.0], [0.0, half, 0.0], [0.0, 0.0, half], name=name)
