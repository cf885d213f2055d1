"""What a cache folder may hold, stated once: the manifest's fields and the location files'
members, with the sizes, ranges and relations the loaders rely on.

A reader checks a file against these tables before it allocates anything from it, so a damaged
or crafted cache is refused with a message naming the field or member, never an IndexError,
a hang or gigabytes of memory.

Manifest (JSON): ``MANIFEST`` gives the type, range and length of every field; nesting deeper
than ``MAX_DEPTH`` is refused before the text is parsed.

Location file (an uncompressed .npz, one .npy member per array): ``LOCATION`` lists every
member in reading order, with its dtypes, its shape in terms of sizes known by then, and its
values. Sizes:
    W  ray-map pixels per side     C  charts         B  bounces (all three from the manifest)
    P  planes: (reflector, bounce) pairs, C <= P <= C B
    L  layers (reflector sequences) seen from the location, K  the longest (K <= B)
    T  layer slots of the octree's offsets, max(L, 1)
    R  octree offsets, F T + 1 with F leaves      E  leaf entries      S  seed rays
    N  octree nodes
A member's size as stored in the zip is checked against its shape before it is read; members
are stored, not compressed, so none can expand past the file. Unknown members are not read.

To change the format, bump cachefile.VERSION and edit these tables.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .charts import ray_map_size
from .errors import CorruptCacheError
from .grid import MAX_LOCATIONS

HEX64 = re.compile(r"[0-9a-f]{64}")
# At most this many reflectors in one cache (a scene with more mirrors than this is no use case).
MAX_REFLECTORS = 256
# The manifest's deepest field is locations[i].layers[j][k]: 5 levels; allow a little more.
MAX_DEPTH = 8
# A location entry of the manifest takes ~300 bytes; more than this per location is no manifest.
MAX_MANIFEST_BYTES = 64 * 1024 + 4096 * MAX_LOCATIONS
MAX_NAME = 1024
MAX_COUNT = 2 ** 53  # integers JSON carries exactly


# -- JSON fields -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Int:
    lo: int = 0
    hi: int = MAX_COUNT

    def check(self, v, where):
        if not isinstance(v, int) or isinstance(v, bool):
            _bad(where, f"must be a whole number, got {show(v)}")
        if not self.lo <= v <= self.hi:
            _bad(where, f"must be between {self.lo} and {self.hi}, got {show(v)}")


@dataclass(frozen=True)
class Num:
    lo: float = -math.inf
    hi: float = math.inf

    def check(self, v, where):
        if not isinstance(v, (int, float)) or isinstance(v, bool) or (isinstance(v, int) and abs(v) > MAX_COUNT):
            _bad(where, f"must be a number, got {show(v)}")
        if not (math.isfinite(v) and self.lo <= v <= self.hi):
            _bad(where, f"must be a finite number from {self.lo} to {self.hi}, got {show(v)}")


@dataclass(frozen=True)
class Text:
    pattern: re.Pattern | None = None
    most: int = MAX_NAME

    def check(self, v, where):
        if not isinstance(v, str) or len(v) > self.most:
            _bad(where, f"must be a text of at most {self.most} characters, got {show(v)}")
        if self.pattern is not None and not self.pattern.fullmatch(v):
            _bad(where, f"is malformed ({show(v)})")


@dataclass(frozen=True)
class Seq:
    item: object
    least: int = 0
    most: int = MAX_COUNT

    def check(self, v, where):
        if not isinstance(v, list) or not self.least <= len(v) <= self.most:
            _bad(where, f"must be a list of {self.least} to {self.most} items, got {show(v)}")
        for i, x in enumerate(v):
            check_json(x, self.item, f"{where}[{i}]")


@dataclass(frozen=True)
class Maybe:
    item: object

    def check(self, v, where):
        if v is not None:
            check_json(v, self.item, where)


def check_json(value, spec, where: str = ""):
    """Check parsed JSON against a spec: a dict of field specs (each field required, others
    ignored), or one of the classes above."""
    if isinstance(spec, dict):
        if not isinstance(value, dict):
            _bad(where, f"must be an object, got {show(value)}")
        for key, sub in spec.items():
            if key not in value:
                _bad(f"{where}.{key}".lstrip("."), "is missing")
            check_json(value[key], sub, f"{where}.{key}".lstrip("."))
    else:
        spec.check(value, where)


VEC3 = Seq(Num(), 3, 3)
BOX = Seq(VEC3, 2, 2)
LAYER = Seq(Int(0, MAX_REFLECTORS - 1), 1, 4)
PORTALS = Seq(Int(0, MAX_REFLECTORS - 1), 0, MAX_REFLECTORS)  # the reflectors seen in reflections
STATS = {"bytes_per_location": Num(0), "rays_per_leaf_avg": Num(0), "rays_per_leaf_max": Int(),
         "seconds_per_location": Maybe(Num(0))}
# Settings are checked by BuildSettings itself (settings.LIMITS); here only that they are whole numbers.
SETTINGS = {k: Int() for k in ("ray_map", "octree_depth", "bounces", "seed_stride", "max_leaf_rays", "max_extra_depth")}
ENTRY = {"index": Int(0, MAX_LOCATIONS - 1), "file": Text(most=64), "bytes": Int(), "layers": Seq(LAYER),
         "portals": PORTALS, "file_bytes": Int(1), "sha256": Text(HEX64), "rays_per_leaf_avg": Num(0), "rays_per_leaf_max": Int(),
         "seconds": Maybe(Num(0))}
MANIFEST = {
    "inputs": Text(HEX64),
    "grid": {"lo": VEC3, "hi": VEC3, "shape": Seq(Int(1, MAX_LOCATIONS), 3, 3)},
    "settings": SETTINGS,
    "box": BOX,
    "reflectors": Seq({"name": Text(), "object": Text(), "digest": Text(HEX64), "triangles": Int(1), "bounds": BOX}, 1, MAX_REFLECTORS),
    "locations": Seq(ENTRY, 0, MAX_LOCATIONS),
    "stats": STATS,
}
# The record inside each location file.
META = {"index": Int(0, MAX_LOCATIONS - 1), "inputs": Text(HEX64),
        "stats": {"nodes": Int(), "leaves": Int(), "seeds": Int(), "entries": Int(), "rays_per_leaf_avg": Num(0),
                  "rays_per_leaf_max": Int(), "max_depth": Int(), "bytes": Int(), "layers": Seq(LAYER),
                  "portals": PORTALS}}


def parse_json(data: bytes, where: str):
    """JSON text -> value; refuses invalid UTF-8, NaN/Infinity and nesting beyond MAX_DEPTH."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CorruptCacheError(f"{where} is not text ({e})") from None
    if _depth(text) > MAX_DEPTH:
        raise CorruptCacheError(f"{where} nests deeper than {MAX_DEPTH} levels: not a Reflection Morphing record")
    try:
        return json.loads(text, parse_constant=_no_constant)
    except ValueError as e:  # JSONDecodeError, NaN, integers of thousands of digits
        raise CorruptCacheError(f"{where} is not valid JSON ({e})") from None


