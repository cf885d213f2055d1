"""What the live path derives from a built cache, kept in the cache folder's ``derived/`` so that
the next start reuses it: the reach grid (reach.py) and each static object's refined reflected
geometry (refinement.py).

One file per item, ``<kind>_<key>.npz``, where the key is a SHA-256 of everything the item was
computed from (the cache's inputs hash among them): a file is never stale, only unused, and the
folder is trimmed to BUDGET_BYTES, least recently used first. Files are written like location
files (cachefile.write_location: atomic, no pickle) and read through cachefile.read_arrays, each
member checked against its cacheschema rows before it is read. A damaged file costs a
recomputation, not the session: it is reported once, removed and written again.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from pathlib import Path

import numpy as np

from . import cachefile
from . import cacheschema as schema
from .errors import CacheError

FOLDER = "derived"
# The folder's size at most: a 2M-triangle scene's refinement takes ~70 MB.
BUDGET_BYTES = 2 << 30
_LOCK = threading.Lock()  # items are written from the background thread and the pool's


class ItemReader(schema.ArrayReader):
    """Reads one item: its rows, and a meta record of DERIVED_META and ``spec``'s fields."""

    def __init__(self, name: str, kind: str, key: str, rows: tuple, sizes: dict, spec: dict):
        super().__init__(name, sizes, rows)
        self.kind, self.key, self.spec = kind, key, spec


class Derived:
    """The derived items of the cache in ``folder``."""

    def __init__(self, folder):
        self.folder = Path(folder) / FOLDER
        self.failures: list[str] = []  # what was damaged or could not be written, in words

    def path(self, kind: str, key: str) -> Path:
        return self.folder / f"{kind}_{key}.npz"

    def load(self, kind: str, key: str, rows: tuple, sizes: dict | None = None, spec: dict | None = None
             ) -> tuple[dict, dict] | None:
        """(arrays, meta) of an item, or None when there is none (or it was damaged). ``sizes``:
        what its rows' shapes are known to be; ``spec``: its meta record's own fields."""
        path = self.path(kind, key)
        reader = ItemReader(str(path), kind, key, rows, sizes or {}, spec or {})
        try:
            arrays = cachefile.read_arrays(path, reader)
        except FileNotFoundError:
            return None
        except CacheError as e:
            self._failed(f"{e} (it is computed again)")
            try:
                path.unlink()
            except OSError:
                pass
            return None
        try:
            os.utime(path)  # recently used: trimmed last
        except OSError:
            pass
        return arrays, reader.meta

    def save(self, kind: str, key: str, arrays: dict[str, np.ndarray], meta: dict | None = None):
        """Keep an item (best effort: a read-only or full disk only loses the reuse)."""
        record = {"kind": kind, "key": key, **(meta or {})}
        try:
            with _LOCK:
                cachefile.make_folder(self.folder)
                cachefile.write_location(self.path(kind, key), arrays, record)
                self._trim()
        except (CacheError, OSError) as e:
            self._failed(f"cannot keep {kind} {key[:12]} in {self.folder}: {getattr(e, 'strerror', None) or e}")

    def _trim(self):
        files = []
        for entry in os.scandir(self.folder):
            if entry.name.endswith(".npz") and entry.is_file(follow_symlinks=False):
                st = entry.stat(follow_symlinks=False)
                files.append((st.st_mtime, st.st_size, entry.path))
        total = sum(f[1] for f in files)
        for _, size, path in sorted(files):
            if total <= BUDGET_BYTES:
                break
            os.unlink(path)
            total -= size

    def _failed(self, message: str):
        if message not in self.failures:
            self.failures.append(message)
            print(f"Reflection Morphing: {message}")


def key_of(*parts) -> str:
    """A SHA-256 of texts, numbers and arrays (their dtype, shape and bytes)."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, np.ndarray):
            a = np.ascontiguousarray(part)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.data)
        else:
            h.update(json.dumps(part, sort_keys=True, default=float).encode())
        h.update(b"\0")
    return h.hexdigest()
