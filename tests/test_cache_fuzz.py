"""Damaged and crafted caches (seeded, bounded): each is refused with a ReflMorphError naming
the problem, or, when the change does not matter, gives the same morph as the intact cache:
never another exception, a hang, a wrong picture or unbounded memory."""

import copy
import faulthandler
import hashlib
import json
import os
import shutil
import time
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from addon.core import BuildSettings, Grid, ReflMorphError, build_cache, load_cache, merge_shards
from addon.core import cachefile
from addon.core.primitives import uv_sphere

SETTINGS = BuildSettings(ray_map=16, bounces=2, seed_stride=4)
BOX = (np.array([-4.0, -4.0, -3.0]), np.array([4.0, 4.0, 3.0]))
GRID = Grid([2.5, -0.5, 0.0], [3.0, 0.5, 0.0], (2, 2, 1))
SEED = 12
# Whole-test limits: a case that hangs trips the first, one that reads a bomb the second.
HANG_SECONDS = 120
PEAK_BYTES = 16e6


def _reflectors():
    return [uv_sphere([0, 0, 0], 1.0, 24, 12, name="ball"), uv_sphere([0.3, 1.6, 0.2], 0.4, 16, 8, name="small")]


@pytest.fixture(scope="module")
def intact(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    cache = build_cache(_reflectors(), [], GRID, SETTINGS, root / "whole", box=BOX, workers=2)
    for i in range(2):
        build_cache(_reflectors(), [], GRID, SETTINGS, root / "farm", box=BOX, workers=1, shard=(i, 2))
    return root, _use(cache)


def _use(cache):
    """What a morph from the cache depends on, every location loaded as a morph loads it: equal
    fingerprints morph alike (everything downstream is a function of them)."""
    out = [json.dumps([cache.grid.to_json(), cache.settings.to_json(), [b.tolist() for b in cache.box], cache.layers,
                      cache.portals])]
    for k in range(cache.grid.count):
        p = cache.location(k)
        out += [p.rays.eye, *(np.nan_to_num(getattr(q, f), nan=-7.0) for q in p.rays.planes
                              for f in ("start", "direction", "length", "layer")),
                *(getattr(p.octree, f) for f in p.octree.ARRAYS)]
    return out


def _same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))


class Outcomes:
    def __init__(self, expected):
        self.expected = expected
        self.counts = {"refused": 0, "same": 0, "silently wrong": 0, "traceback": 0, "hang": 0}
        self.failures = []

    def run(self, label, use, names=()):
        """``use()`` loads and morphs; a refusal must name one of ``names``."""
        start = time.perf_counter()
        try:
            got = use()
        except ReflMorphError as e:
            kind = "refused"
            if names and not any(n in str(e) for n in names):
                self.failures.append(f"{label}: the message names none of {names}: {e}")
        except Exception as e:  # noqa: BLE001 - any other exception is what this test catches
            kind = "traceback"
            self.failures.append(f"{label}: {type(e).__name__}: {e}")
        else:
            kind = "same" if _same(got, self.expected) else "silently wrong"
            if kind != "same":
                self.failures.append(f"{label}: accepted, and morphs differently")
        if time.perf_counter() - start > 10:
            kind = "hang"
            self.failures.append(f"{label}: took {time.perf_counter() - start:.0f} s")
        self.counts[kind] += 1


class Work:
    """A copy of an intact cache to damage, restored before each case (copying is slow)."""

    def __init__(self, source: Path, target: Path):
        shutil.copytree(source, target)
        self.folder = target
        self.saved = {p.name: (p.read_bytes(), self._stamp(p)) for p in target.iterdir()}

    @staticmethod
    def _stamp(p: Path):
        st = p.lstat()
        return st.st_mode, st.st_size, st.st_mtime_ns

    def fresh(self) -> Path:
        for name, (data, stamp) in self.saved.items():
            p = self.folder / name
            if self._stamp(p) != stamp:
                if p.is_dir() and not p.is_symlink():
                    p.rmdir()
                elif not p.is_file() or p.is_symlink():
                    p.unlink()
                p.write_bytes(data)
                os.utime(p, ns=(stamp[2], stamp[2]))
        return self.folder


def _manifest(folder):
    return json.loads((folder / cachefile.MANIFEST).read_text())


def _leaves(value, path=()):
    """Every (path, value) of a JSON record, inner nodes included."""
    yield path, value
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for k, v in items:
        yield from _leaves(v, path + (k,))