def _depth(text: str) -> int:
    """Deepest bracket nesting of JSON text, ignoring brackets inside strings (vectorized:
    a manifest may be tens of MB)."""
    bare = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text).encode("utf-8", "replace")
    b = np.frombuffer(bare, np.uint8)
    step = np.isin(b, (ord("["), ord("{"))).astype(np.int64) - np.isin(b, (ord("]"), ord("}")))
    return int(np.cumsum(step).max()) if len(step) else 0


def _no_constant(name):
    raise ValueError(f"{name} is not a number JSON allows")


def show(v) -> str:
    """A value, shortened for a message."""
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _bad(where, problem):
    raise CorruptCacheError(f"{where} {problem}")


# -- location files --------------------------------------------------------------------------

F4, F8, I2, I4, I8, U1, U2, U4 = (np.dtype(t) for t in ("<f4", "<f8", "<i2", "<i4", "<i8", "|u1", "<u2", "<u4"))
# The .npy header of a member is at most this long (numpy pads it to 64 bytes; ours are ~128).
MAX_HEADER = 4096
# The meta record: a JSON text of a few hundred characters (stored as UCS-4).
MAX_META_CHARS = 1 << 20


@dataclass(frozen=True)
class Member:
    """One array of a location file.

    ``name``: with ``{i}`` for one member per plane; ``planes`` then says which planes: "first"
    (bounce 1), "later" (bounce > 1) or "all". ``shape``: ints or size names; a name not known
    yet is defined by this member, bounded by ``most`` (a function of the sizes; None: by the
    file). ``finite``: "all" values finite, only where the plane's texel is "valid", or each
    finite or "nan" (no ray). ``check(array, reader, member, plane)``: the member's values and
    relations; it may record sizes in reader.sizes."""

    name: str
    dtypes: tuple
    shape: tuple
    planes: str = ""
    finite: str = ""
    most: dict | None = None
    check: Callable | None = None


