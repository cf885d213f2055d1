"""Triangle meshes as the engine sees them: world-space arrays, validated once."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

# Below this area (relative to the squared mesh size) a triangle has no usable normal.
_DEGENERATE_AREA = 1e-14


@dataclass(frozen=True, eq=False)
class Mesh:
    """A world-space triangle mesh.

    ``normals`` is optional: per vertex ``(V, 3)`` or per triangle corner ``(T, 3, 3)``
    (what Blender's ``corner_normals`` give for smooth and custom shading). Without normals
    the mesh is flat shaded.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray | None = None
    name: str = ""
    _corner_normals: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        label = f"mesh '{self.name}'" if self.name else "a mesh"
        v = np.asarray(self.vertices, dtype=np.float64)
        t = np.asarray(self.triangles)
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"{label}: vertices must be an (N, 3) array, got shape {v.shape}")
        if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
            raise InputError(f"{label}: triangles must be an (M, 3) integer array, got {t.dtype} {t.shape}")
        if len(t) == 0:
            raise InputError(f"{label} has no triangles")
        if not np.isfinite(v).all():
            raise InputError(f"{label} has NaN or infinite vertex coordinates")
        if t.min() < 0 or t.max() >= len(v):
            raise InputError(f"{label}: a triangle refers to a vertex that does not exist")
        t = t.astype(np.int32)
        face_n, area2 = _faces(v, t)
        degenerate = area2 <= _least_area2(v)
        if degenerate.any():
            raise InputError(
                f"{label} has {int(degenerate.sum())} degenerate (zero-area) triangles, e.g. #{int(np.argmax(degenerate))}; "
                "remove them (in Blender: Mesh > Clean Up > Merge by Distance / Degenerate Dissolve)")
        face_n /= area2[:, None]
        corner = self._corner_normals_from(self.normals, v, t, face_n, label)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)
        object.__setattr__(self, "_corner_normals", corner)

    @staticmethod
    def _corner_normals_from(normals, v, t, face_n, label):
        if normals is None:
            return np.repeat(face_n[:, None, :], 3, axis=1).astype(np.float32)
        n = np.asarray(normals, dtype=np.float64)
        if n.shape == v.shape:
            n = n[t]
        elif n.shape != (len(t), 3, 3):
            raise InputError(f"{label}: normals must be per vertex {v.shape} or per corner {(len(t), 3, 3)}, got {n.shape}")
        if not np.isfinite(n).all():
            raise InputError(f"{label} has NaN or infinite normals")
        length = np.linalg.norm(n, axis=2, keepdims=True)
        # A zero normal (Blender gives them on loose geometry) falls back to the face normal.
        n = np.where(length > 1e-12, n / np.maximum(length, 1e-30), face_n[:, None, :])
        return n.astype(np.float32)

    @property
    def corner_normals(self) -> np.ndarray:
        """Unit normals per triangle corner, ``(T, 3, 3)`` float32."""
        return self._corner_normals

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def is_closed(self) -> bool:
        """True when every edge is shared by exactly two triangles (a watertight surface)."""
        e = np.sort(self.triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, counts = np.unique(e[:, 0].astype(np.int64) * (len(self.vertices) + 1) + e[:, 1], return_counts=True)
        return bool((counts == 2).all())

    def digest(self) -> str:
        """Content hash of geometry and shading, for stale-cache detection."""
        h = hashlib.sha256()
        for a in (self.vertices, self.triangles, self._corner_normals):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()


def vertex_normals(n_vertices: int, triangles, corner_normals) -> np.ndarray:
    """(n_vertices, 3) unit normals: the sum of the given triangles' corner normals at each
    vertex (zero for a vertex none of them uses)."""
    normal = np.zeros((n_vertices, 3))
    np.add.at(normal, np.asarray(triangles).ravel(), np.asarray(corner_normals, np.float64).reshape(-1, 3))
    return normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)


def with_area(vertices, triangles) -> np.ndarray:
    """(T,) bool: triangles with a usable normal (not degenerate)."""
    v = np.asarray(vertices, np.float64)
    return _faces(v, np.asarray(triangles))[1] > _least_area2(v)


def _faces(v, t):
    """Unnormalised face normals and their lengths (twice the areas)."""
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    return n, np.linalg.norm(n, axis=1)


def _least_area2(v) -> float:
    size = max(float(np.ptp(v, axis=0).max()), 1e-30) if len(v) else 1.0
    return _DEGENERATE_AREA * size * size
