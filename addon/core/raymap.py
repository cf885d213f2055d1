"""Pinhole ray maps: the rays a sampling location shoots at one reflector.

Pixel (i, j) is row i, column j; its ray passes through the pixel centre. Continuous ray-map
coordinates (ci, cj) put texel (i, j) at (i, j), so bilinear patches span [i, i+1] x [j, j+1].
The frustum is fitted to the reflector's vertices as seen from the location (off-centre and
rectangular), so that no pixel is spent beside the mirror.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError

# Widen the frustum by this fraction of its size so the outline is inside the map, with room
# for the extrapolated halo (patches.py).
_FIT_MARGIN = 0.02
# A reflector that spreads further than this from the map's axis, seen from a location, cannot
# be held by one pinhole map.
_MAX_HALF_ANGLE = np.radians(75.0)
# A point is in front of a map's camera when this far along its axis (units; in float32 the
# shaders' test is the same).
IN_FRONT = 1e-12


@dataclass(frozen=True, eq=False)
class RayMapCamera:
    origin: np.ndarray  # (3,)
    forward: np.ndarray  # (3,) unit
    right: np.ndarray  # (3,) unit, along columns j
    up: np.ndarray  # (3,) unit, along rows i
    window: np.ndarray  # (4,) x0, x1, y0, y1 on the image plane at distance 1
    size: int

    @classmethod
    def fit(cls, origin, vertices, size: int, name: str = "reflector") -> "RayMapCamera":
        """The tightest frustum from ``origin`` around ``vertices``."""
        origin = np.asarray(origin, dtype=np.float64)
        d = np.asarray(vertices, dtype=np.float64) - origin
        dist = np.linalg.norm(d, axis=1)
        if dist.min() <= 1e-9 * max(dist.max(), 1.0):
            raise InputError(f"sampling location {np.round(origin, 4).tolist()} touches {name}")
        u = d / dist[:, None]
        forward = u.mean(axis=0)
        forward /= max(np.linalg.norm(forward), 1e-300)
        if (u @ forward).min() < np.cos(_MAX_HALF_ANGLE):
            raise InputError(
                f"{name} surrounds sampling location {np.round(origin, 4).tolist()} (it spans more than "
                f"{2 * np.degrees(_MAX_HALF_ANGLE):.0f} degrees from there); move the sampling volume away from it")
        helper = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        right = np.cross(forward, helper)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        z = d @ forward
        x, y = (d @ right) / z, (d @ up) / z
        window = np.array([x.min(), x.max(), y.min(), y.max()])
        pad = _FIT_MARGIN * max(window[1] - window[0], window[3] - window[2], 1e-9)
        window += np.array([-pad, pad, -pad, pad])
        return cls(origin, forward, right, up, window, int(size))

    def _scale(self):
        x0, x1, y0, y1 = self.window
        return (x1 - x0) / self.size, (y1 - y0) / self.size

    @property
    def pixel_angle(self) -> float:
        """The angle between neighbouring rays (the window is in tangent units)."""
        return float(max(self._scale()))

    def directions(self) -> np.ndarray:
        """Unit ray directions of every pixel, ``(size, size, 3)`` float64."""
        sx, sy = self._scale()
        idx = np.arange(self.size, dtype=np.float64) + 0.5
        x = self.window[0] + idx * sx
        y = self.window[2] + idx * sy
        d = self.forward + x[None, :, None] * self.right + y[:, None, None] * self.up
        return d / np.linalg.norm(d, axis=2, keepdims=True)

    def project(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous pixel coordinates (ci, cj) of points and whether they are in front."""
        d = np.asarray(points, dtype=np.float64) - self.origin
        z = d @ self.forward
        front = z > IN_FRONT
        safe = np.where(front, z, 1.0)
        sx, sy = self._scale()
        cj = ((d @ self.right) / safe - self.window[0]) / sx - 0.5
        ci = ((d @ self.up) / safe - self.window[2]) / sy - 0.5
        return ci, cj, front

    def to_array(self) -> np.ndarray:
        return np.concatenate([self.origin, self.forward, self.right, self.up, self.window, [self.size]])

    @classmethod
    def from_array(cls, a) -> "RayMapCamera":
        a = np.asarray(a, dtype=np.float64)
        return cls(a[0:3], a[3:6], a[6:9], a[9:12], a[12:16], int(a[16]))
