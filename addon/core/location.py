"""The traced rays of one sampling location, as dense per-plane ray-map arrays.

A *plane* holds bounce b of reflector k's ray map: per pixel the segment start, its unit
direction and length, and its *layer* (local id of the sequence of reflectors the path
bounced on). Invalid pixels have NaN starts and layer -1. A first-bounce plane also marks the
pixels whose ray hits the reflector's *margin*: a chart's neighbours, traced so that geometry
across a seam is whole (charts.py); its own images are the others.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import CorruptCacheError
from .raymap import RayMapCamera


@dataclass(eq=False)
class Plane:
    reflector: int
    bounce: int
    start: np.ndarray  # (W, W, 3) float32
    direction: np.ndarray  # (W, W, 3) float32, unit
    length: np.ndarray  # (W, W) float32
    layer: np.ndarray  # (W, W) int16 local layer id, -1 invalid
    path_before: np.ndarray | None = None  # (W, W) float32, path length from the eye to start
    margin: np.ndarray | None = None  # (W, W) bool, first bounce only: the ray hits the margin

    @classmethod
    def from_rays(cls, k, b, size, pix, start, direction, length, layer, margin=None) -> "Plane":
        s = np.full((size * size, 3), np.nan, np.float32)
        d = np.zeros((size * size, 3), np.float32)
        n = np.zeros(size * size, np.float32)
        lay = np.full(size * size, -1, np.int16)
        s[pix], d[pix], n[pix], lay[pix] = start, direction, length, layer
        m = None
        if margin is not None:
            m = np.zeros(size * size, bool)
            m[pix] = margin
            m = m.reshape(size, size)
        return cls(k, b, s.reshape(size, size, 3), d.reshape(size, size, 3), n.reshape(size, size), lay.reshape(size, size),
                   margin=m)

    @property
    def valid(self) -> np.ndarray:
        return self.layer >= 0


def first_hits(eye, camera: RayMapCamera, t0) -> np.ndarray:
    """First-bounce starts from distances along the map's rays: (W, W, 3) float32.

    Both the build and the loader go through this, so a loaded location equals the built one.
    """
    t0 = np.asarray(t0, np.float32).reshape(camera.size, camera.size)
    return (np.asarray(eye, np.float64) + t0[..., None].astype(np.float64) * camera.directions()).astype(np.float32)


@dataclass(eq=False)
class LocationRays:
    eye: np.ndarray
    cameras: list[RayMapCamera]
    planes: list[Plane]
    layers: list[tuple[int, ...]]  # local layer id -> reflector sequence
    # The reflectors a reflected segment meets (paths.trace_location), as traced: the build's
    # stats keep them (the manifest's), the location's arrays do not.
    portals: list[int] = field(default_factory=list)

    def __post_init__(self):
        prev = {}
        for p in self.planes:
            if p.bounce == 1:
                before = np.linalg.norm(p.start - self.eye.astype(np.float32), axis=2)
            else:
                q = prev[p.reflector]
                before = q.path_before + np.linalg.norm(p.start - q.start, axis=2)
            p.path_before = np.where(p.valid, before, np.nan).astype(np.float32)
            prev[p.reflector] = p

    @property
    def size(self) -> int:
        return self.cameras[0].size

    def plane_index(self, reflector: int, bounce: int) -> int:
        for i, p in enumerate(self.planes):
            if p.reflector == reflector and p.bounce == bounce:
                return i
        return -1

    # -- storage: first-bounce starts lie on the map's own rays, one distance per pixel stores them

    def to_arrays(self) -> dict[str, np.ndarray]:
        out = {
            "eye": self.eye,
            "cameras": np.stack([c.to_array() for c in self.cameras]),
            "plane_keys": np.array([[p.reflector, p.bounce] for p in self.planes], np.int32).reshape(-1, 2),
            "layers": _pack_layers(self.layers),
        }
        for i, p in enumerate(self.planes):
            if p.bounce == 1:
                out[f"p{i}_t0"] = np.where(p.valid, p.path_before, np.nan).astype(np.float32)
                out[f"p{i}_margin"] = (p.margin & p.valid).astype(np.uint8)
            else:
                out[f"p{i}_start"] = p.start
                out[f"p{i}_layer"] = p.layer
            out[f"p{i}_dir"] = p.direction
            out[f"p{i}_length"] = p.length
        return out

    @classmethod
    def from_arrays(cls, a, name: str = "location") -> "LocationRays":
        try:
            eye = np.asarray(a["eye"], np.float64).reshape(3)
            cameras = [RayMapCamera.from_array(c) for c in a["cameras"]]
            layers = _unpack_layers(a["layers"])
            planes = []
            for i, (k, b) in enumerate(np.asarray(a["plane_keys"]).tolist()):
                if b == 1:
                    t0 = np.asarray(a[f"p{i}_t0"], np.float32)
                    start = first_hits(eye, cameras[k], t0)
                    own = layers.index((k,)) if (k,) in layers else -1  # none: the map saw no reflector (edge-on)
                    layer = np.where(np.isfinite(t0), own, -1).astype(np.int16)
                    margin = np.asarray(a[f"p{i}_margin"]).astype(bool)
                else:
                    start = np.asarray(a[f"p{i}_start"], np.float32)
                    layer = np.asarray(a[f"p{i}_layer"], np.int16)
                    margin = None
                planes.append(Plane(k, b, start, np.asarray(a[f"p{i}_dir"], np.float32),
                                    np.asarray(a[f"p{i}_length"], np.float32), layer, margin=margin))
        except (KeyError, ValueError, IndexError, TypeError) as e:
            raise CorruptCacheError(f"{name}: ray data is incomplete or inconsistent ({e})") from e
        return cls(eye, cameras, planes, layers)


def _pack_layers(layers) -> np.ndarray:
    width = max((len(l) for l in layers), default=1)
    out = np.full((len(layers), width), -1, np.int32)
    for i, l in enumerate(layers):
        out[i, : len(l)] = l
    return out


def _unpack_layers(a) -> list[tuple[int, ...]]:
    return [tuple(int(x) for x in row if x >= 0) for row in np.asarray(a)]
