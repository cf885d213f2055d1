"""The cache folder on disk: a JSON manifest and one .npz file per sampling location.

Every write goes to a temporary ``.tmp_*`` file in the same folder (created with the umask's
permissions, like any file Blender writes), is flushed to disk, renamed over the target and
the folder synced, so a reader never sees half a file and a killed build leaves only whole
files (its temporaries are removed by the next build). A location file is built in memory
first, so a full disk fails one write with one message, and its bytes are the same for the
same inputs (fixed zip timestamps): the manifest records each file's size and SHA-256.

Reading opens regular files only (a FIFO named like a cache file would block forever), and
checks everything against cacheschema.py before allocating from it; no pickle.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import secrets
import stat
import struct
import zipfile
from pathlib import Path

import numpy as np

from . import cacheschema as schema
from .errors import CacheError, CorruptCacheError, InputError

FORMAT = "reflection-morphing-cache"
VERSION = 4
MANIFEST = "manifest.json"
TEMPORARY = ".tmp_"
# Zip entries carry a timestamp; a fixed one makes a location's file a function of its inputs.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_CHUNK = 1 << 20


def location_name(index: int) -> str:
    return f"loc_{index:06d}.npz"


def shard_name(shard: int, count: int) -> str:
    return f"shard_{shard:03d}_of_{count:03d}.json"


def inputs_digest(grid: dict, settings: dict, box, reflector_digests: list[str]) -> str:
    """What a cache depends on (its grid, settings, scene box and reflectors), as one hash:
    the build computes it from its inputs, the loader again from the manifest's own fields."""
    record = {"version": VERSION, "grid": grid, "settings": settings,
              "box": [np.asarray(b, float).tolist() for b in box], "reflectors": list(reflector_digests)}
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()


# -- writing ---------------------------------------------------------------------------------

def make_folder(path) -> Path:
    if path is None or not str(path).strip():
        raise CacheError("the cache folder path is empty: name a folder")
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CacheError(f"cannot create cache folder {path}: {e.strerror or e}") from e
    if not os.access(path, os.W_OK):
        raise CacheError(f"cache folder {path} is read-only; choose a writable folder")
    return path


def _atomic(path: Path, data: bytes):
    path = Path(path)
    tmp = None
    try:
        fd, tmp = _temporary(path)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
        _sync_folder(path.parent)
    except OSError as e:
        if e.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            raise CacheError(f"the disk is full: cannot write {path}; free some space and build again "
                             "(the locations written so far are kept)") from None
        raise CacheError(f"cannot write {path}: {e.strerror or e}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _temporary(path: Path) -> tuple[int, str]:
    """A new temporary file beside ``path``; mode 0o666 lets the umask decide its permissions."""
    while True:
        name = str(path.parent / f"{TEMPORARY}{secrets.token_hex(8)}{path.suffix}")
        try:
            return os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666), name
        except FileExistsError:
            continue


def _sync_folder(folder: Path):
    """Make a rename durable: POSIX needs the folder synced (Windows cannot open folders)."""
    if os.name == "nt":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # some file systems do not sync folders (EINVAL): nothing more to do there
        pass
    finally:
        os.close(fd)


def remove_temporaries(folder: Path) -> int:
    """Delete the temporaries of killed builds (call only while holding the build lock)."""
    removed = 0
    for p in Path(folder).glob(TEMPORARY + "*"):
        try:
            if stat.S_ISREG(p.lstat().st_mode):
                p.unlink()
                removed += 1
        except OSError:
            pass
    return removed


def write_json(path, data: dict):
    _atomic(Path(path), json.dumps(data, indent=1, sort_keys=True).encode())