def known_sizes(settings, n_charts: int, n_reflectors: int) -> dict[str, int]:
    """The sizes a location file's shapes start from (W, C, B): the cache's, not the file's
    (C counts charts, the engine's reflectors: charts.py)."""
    return {"W": ray_map_size(settings.ray_map, n_charts, n_reflectors), "C": n_charts, "B": settings.bounces}


@dataclass(frozen=True)
class Identity:
    """What a location file must be: location ``index`` of the build of ``inputs``, traced from
    grid node ``node`` in scene box ``box``, with ``sizes`` W, C and B."""

    index: int
    inputs: str
    node: np.ndarray
    box: tuple[np.ndarray, np.ndarray]
    sizes: dict


class ArrayReader:
    """The sizes and arrays read so far from one file of Members (LOCATION, or a derived
    file's rows: REACH, SPACING, REFINED)."""

    def __init__(self, name: str, sizes: dict, rows: tuple):
        self.name = name
        self.sizes = dict(sizes)
        self.rows = rows
        self.arrays: dict[str, np.ndarray] = {}
        self.meta: dict = {}

    def bad(self, member: str, problem: str):
        raise CorruptCacheError(f"cache file {self.name}: {member} {problem}; rebuild the cache")

    def expected(self, m: Member) -> list[tuple[str, int | None]]:
        """The members a row stands for, with the plane each is of (None: not per plane)."""
        return [(m.name, None)]

    def check_shape(self, m: Member, member: str, shape: tuple) -> int:
        """Check a header's shape against the row (recording the sizes it defines); returns
        its number of values."""
        if len(shape) != len(m.shape):
            self.bad(member, f"has {len(shape)} dimensions, expected {len(m.shape)} {m.shape}")
        new = {}
        for dim, n in zip(m.shape, shape):
            want = dim if isinstance(dim, int) else self.sizes.get(dim, new.get(dim))
            if want is None:
                most = (m.most or {}).get(dim)
                limit = most(self.sizes) if most is not None else None
                if limit is not None and n > limit:
                    self.bad(member, f"has {n} along {dim}, at most {limit} are possible")
                new[dim] = n
            elif n != want:
                self.bad(member, f"has shape {shape}, expected {dim} = {want} along that axis")
        self.sizes.update(new)
        return math.prod(shape)

    def values(self, m: Member, member: str, plane: int | None, a: np.ndarray):
        if m.finite:
            ok = np.isfinite(a)
            if m.finite == "nan":
                ok |= np.isnan(a)
            elif m.finite == "valid":
                where = self.valid[plane].reshape(self.valid[plane].shape + (1,) * (a.ndim - 2))
                ok |= ~where
            if not ok.all():
                self.bad(member, "holds NaN or infinite values where numbers are needed")
        self.arrays[member] = a
        if m.check is not None:
            m.check(a, self, member, plane)


