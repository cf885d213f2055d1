"""Errors the engine raises. Every message is meant to be shown to a user as is."""


class ReflMorphError(Exception):
    """Base of every error this engine raises on purpose."""


class InputError(ReflMorphError, ValueError):
    """The scene, grid or settings handed to the engine cannot be used."""


class MemoryBudgetError(InputError):
    """The requested grid or ray maps need more memory or disk than there is."""


class CacheError(ReflMorphError):
    """A cache folder cannot be used."""


class CorruptCacheError(CacheError, ValueError):
    """A cache file is truncated, unreadable or inconsistent."""


class StaleCacheError(CacheError):
    """The cache was built for other reflectors, grid or settings."""


class BuildCancelled(ReflMorphError):
    """The build was cancelled; the locations finished so far are kept."""


def stop_if_cancelled(cancel) -> None:
    """Raise BuildCancelled once ``cancel`` (a threading.Event: the build's Esc, or None) is set."""
    if cancel is not None and cancel.is_set():
        raise BuildCancelled("cancelled")
