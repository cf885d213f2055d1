"""Reflection Morphing engine: numpy + Embree, no Blender.

    from addon.core import Mesh, Grid, BuildSettings, build_cache, load_cache
    cache = build_cache(reflectors=[Mesh(v, t, n)], occluders=[...], grid=Grid(lo, hi, (nx, ny, nz)),
                        settings=BuildSettings(), path="scene.reflmorph")
    layers = cache.morph(points, eye)   # per layer: valid, reflection_point, depth, virtual_point
"""

from .build import Estimate, build_cache, estimate, inputs_hash, merge_shards
from .cache import Cache, StaticPoints, load_cache
from .errors import (BuildCancelled, CacheError, CorruptCacheError, InputError, MemoryBudgetError, ReflMorphError,
                     StaleCacheError)
from .grid import CellLocation, Grid
from .mesh import Mesh
from .projection import Projection
from .settings import BuildSettings, scene_box

__all__ = [
    "BuildCancelled", "BuildSettings", "Cache", "CacheError", "CellLocation", "CorruptCacheError", "Estimate", "Grid",
    "InputError", "MemoryBudgetError", "Mesh", "Projection", "ReflMorphError", "StaleCacheError", "StaticPoints",
    "build_cache", "estimate", "inputs_hash", "load_cache", "merge_shards", "scene_box",
]
