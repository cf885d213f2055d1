"""What the panel shows about the cache: missing, ready, stale or incomplete, computed when
something it depends on changed (not on every redraw: hashing reflectors costs)."""

from __future__ import annotations

from dataclasses import dataclass

import bpy

from ..core import CacheError, ReflMorphError, StaleCacheError, load_cache
from . import scene as scn


@dataclass
class CacheStatus:
    # "unsaved", "missing", "ready", "differs" (ready, but the panel's settings are not the
    # cache's: the next build changes it), "stale", "incomplete", "invalid"
    state: str
    message: str
    path: str = ""
    locations: int = 0
    megabytes: float = 0.0


_revision = 0
_memo: tuple[int, str, CacheStatus] | None = None


def touch(*_args):
    """Something the status depends on changed (property update callbacks, depsgraph, load)."""
    global _revision
    _revision += 1


def current(context) -> CacheStatus:
    global _memo
    key = (_revision, bpy.data.filepath)
    if _memo is None or _memo[:2] != key:
        _memo = (*key, _compute(context))
    return _memo[2]


def _compute(context) -> CacheStatus:
    try:
        path = scn.cache_path()
    except ReflMorphError as e:
        return CacheStatus("unsaved", str(e))
    if not (path / "manifest.json").exists():
        return CacheStatus("missing", "no cache yet: Build Cache", str(path))
    try:
        cache = load_cache(path)
    except CacheError as e:
        return CacheStatus("incomplete" if "resume" in str(e) else "invalid", str(e), str(path))
    n, mb = cache.grid.count, cache.stats["bytes_per_location"] * cache.grid.count / 1e6
    try:
        note = scn.check_current(context, cache)
    except StaleCacheError as e:
        return CacheStatus("stale", str(e), str(path), n, mb)
    except ReflMorphError as e:
        return CacheStatus("stale", f"cannot be checked: {e}", str(path), n, mb)
    message = f"{n} locations, {mb:.0f} MB" + (f" ({note})" if note else "")
    differs = scn.panel_differences(context, cache)
    if differs:
        return CacheStatus("differs", f"{message}; built with other settings than the panel's: " + "; ".join(differs)
                           + " (Build Cache applies the panel's)", str(path), n, mb)
    return CacheStatus("ready", message, str(path), n, mb)
