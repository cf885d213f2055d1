"""Build settings and the scene box."""

from __future__ import annotations

import numbers
from dataclasses import asdict, dataclass

import numpy as np

from .errors import InputError


# Reflections followed per ray at most (the composite follows as many portals).
MAX_BOUNCES = 4

# What each setting allows, (least, most, unit): checked here, shown in messages and used as
# the panel's limits, so the command line and the panel refuse the same values.
LIMITS = {
    "ray_map": (8, 4096, "pixels per side"),
    "octree_depth": (1, 8, "levels"),
    "bounces": (1, MAX_BOUNCES, "reflections"),
    "seed_stride": (1, 16, "texels"),
    "max_leaf_rays": (1, 4096, "rays"),
    "max_extra_depth": (0, 4, "levels"),
}


def whole_number(value, what: str, least: int, most: int, unit: str = "") -> int:
    """``value`` as an int if it is a whole number (not a float, not a bool) in least..most."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"{what} must be a whole number, got {value!r}")
    if not least <= value <= most:
        raise InputError(f"{what} must be from {least} to {most}{' ' + unit if unit else ''}, got {value}")
    return int(value)


@dataclass(frozen=True)
class BuildSettings:
    """What a cache is built with. Every field is part of the cache's inputs hash.

    ray_map: pixels per side of each reflector's ray map.
    octree_depth: levels of the uniform part of the ray octree (5 -> 32^3 leaves).
    bounces: reflections followed per ray (1 = first order, up to 4).
    seed_stride: the octree lists every seed_stride-th ray in each direction of the map;
        projection refines from that seed on the full map, so this trades octree size for
        a longer (still exact) refinement.
    max_leaf_rays: leaves with more seed rays than this are split ...
    max_extra_depth: ... up to this many levels below octree_depth.
    """

    ray_map: int = 256
    octree_depth: int = 5
    bounces: int = 1
    seed_stride: int = 8
    max_leaf_rays: int = 12
    max_extra_depth: int = 3

    def __post_init__(self):
        for name, (least, most, unit) in LIMITS.items():
            object.__setattr__(self, name, whole_number(getattr(self, name), name.replace("_", " "), least, most, unit))
        if self.seed_stride > self.ray_map:
            raise InputError(f"seed stride must be at most the ray map ({self.ray_map}), got {self.seed_stride}")

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "BuildSettings":
        if not isinstance(d, dict) or set(d) - set(LIMITS):
            raise InputError(f"build settings must be some of {sorted(LIMITS)}, got {d!r}"[:200])
        return cls(**d)

    def describe(self) -> str:
        return f"ray map {self.ray_map}, octree depth {self.octree_depth}, {self.bounces} bounce(s)"


def scene_box(meshes, extra_points=(), margin: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box of meshes and points, padded by ``margin`` of its diagonal."""
    los = [m.bounds[0] for m in meshes] + [np.asarray(p, dtype=np.float64).reshape(-1, 3).min(axis=0) for p in extra_points]
    his = [m.bounds[1] for m in meshes] + [np.asarray(p, dtype=np.float64).reshape(-1, 3).max(axis=0) for p in extra_points]
    lo, hi = np.min(los, axis=0), np.max(his, axis=0)
    pad = margin * float(np.linalg.norm(hi - lo)) + 1e-6
    return lo - pad, hi + pad


def check_box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi > lo).all()):
        raise InputError(f"the scene box must have finite corners with hi > lo, got {lo.tolist()} .. {hi.tolist()}")
    return lo, hi
