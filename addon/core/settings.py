"""Build settings and the scene box."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import InputError


# Reflections followed per ray at most (the composite follows as many portals).
MAX_BOUNCES = 4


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
        checks = [
            (8 <= self.ray_map <= 4096, "ray_map must be between 8 and 4096 pixels"),
            (1 <= self.octree_depth <= 8, "octree_depth must be between 1 and 8"),
            (1 <= self.bounces <= MAX_BOUNCES, f"bounces must be between 1 and {MAX_BOUNCES}"),
            (1 <= self.seed_stride <= 16 and self.seed_stride < self.ray_map, "seed_stride must be between 1 and 16"),
            (self.max_leaf_rays >= 1, "max_leaf_rays must be at least 1"),
            (0 <= self.max_extra_depth <= 4, "max_extra_depth must be between 0 and 4"),
        ]
        for ok, message in checks:
            if not ok:
                raise InputError(f"{message} (settings: {self})")

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> "BuildSettings":
        return cls(**d)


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