class LocationReader(ArrayReader):
    """The sizes and arrays read so far from one location file (see LOCATION)."""

    def __init__(self, name: str, identity: Identity):
        super().__init__(name, identity.sizes, LOCATION)
        self.index = identity.index
        self.inputs = identity.inputs
        self.node = identity.node
        self.box = identity.box
        self.keys: list[tuple[int, int]] = []  # (reflector, bounce) of each plane
        self.valid: dict[int, np.ndarray] = {}  # plane -> (W, W) bool texels with a ray
        self.layers: list[tuple[int, ...]] = []

    def expected(self, m: Member) -> list[tuple[str, int | None]]:
        """The members a row stands for, with the plane each is of (None: not per plane)."""
        if not m.planes:
            return [(m.name, None)]
        pick = {"first": lambda b: b == 1, "later": lambda b: b > 1, "all": lambda b: True}[m.planes]
        return [(m.name.format(i=i), i) for i, (_, b) in enumerate(self.keys) if pick(b)]


def _meta(a, loc: LocationReader, member, plane):
    record = parse_json(str(a).encode("utf-8"), f"cache file {loc.name}: {member}")
    try:
        check_json(record, META)
    except CorruptCacheError as e:
        loc.bad(member, str(e))
    if record["inputs"] != loc.inputs:
        raise CorruptCacheError(f"cache file {loc.name} belongs to another build; rebuild the cache")
    if record["index"] != loc.index:
        raise CorruptCacheError(f"cache file {loc.name} holds location {record['index']}, not {loc.index} "
                                "(renamed or copied?); rebuild the cache")
    portals = record["stats"]["portals"]
    if portals != sorted(set(portals)) or any(k >= loc.sizes["C"] for k in portals):
        loc.bad(member, f"lists portals {show(portals)}, not distinct charts of the cache's {loc.sizes['C']}")
    loc.meta = record


def _eye(a, loc, member, plane):
    if np.abs(a - loc.node).max() > 1e-9 * max(1.0, float(np.abs(loc.node).max())):
        loc.bad(member, f"{a.tolist()} is not the grid node of location {loc.index}, {np.asarray(loc.node).tolist()}")


def _cameras(a, loc, member, plane):
    if (a[:, 16] != loc.sizes["W"]).any():
        loc.bad(member, f"are for ray maps of {a[:, 16].tolist()} pixels, the cache's are {loc.sizes['W']}")
    if not ((a[:, 13] > a[:, 12]) & (a[:, 15] > a[:, 14])).all():
        loc.bad(member, "have an empty window")


def _plane_keys(a, loc, member, plane):
    C, B = loc.sizes["C"], loc.sizes["B"]
    keys = [tuple(k) for k in a.tolist()]
    if not all(0 <= k < C and 1 <= b <= B for k, b in keys):
        loc.bad(member, f"name a reflector outside 0..{C - 1} or a bounce outside 1..{B}")
    if len(set(keys)) != len(keys) or any((k, b - 1) not in keys for k, b in keys if b > 1) \
            or any((k, 1) not in keys for k in range(C)):
        loc.bad(member, "are not one plane per reflector and bounce, each bounce after the one before")
    loc.keys = keys
    # Layers: the reflector sequences a plane's rays can follow, C^(b-1) per plane at most.
    loc.sizes["Lmax"] = min(sum(C ** (b - 1) for _, b in keys), len(keys) * loc.sizes["W"] ** 2)


def _layers(a, loc, member, plane):
    C, B = loc.sizes["C"], loc.sizes["B"]
    used = a >= 0
    length = used.sum(axis=1)
    # Each row: a reflector sequence, then -1 padding.
    rows_ok = (length >= 1) & (used == (np.arange(a.shape[1]) < length[:, None])).all(axis=1) & (a < C).all(axis=1) \
        & ((a >= 0) | (a == -1)).all(axis=1)
    if not rows_ok.all() or len(np.unique(a, axis=0)) != len(a):
        loc.bad(member, f"are not distinct sequences of reflectors 0..{C - 1} padded with -1")
    keys = np.array([k * (B + 1) + b for k, b in loc.keys])
    if len(a) and not np.isin(a[:, 0].astype(np.int64) * (B + 1) + length, keys).all():
        loc.bad(member, "name a reflector sequence no plane holds")
    loc.layers = [tuple(r[:n]) for r, n in zip(a.tolist(), length.tolist())]
    loc.sizes["T"] = max(len(a), 1)