def _set(record, path, value):
    for k in path[:-1]:
        record = record[k]
    if value is _DELETE:
        del record[path[-1]]
    else:
        record[path[-1]] = value


_DELETE = object()
WRONG = [None, "x", -1, 0, 1.5, 2 ** 70, [], {}, True, [1, 2, 3], 1e308, _DELETE]


def _manifest_cases(rng, record, n):
    paths = [p for p, _ in _leaves(record) if p]
    for i in rng.choice(len(paths) * len(WRONG), size=n, replace=False):
        path, value = paths[i // len(WRONG)], WRONG[i % len(WRONG)]
        if value is _DELETE and isinstance(path[-1], int):
            continue
        changed = copy.deepcopy(record)
        _set(changed, path, value)
        yield path, changed


def _names(path):
    return tuple(str(k) for k in path if isinstance(k, str)) + ("was edited", "manifest.json")


def _arrays(path):
    with np.load(path, allow_pickle=False) as z:
        a = {k: z[k] for k in z.files}
    return a, json.loads(str(a.pop("meta")))


def _write_crafted(folder, k, arrays, meta):
    """A location file as the add-on writes it, with the manifest made to match: the schema,
    not the checksum, has to catch what is wrong."""
    name = cachefile.location_name(k)
    size, sha = cachefile.write_location(folder / name, arrays, meta)
    m = _manifest(folder)
    m["locations"][k].update(file_bytes=size, sha256=sha)
    (folder / cachefile.MANIFEST).write_text(json.dumps(m))


def _location_cases(arrays, meta):
    """(label, arrays, meta) crafted from one location's: every member's kind of lie."""
    W = SETTINGS.ray_map

    def change(label, **members):
        a = dict(arrays)
        for key, value in members.items():
            if value is None:
                del a[key]
            else:
                a[key] = value
        return label, a, meta

    node, offsets = arrays["oct_node"], arrays["oct_offsets"]
    yield change("octree child index out of range", oct_node=np.where(node >= 0, node + 10 ** 6, node).astype(np.int32))
    yield change("octree child pointing back", oct_node=np.where(node >= 0, 0, node).astype(np.int32))
    yield change("octree leaf beyond the leaves", oct_node=np.where(node <= -2, -(10 ** 6), node).astype(np.int32))
    yield change("decreasing offsets", oct_offsets=offsets[::-1].copy())
    yield change("offsets past the entries", oct_offsets=(offsets + 7).astype(np.uint32))
    yield change("entries beyond the seeds", oct_entries=(arrays["oct_entries"].astype(np.uint32) + 10 ** 5))
    yield change("seeds beyond the texels", oct_seeds=(arrays["oct_seeds"] + 10 ** 6).astype(np.uint32))
    yield change("negative tubes", oct_tubes=-arrays["oct_tubes"])
    yield change("NaN tubes", oct_tubes=np.full_like(arrays["oct_tubes"], np.nan))
    yield change("octree layers", oct_layers=np.array(99))
    yield change("empty octree box", oct_box=np.zeros((2, 3)))
    yield change("all-NaN t0", p0_t0=np.full((W, W), np.nan, np.float32))
    yield change("infinite t0", p0_t0=np.full((W, W), np.inf, np.float32))
    yield change("NaN direction", p0_dir=np.full((W, W, 3), np.nan, np.float32))
    yield change("negative length", p0_length=-np.abs(arrays["p0_length"]) - 1)
    yield change("wrong shape", p0_dir=np.zeros((W, W + 1, 3), np.float32))
    yield change("transposed", p0_dir=np.ascontiguousarray(arrays["p0_dir"].transpose(2, 0, 1)))
    yield change("wrong dtype", p0_length=arrays["p0_length"].astype(np.float64))
    yield change("structured dtype", eye=np.zeros(3, dtype=[("x", "<f8")]))
    yield change("big-endian", eye=arrays["eye"].astype(">f8"))
    yield change("camera of another ray map", cameras=np.concatenate([arrays["cameras"][:, :16],
                                                                       np.full((2, 1), 64.0)], axis=1))
    yield change("eye moved", eye=arrays["eye"] + 0.25)
    yield change("reflector out of range", plane_keys=np.where(arrays["plane_keys"] == 1, 9, arrays["plane_keys"]).astype(np.int32))
    yield change("duplicate planes", plane_keys=np.zeros_like(arrays["plane_keys"]))
    yield change("bounce 5", plane_keys=(arrays["plane_keys"] * [1, 5]).astype(np.int32))
    yield change("layers garbage", layers=np.full_like(arrays["layers"], 7))
    yield change("layers repeated", layers=np.repeat(arrays["layers"][:1], len(arrays["layers"]), axis=0))
    yield change("layer ids out of range", p1_layer=np.full((W, W), 300, np.int16))
    yield change("many layers", layers=np.arange(-1, 5000 * 2 - 1, dtype=np.int32).reshape(5000, 2))
    yield change("missing member", p0_dir=None)
    yield change("missing octree", oct_node=None)
    yield change("no octree root", oct_node=np.zeros(0, np.int32))
    yield change("NaN eye", eye=np.full(3, np.nan))
    yield ("meta of another location", arrays, {**meta, "index": meta["index"] + 1})
    yield ("meta of another build", arrays, {**meta, "inputs": "0" * 64})
    yield ("meta stats garbage", arrays, {**meta, "stats": {"layers": "garbage"}})
    yield ("meta stats layers of other reflectors", arrays, {**meta, "stats": {**meta["stats"], "layers": [[200]]}})
    yield ("meta stats portals of other reflectors", arrays, {**meta, "stats": {**meta["stats"], "portals": [200]}})
    yield ("meta stats portals repeated", arrays, {**meta, "stats": {**meta["stats"], "portals": [0, 0]}})


def _zip_cases(path, rng):
    """Damage below the .npy level: the zip itself (the manifest is made to match)."""
    data = path.read_bytes()
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}

    def rezip(label, entries, method=zipfile.ZIP_STORED):
        buf = __import__("io").BytesIO()
        with zipfile.ZipFile(buf, "w", method) as z:
            for name, blob in entries.items():
                z.writestr(name, blob)
        return label, buf.getvalue()

    bomb = b"\0" * (64 << 20)
    yield rezip("a known member as a zip bomb", {**members, "p0_dir.npy": bomb}, zipfile.ZIP_DEFLATED)
    yield rezip("an unknown member as a zip bomb (not read)", {**members, "extra.npy": bomb}, zipfile.ZIP_DEFLATED)
    yield rezip("every member compressed", members, zipfile.ZIP_DEFLATED)
    yield rezip("an unknown member (not read)", {**members, "junk.npy": b"\x93NUMPY garbage"})
    header = np.lib.format.header_data_from_array_1_0(np.zeros(3))
    header["shape"] = (1 << 40,)
    lie = __import__("io").BytesIO()
    np.lib.format.write_array_header_1_0(lie, header)
    yield rezip("a header claiming 2^40 values", {**members, "oct_node.npy": lie.getvalue() + b"\0" * 8})
    yield rezip("not a .npy member", {**members, "eye.npy": b"not numpy at all"})
    for _ in range(6):
        cut = int(rng.integers(1, len(data)))
        yield f"truncated at {cut}", data[:cut]
    for _ in range(6):
        blob = bytearray(data)
        for i in rng.integers(0, len(blob), size=4):
            blob[i] ^= int(rng.integers(1, 256))
        yield "bytes flipped", bytes(blob)
    yield "random bytes", rng.bytes(len(data))
    yield "empty", b""


