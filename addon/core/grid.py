"""The regular 3D grid of sampling locations and how an eye finds its cell."""

from __future__ import annotations

import math

from dataclasses import dataclass

import numpy as np

from .errors import InputError, MemoryBudgetError
from .settings import whole_number

# Refuse a grid with more sampling locations than this outright.
MAX_LOCATIONS = 250_000

# Corner order of a cell: bit 0 = +x, bit 1 = +y, bit 2 = +z.
CORNER_OFFSETS = np.array([[(c >> a) & 1 for a in range(3)] for c in range(8)], dtype=np.int64)
CELL_CORNERS = len(CORNER_OFFSETS)


@dataclass(frozen=True)
class CellLocation:
    """Where an eye sits in the grid."""

    cell: tuple[int, int, int]  # lower corner node of the cell
    corners: np.ndarray  # (8,) location indices, CORNER_OFFSETS order (repeated on flat axes)
    weights: np.ndarray  # (8,) trilinear weights, sum 1
    inside: bool  # False when the eye was clamped onto the grid
    outside: float  # how far the eye is from the grid's box (0 inside)


@dataclass(frozen=True, eq=False)
class Grid:
    """Sampling locations on the nodes of a box ``lo``..``hi`` with ``shape`` nodes per axis.

    An axis with one node holds it at the middle of ``lo``..``hi`` (a flat grid for a camera
    that moves in a plane).
    """

    lo: np.ndarray
    hi: np.ndarray
    shape: tuple[int, int, int]

    def __post_init__(self):
        try:
            lo = np.asarray(self.lo, dtype=np.float64).reshape(-1)
            hi = np.asarray(self.hi, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"the grid box needs lo and hi as 3 numbers each, got {self.lo!r} and {self.hi!r}") from None
        given = np.asarray(self.shape, dtype=object).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,) or given.shape != (3,):
            raise InputError("the grid needs lo and hi as 3 numbers each and a shape of 3 node counts")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise InputError("the grid box has NaN or infinite corners")
        shape = tuple(whole_number(n, f"the grid's node count along {'xyz'[a]}", 1, MAX_LOCATIONS)
                      for a, n in enumerate(given.tolist()))
        count = math.prod(shape)
        if count > MAX_LOCATIONS:
            raise MemoryBudgetError(f"the grid has {count} sampling locations (shape {shape}); "
                                    f"at most {MAX_LOCATIONS} are supported: use fewer nodes per axis")
        for a in range(3):
            if shape[a] > 1 and not hi[a] > lo[a]:
                raise InputError(f"grid axis {'xyz'[a]} has {shape[a]} nodes but no extent (lo {lo[a]} >= hi {hi[a]})")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", np.maximum(hi, lo))
        object.__setattr__(self, "shape", shape)

    @property
    def count(self) -> int:
        return math.prod(self.shape)

    @property
    def spacing(self) -> np.ndarray:
        """Node spacing per axis (0 on an axis with one node)."""
        n = np.asarray(self.shape)
        return np.where(n > 1, (self.hi - self.lo) / np.maximum(n - 1, 1), 0.0)

    def node(self, ijk) -> np.ndarray:
        ijk = np.asarray(ijk, dtype=np.float64)
        n = np.asarray(self.shape)
        return np.where(n > 1, self.lo + ijk * self.spacing, (self.lo + self.hi) / 2)

    def locations(self) -> np.ndarray:
        """All sampling locations, ``(count, 3)``, index = i + nx * (j + ny * k)."""
        return self.node(self.ijk(np.arange(self.count)))

    def index(self, ijk) -> np.ndarray:
        ijk = np.asarray(ijk, dtype=np.int64)
        nx, ny, _ = self.shape
        return ijk[..., 0] + nx * (ijk[..., 1] + ny * ijk[..., 2])

    def ijk(self, index) -> np.ndarray:
        index = np.asarray(index, dtype=np.int64)
        nx, ny, _ = self.shape
        return np.stack([index % nx, (index // nx) % ny, index // (nx * ny)], axis=-1)

    def locate(self, eye) -> CellLocation:
        """The cell that holds ``eye`` and its weights; an eye outside the grid gets the nearest
        cell, weighted at the nearest point of the grid's box (a flat axis takes any value).
        Morphing from there carries the parallax on with the corners' eye derivatives: with the
        eye held at the box instead, the reflections in a unit sphere seen from 2.5 beyond a
        0.4-wide grid were 4-10 times further off (1080p median: 11 px against 1 px straight
        out, 107 against 24 px above)."""
        try:
            eye = np.asarray(eye, dtype=np.float64).reshape(3)
        except (TypeError, ValueError):
            raise InputError(f"the eye must be 3 numbers, got {eye!r}") from None
        if not np.isfinite(eye).all():
            raise InputError(f"the eye position {eye.tolist()} is not finite")
        n = np.asarray(self.shape)
        f = np.clip(self._node_coordinates(eye), 0, n - 1)
        return self.locate_in(np.minimum(np.floor(f), np.maximum(n - 2, 0)).astype(np.int64), eye)

    def locate_in(self, cell, eye) -> CellLocation:
        """``eye`` weighted in ``cell``, which need not hold it: at the nearest point of that
        cell's box, as locate() does beyond the grid (the cell drawn while the eye's own is
        prepared)."""
        cell = np.asarray(cell, np.int64)
        eye = np.asarray(eye, np.float64)
        n = np.asarray(self.shape)
        frac = np.clip(self._node_coordinates(eye) - cell, 0.0, 1.0)
        w = np.prod(np.where(CORNER_OFFSETS == 1, frac, 1 - frac), axis=1)
        # The nearest point of the cell's box (a flat axis takes any value).
        nearest = np.where(n > 1, self.lo + (cell + frac) * self.spacing, eye)
        outside = float(np.linalg.norm(eye - nearest))
        inside = outside <= 1e-9 * max(float(np.linalg.norm(self.hi - self.lo)), 1e-300)
        return CellLocation(tuple(int(c) for c in cell), self.corners(cell), w, inside, outside)

    def _node_coordinates(self, eye) -> np.ndarray:
        """Continuous node coordinates of a point (0 on flat axes)."""
        n = np.asarray(self.shape)
        span = np.where(n > 1, self.hi - self.lo, 1.0)
        return np.where(n > 1, (eye - self.lo) / span * (n - 1), 0.0)

    def corners(self, cell) -> np.ndarray:
        """(8,) location indices of a cell's corners, CORNER_OFFSETS order."""
        return self.index(np.minimum(np.asarray(cell) + CORNER_OFFSETS, np.asarray(self.shape) - 1))

    def ahead(self, eye, velocity) -> tuple[int, int, int] | None:
        """The cell an eye moving along ``velocity`` enters next: across the face of its own
        cell it reaches first (None when it stands still, is outside or leaves the grid). In
        plain floats: it runs every frame."""
        cell, reach, axis = [], math.inf, -1
        for k in range(3):
            n, lo, hi = self.shape[k], float(self.lo[k]), float(self.hi[k])
            e, v = float(eye[k]), float(velocity[k])
            if n < 2:
                cell.append(0)
                continue
            size = (hi - lo) / (n - 1)
            if not lo <= e <= hi:
                return None
            c = min(int((e - lo) / size), n - 2)
            cell.append(c)
            if v != 0.0:
                t = (lo + (c + (v > 0)) * size - e) / v
                if t < reach:
                    reach, axis = t, k
        if axis < 0:
            return None
        cell[axis] += 1 if velocity[axis] > 0 else -1
        return tuple(cell) if 0 <= cell[axis] <= self.shape[axis] - 2 else None

    def to_json(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist(), "shape": list(self.shape)}

    @classmethod
    def from_json(cls, d: dict) -> "Grid":
        if not isinstance(d, dict) or not {"lo", "hi", "shape"} <= set(d):
            raise InputError(f"a grid record needs lo, hi and shape, got {d!r}"[:200])
        return cls(d["lo"], d["hi"], d["shape"])
