"""The cache folder on disk: a JSON manifest and one .npz file per sampling location.

Every write goes to a temporary file in the same folder, is flushed to disk and renamed over
the target, so a reader never sees half a file and a killed build leaves only whole files
(plus temporaries, ignored and replaced). Files load with ``allow_pickle=False``.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .errors import CacheError, CorruptCacheError

FORMAT = "reflection-morphing-cache"
VERSION = 1
MANIFEST = "manifest.json"


def location_name(index: int) -> str:
    return f"loc_{index:06d}.npz"


def shard_name(shard: int, count: int) -> str:
    return f"shard_{shard:03d}_of_{count:03d}.json"


def _atomic(path: Path, write):
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=path.suffix, dir=path.parent)
    except OSError as e:
        raise CacheError(f"cannot write into cache folder {path.parent}: {e.strerror or e}") from e
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise CacheError(f"cannot write {path}: {e.strerror or e}") from e
        raise


def make_folder(path) -> Path:
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CacheError(f"cannot create cache folder {path}: {e.strerror or e}") from e
    if not os.access(path, os.W_OK):
        raise CacheError(f"cache folder {path} is read-only; choose a writable folder")
    return path


def write_json(path, data: dict):
    text = json.dumps(data, indent=1, sort_keys=True).encode()
    _atomic(Path(path), lambda f: f.write(text))


def read_json(path) -> dict:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorruptCacheError(f"{path} is unreadable or not valid JSON ({e})") from e
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CorruptCacheError(f"{path} is not a Reflection Morphing cache manifest")
    if data.get("version") != VERSION:
        raise CorruptCacheError(
            f"{path} has cache format version {data.get('version')}, this add-on reads version {VERSION}; rebuild the cache")
    return data


def write_location(path, arrays: dict[str, np.ndarray], meta: dict):
    arrays = dict(arrays)
    arrays["meta"] = np.array(json.dumps(meta, sort_keys=True))
    _atomic(Path(path), lambda f: np.savez(f, **arrays))


def read_location_meta(path) -> dict | None:
    """The meta record of a location file, or None if the file is missing or unreadable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return json.loads(str(z["meta"]))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError):
        return None


def read_location(path) -> tuple[dict[str, np.ndarray], dict]:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
    except FileNotFoundError as e:
        raise CorruptCacheError(f"cache file {path} is missing; resume the build to recreate it") from e
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise CorruptCacheError(f"cache file {path} is truncated or corrupt ({e}); rebuild the cache") from e
    return arrays, meta