def _t0(a, loc, member, plane):
    k = loc.keys[plane][0]
    loc.valid[plane] = np.isfinite(a)
    if loc.valid[plane].any() != ((k,) in loc.layers):
        loc.bad(member, f"disagrees with the layers on whether reflector {k} is seen")


def _margin(a, loc, member, plane):
    if (a > 1).any() or (a.astype(bool) & ~loc.valid[plane]).any():
        loc.bad(member, "marks texels other than rays (0 or 1, 1 only where the plane has a ray)")


def _plane_layer(a, loc, member, plane):
    k, b = loc.keys[plane]
    ids = np.unique(a)
    if ids[0] < -1 or ids[-1] >= len(loc.layers):
        loc.bad(member, f"names layers outside -1..{len(loc.layers) - 1}")
    if any(loc.layers[i][0] != k or len(loc.layers[i]) != b for i in ids[ids >= 0].tolist()):
        loc.bad(member, f"names layers that are not reflector {k}'s at bounce {b}")
    loc.valid[plane] = a >= 0


def _length(a, loc, member, plane):
    if (a[loc.valid[plane]] < 0).any():
        loc.bad(member, "holds negative segment lengths")
    if plane == len(loc.keys) - 1:  # the last plane: every layer must hold rays somewhere
        seen = {(k,) for i, (k, b) in enumerate(loc.keys) if b == 1 and loc.valid[i].any()}
        for i, (k, b) in enumerate(loc.keys):
            if b > 1:
                seen |= {loc.layers[l] for l in np.unique(loc.arrays[f"p{i}_layer"]).tolist() if l >= 0}
        if seen != set(loc.layers):
            loc.bad("layers", "list a layer with no rays")


def _box(a, loc, member, plane):
    if not np.array_equal(a, np.stack(loc.box)):
        loc.bad(member, f"{a.tolist()} is not the cache's scene box")


def _octree_layers(a, loc, member, plane):
    if int(a) != loc.sizes["T"]:
        loc.bad(member, f"is {int(a)}, the location has {loc.sizes['T']} layer slots")


def _offsets(a, loc, member, plane):
    R, T = loc.sizes["R"], loc.sizes["T"]
    if (R - 1) % T or a[0] != 0 or (np.diff(a.astype(np.int64)) < 0).any():
        loc.bad(member, f"are not {T} ascending offsets per leaf from 0")
    loc.sizes["F"] = (R - 1) // T
    loc.sizes["E"] = int(a[-1])


def _seeds(a, loc, member, plane):
    texels = len(loc.keys) * loc.sizes["W"] ** 2
    if len(a) and int(a.max()) >= texels:
        loc.bad(member, f"name texels beyond the {texels} of the location's planes")


def _entries(a, loc, member, plane):
    if len(a) and int(a.max()) >= loc.sizes["S"]:
        loc.bad(member, f"name seeds beyond the {loc.sizes['S']} stored")


def _tubes(a, loc, member, plane):
    if (a < 0).any():
        loc.bad(member, "holds negative radii")


def _nodes(a, loc, member, plane):
    v = a.astype(np.int64)
    if len(v) == 0:
        loc.bad(member, "hold no root")
    n = np.arange(len(v))
    inner = v >= 0
    # A child is made after its parent (build splits top-down), so pointers only go forward.
    if (inner & ((v <= n) | (v + 8 > len(v)))).any():
        loc.bad(member, "point to children outside the tree")
    if ((v <= -2) & (-2 - v >= loc.sizes["F"])).any():
        loc.bad(member, f"name leaves beyond the {loc.sizes['F']} stored")