def write_location(path, arrays: dict[str, np.ndarray], meta: dict) -> tuple[int, str]:
    """Write one location's arrays (uncompressed .npz, readable by np.load); returns the
    file's size and SHA-256."""
    buf = io.BytesIO()
    members = {"meta": np.array(json.dumps(meta, sort_keys=True)), **arrays}
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for name, a in members.items():
            with z.open(zipfile.ZipInfo(name + ".npy", _ZIP_TIME), "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asarray(a), version=(1, 0), allow_pickle=False)
    data = buf.getvalue()
    _atomic(Path(path), data)
    return len(data), hashlib.sha256(data).hexdigest()


# -- reading ---------------------------------------------------------------------------------

def open_regular(path, what: str = "cache file"):
    """A regular file opened for reading, without blocking on a FIFO or device named like one."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except FileNotFoundError:
        raise
    except OSError as e:
        raise CorruptCacheError(f"{what} {path} cannot be opened: {e.strerror or e}") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        kind = "a folder" if stat.S_ISDIR(mode) else "a FIFO" if stat.S_ISFIFO(mode) else "a device or socket"
        raise CacheError(f"{what} {path} is {kind}, not a file: remove it, then build again")
    return os.fdopen(fd, "rb")


def read_json(path, most: int = schema.MAX_MANIFEST_BYTES) -> dict:
    """A manifest's record, of this format and version (read_manifest checks its fields)."""
    path = Path(path)
    with open_regular(path, "manifest") as f:
        size = os.fstat(f.fileno()).st_size
        if size > most:
            raise CorruptCacheError(f"{path} has {size} bytes, more than a manifest can; rebuild the cache")
        try:
            data = f.read()
        except OSError as e:
            raise CorruptCacheError(f"{path} is unreadable ({e.strerror or e})") from None
    record = schema.parse_json(data, str(path))
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise CorruptCacheError(f"{path} is not a Reflection Morphing cache manifest")
    if record.get("version") != VERSION:
        raise CorruptCacheError(f"{path} has cache format version {schema.show(record.get('version'))}, this add-on "
                                f"reads version {VERSION}; rebuild the cache")
    return record


def read_manifest(path, shard: tuple[int, int] | None = None) -> dict:
    """A cache's manifest (or, with ``shard=(i, n)``, a shard's), every field and relation
    checked, and its inputs hash recomputed from its own grid, settings, box and reflectors:
    an edited manifest would morph with the wrong grid."""
    from .grid import Grid
    from .settings import BuildSettings, check_box

    path = Path(path)
    m = read_json(path)
    try:
        schema.check_json(m, schema.MANIFEST)
        grid = Grid.from_json(m["grid"])
        settings = BuildSettings.from_json(m["settings"])
        check_box(*m["box"])
    except (CorruptCacheError, InputError) as e:
        raise CorruptCacheError(f"{path}: {e}; rebuild the cache") from None
    if inputs_digest(m["grid"], m["settings"], m["box"], [r["digest"] for r in m["reflectors"]]) != m["inputs"]:
        raise CorruptCacheError(f"{path} was edited: its grid, settings, box or reflectors do not match its inputs "
                                "hash; rebuild the cache")
    index = [e["index"] for e in m["locations"]]
    if any(b <= a for a, b in zip(index, index[1:])) or (index and index[-1] >= grid.count):
        raise CorruptCacheError(f"{path}: its locations are not in order or lie beyond the grid's {grid.count}; "
                                "rebuild the cache")
    if shard is not None and any(k % shard[1] != shard[0] for k in index):
        raise CorruptCacheError(f"{path}: holds locations of another shard than {shard[0]}/{shard[1]}; rebuild that shard")
    lo, hi = (np.asarray(b) for b in m["box"])
    if any(not (lo <= np.asarray(r["bounds"][0])).all() or not (np.asarray(r["bounds"][0]) <= r["bounds"][1]).all()
           or not (np.asarray(r["bounds"][1]) <= hi).all() for r in m["reflectors"]):
        raise CorruptCacheError(f"{path}: a reflector's bounds are not inside the scene box; rebuild the cache")
    n_reflectors = len(m["reflectors"])
    for e in m["locations"]:
        if e["file"] != location_name(e["index"]):
            raise CorruptCacheError(f"{path}: location {e['index']} names the file {schema.show(e['file'])}, expected "
                                    f"{location_name(e['index'])}; rebuild the cache")
        if any(max(l) >= n_reflectors or len(l) > settings.bounces for l in e["layers"]):
            raise CorruptCacheError(f"{path}: location {e['index']} lists layers of reflectors or bounces the cache "
                                    "does not have; rebuild the cache")
        if any(k >= n_reflectors for k in e["portals"]):
            raise CorruptCacheError(f"{path}: location {e['index']} lists portals of reflectors the cache does not "
                                    "have; rebuild the cache")
    return m


def read_location(path, identity: schema.Identity, expect: tuple[int, str] | None = None
                  ) -> tuple[dict[str, np.ndarray], dict, tuple[int, str]]:
    """A location file's arrays and meta record, validated against cacheschema.LOCATION as
    the location ``identity`` describes. ``expect``: the size and SHA-256 the manifest records,
    checked before the file is parsed. Returns the arrays, the meta record and the file's
    (size, SHA-256)."""
    path = Path(path)
    try:
        f = open_regular(path)
    except FileNotFoundError:
        raise CorruptCacheError(f"cache file {path} is missing; resume the build to recreate it") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        if expect is not None and size != expect[0]:
            raise CorruptCacheError(f"cache file {path} has {size} bytes, the manifest says {expect[0]}: "
                                    "it is truncated or was replaced; rebuild the cache")
        try:
            # A file the manifest describes is checked whole first (cheap); a file a resumed
            # build finds is parsed first: most often its meta record is of another build.
            digest = _sha256(f) if expect is not None else None
            if expect is not None and digest != expect[1]:
                raise CorruptCacheError(f"cache file {path} is damaged or was replaced (its checksum differs "
                                        "from the manifest's); rebuild the cache")
            f.seek(0)
            reader = schema.LocationReader(str(path), identity)
            with zipfile.ZipFile(f) as z:
                _members(z, reader, size)
            if digest is None:
                f.seek(0)
                digest = _sha256(f)
        except _UNREADABLE as e:
            _corrupt(path, e)
    return reader.arrays, reader.meta, (size, digest)


def read_arrays(path, reader: schema.ArrayReader) -> dict[str, np.ndarray]:
    """A file's arrays, each member checked against ``reader.rows`` before it is read (the
    derived files: derived.py). A missing file raises FileNotFoundError."""
    path = Path(path)
    with open_regular(path) as f:
        try:
            with zipfile.ZipFile(f) as z:
                _members(z, reader, os.fstat(f.fileno()).st_size)
        except _UNREADABLE as e:
            _corrupt(path, e)
    return reader.arrays


# What the zip and .npy readers raise on a damaged file.
_UNREADABLE = (OSError, EOFError, ValueError, struct.error, zipfile.BadZipFile, zipfile.LargeZipFile,
               NotImplementedError, UnicodeDecodeError, KeyError, OverflowError, IndexError)


def _corrupt(path, e: Exception):
    if isinstance(e, CorruptCacheError):
        raise e
    raise CorruptCacheError(f"cache file {path} is truncated or corrupt ({type(e).__name__}: {e}); "
                            "rebuild the cache") from None


def _sha256(f) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: f.read(_CHUNK), b""):
        h.update(block)
    return h.hexdigest()