def test_damaged_and_crafted_caches_are_refused(intact, tmp_path):
    root, expected = intact
    rng = np.random.default_rng(SEED)
    out = Outcomes(expected)
    victim = cachefile.location_name(0)  # the first corner loaded: a refusal comes before any other location
    zip_cases = list(_zip_cases(root / "whole" / victim, rng))  # made before measuring: the bombs are big here
    faulthandler.dump_traceback_later(HANG_SECONDS, exit=True)
    tracemalloc.start()
    try:
        work, farm = Work(root / "whole", tmp_path / "whole"), Work(root / "farm", tmp_path / "farm")
        record = _manifest(root / "whole")

        def with_manifest(text: bytes):
            folder = work.fresh()
            (folder / cachefile.MANIFEST).write_bytes(text)
            return lambda: _use(load_cache(folder))

        # The manifest: text, structure, then every field given each kind of wrong value.
        good = json.dumps(record).encode()
        for label, text in [("empty", b""), ("random bytes", rng.bytes(2000)), ("not UTF-8", b"\xff\xfe{}"),
                            ("a list", b"[]"), ("a number", b"42"), ("nested 10^5 deep", b"[" * 100_000 + b"]" * 100_000),
                            ("NaN", good.replace(b'"rays_per_leaf_avg": ', b'"rays_per_leaf_avg": NaN, "x": ', 1)),
                            ("a 5000-digit number", good.replace(b'"bytes": ', b'"bytes": ' + b"9" * 5000 + b', "x": ', 1))] \
                + [(f"truncated at {c}", good[:c]) for c in rng.integers(1, len(good), size=8)]:
            out.run(f"manifest {label}", with_manifest(text), ("manifest",))
        for path, changed in _manifest_cases(rng, record, 160):
            out.run(f"manifest {path}", with_manifest(json.dumps(changed).encode()), _names(path))
        edited = copy.deepcopy(record)
        edited["grid"]["lo"][0] += 0.1
        out.run("grid edited", with_manifest(json.dumps(edited).encode()), ("was edited",))
        edited = copy.deepcopy(record)
        edited["grid"]["shape"] = [10 ** 9, 10 ** 9, 10 ** 9]
        out.run("shape product overflows int64", with_manifest(json.dumps(edited).encode()), ("grid",))
        for k in (0, 3):
            entry = copy.deepcopy(record)
            entry["locations"][k].pop("file_bytes")
            out.run("no file_bytes", with_manifest(json.dumps(entry).encode()), ("file_bytes",))
        for portals in ([200], [] if record["locations"][0]["portals"] else [0]):
            entry = copy.deepcopy(record)
            entry["locations"][0]["portals"] = portals  # another reflector's, or not the file's
            out.run(f"portals {portals}", with_manifest(json.dumps(entry).encode()), ("portals",))

        # Location files replaced or damaged (the manifest's size and checksum catch these).
        for label, blob in zip_cases:
            folder = work.fresh()
            (folder / victim).write_bytes(blob)
            out.run(f"damaged: {label}", lambda: _use(load_cache(folder)), (victim,))
            # The same file with a manifest that agrees: the zip and schema checks must catch it.
            m = _manifest(folder)
            m["locations"][0].update(file_bytes=len(blob) or 1, sha256=hashlib.sha256(blob).hexdigest())
            (folder / cachefile.MANIFEST).write_text(json.dumps(m))
            out.run(f"crafted zip: {label}", lambda: _use(load_cache(folder)), (victim,))
        folder = work.fresh()
        shutil.copy(folder / cachefile.location_name(1), folder / victim)
        out.run("another location's file", lambda: _use(load_cache(folder)), (victim,))

        # Crafted location files, consistent with the manifest: the schema must catch each.
        arrays, meta = _arrays(root / "whole" / victim)
        for label, a, m in _location_cases(arrays, meta):
            folder = work.fresh()
            _write_crafted(folder, 0, a, m)
            out.run(f"crafted: {label}", lambda: _use(load_cache(folder)), (victim,))
        folder = work.fresh()
        _write_crafted(folder, 0, {**arrays, "unknown": np.zeros(1000)}, meta)
        out.run("an unknown member (not read)", lambda: _use(load_cache(folder)))

        # Not files at all, named like cache files.
        for kind in ("folder", "fifo", "device"):
            if kind != "folder" and os.name == "nt":
                continue
            for name in (victim, cachefile.MANIFEST):
                target = work.fresh() / name
                target.unlink()
                {"folder": target.mkdir, "fifo": lambda: os.mkfifo(target),
                 "device": lambda: os.symlink(os.devnull, target)}[kind]()
                out.run(f"{name} is a {kind}", lambda: _use(load_cache(work.folder)), (name,))

        # Shard manifests for merge.
        shard = cachefile.shard_name(1, 2)
        shard_record = json.loads((root / "farm" / shard).read_text())
        for path, changed in _manifest_cases(rng, shard_record, 40):
            folder = farm.fresh()
            (folder / shard).write_text(json.dumps(changed))
            out.run(f"shard {path}", lambda: _use(merge_shards(folder)), _names(path) + (shard,))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        faulthandler.cancel_dump_traceback_later()
    print(f"\nfuzz outcomes: {out.counts}, peak traced memory {peak / 1e6:.1f} MB")
    assert not out.failures, "\n".join(out.failures[:30])
    assert out.counts["refused"] > 250
    assert peak < PEAK_BYTES, f"peak memory {peak / 1e6:.0f} MB"