_BY_FILE = None  # sizes bounded only by the file itself (members are stored, not compressed)
LOCATION = (
    Member("meta", ("U",), (), check=_meta),
    Member("eye", (F8,), (3,), finite="all", check=_eye),
    Member("cameras", (F8,), ("C", 17), finite="all", check=_cameras),
    Member("plane_keys", (I4,), ("P", 2), most={"P": lambda s: s["C"] * s["B"]}, check=_plane_keys),
    Member("layers", (I4,), ("L", "K"), most={"L": lambda s: s["Lmax"], "K": lambda s: s["B"]}, check=_layers),
    Member("p{i}_t0", (F4,), ("W", "W"), planes="first", finite="nan", check=_t0),
    Member("p{i}_margin", (U1,), ("W", "W"), planes="first", check=_margin),
    Member("p{i}_layer", (I2,), ("W", "W"), planes="later", check=_plane_layer),
    Member("p{i}_start", (F4,), ("W", "W", 3), planes="later", finite="valid"),
    Member("p{i}_dir", (F4,), ("W", "W", 3), planes="all", finite="valid"),
    Member("p{i}_length", (F4,), ("W", "W"), planes="all", finite="valid", check=_length),
    Member("oct_box", (F8,), (2, 3), finite="all", check=_box),
    Member("oct_layers", (I4, I8), (), check=_octree_layers),
    Member("oct_offsets", (U4,), ("R",), most={"R": _BY_FILE}, check=_offsets),
    Member("oct_seeds", (U4,), ("S",), most={"S": lambda s: s["P"] * s["W"] ** 2}, check=_seeds),
    Member("oct_entries", (U2, U4), ("E",), check=_entries),
    Member("oct_tubes", (F4,), ("S", 2), finite="all", check=_tubes),
    Member("oct_node", (I4,), ("N",), most={"N": _BY_FILE}, check=_nodes),
)


def dtype_allowed(m: Member, dtype: np.dtype) -> bool:
    if m.dtypes == ("U",):
        return dtype.kind == "U" and dtype.itemsize <= 4 * MAX_META_CHARS
    return dtype in m.dtypes


# -- derived files (derived.py) --------------------------------------------------------------
# Sizes: n vertices, m triangles (bounded by the file); G surface groups and the item's key
# come from the reader (the scene's object), the reach grid's side from reach.RESOLUTION.

DERIVED_META = {"kind": Text(re.compile(r"[a-z]+")), "key": Text(HEX64)}


def _derived_meta(a, reader, member, plane):
    record = parse_json(str(a).encode("utf-8"), f"cache file {reader.name}: {member}")
    try:
        check_json(record, {**DERIVED_META, **reader.spec})
    except CorruptCacheError as e:
        reader.bad(member, str(e))
    if record["kind"] != reader.kind or record["key"] != reader.key:
        reader.bad(member, f"is of another {record['kind']} item than the {reader.kind} asked for")
    reader.meta = record


def _zero_one(a, reader, member, plane):
    if (a > 1).any():
        reader.bad(member, "holds values other than 0 and 1")


def _not_negative(a, reader, member, plane):
    if np.isnan(a).any() or (a < 0).any():
        reader.bad(member, "holds negative or undefined spacings")


def _triangles(a, reader, member, plane):
    if len(a) and (int(a.min()) < 0 or int(a.max()) >= reader.sizes["n"]):
        reader.bad(member, f"name vertices outside 0..{reader.sizes['n'] - 1}")


def _labels(a, reader, member, plane):
    G = reader.sizes["G"]
    if len(a) and (int(a.min()) < 0 or int(a.max()) >= G or (np.diff(a) < 0).any()):
        reader.bad(member, f"are not ascending surface groups 0..{G - 1}")


REACH = (
    Member("meta", ("U",), (), check=_derived_meta),
    Member("voxels", (U1,), ("R", "R", "R"), check=_zero_one),
)
SPACING = (
    Member("meta", ("U",), (), check=_derived_meta),
    Member("least", (F4,), ("S", "S", "S"), check=_not_negative),
)
REFINED = (
    Member("meta", ("U",), (), check=_derived_meta),
    Member("positions", (F8,), ("n", 3), finite="all", most={"n": _BY_FILE}),
    Member("normal", (F4,), ("n", 3), finite="all"),
    Member("uv", (F4,), ("n", 2), finite="all"),
    Member("triangles", (I4,), ("m", 3), most={"m": _BY_FILE}, check=_triangles),
    Member("labels", (I4,), ("m",), check=_labels),
)