def _members(z: zipfile.ZipFile, loc: schema.ArrayReader, file_size: int):
    """Read the known members of a zip in its rows' order, each checked before it is read."""
    for row in loc.rows:
        for name, plane in loc.expected(row):
            try:
                info = z.getinfo(name + ".npy")
            except KeyError:
                loc.bad(name, "is missing")
            if info.compress_type != zipfile.ZIP_STORED or info.flag_bits & 0x1 \
                    or info.file_size != info.compress_size or info.file_size > file_size:
                loc.bad(name, "is compressed, encrypted or larger than the file: not written by this add-on")
            with z.open(info) as f:
                version = np.lib.format.read_magic(f)
                if version != (1, 0):
                    loc.bad(name, f"has .npy format {version}, expected (1, 0)")
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(f, max_header_size=schema.MAX_HEADER)
                if fortran or not schema.dtype_allowed(row, dtype):
                    loc.bad(name, f"has data type {dtype}{' (Fortran order)' if fortran else ''}, expected "
                                  f"{' or '.join(str(d) for d in row.dtypes)}")
                count = loc.check_shape(row, name, shape)
                nbytes = count * dtype.itemsize
                if f.tell() + nbytes != info.file_size:
                    loc.bad(name, f"holds {info.file_size - f.tell()} bytes of data, its shape {shape} needs {nbytes}")
                buf = bytearray(nbytes)
                if f.readinto(buf) != nbytes:  # reading to the end checks the member's CRC
                    loc.bad(name, "is truncated")
            loc.values(row, name, plane, np.frombuffer(buf, dtype).reshape(shape))
