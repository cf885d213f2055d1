"""Embree ray casting against reflector meshes, with interpolated shading normals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from embreex.mesh_construction import TriangleMesh
from embreex.rtcore_scene import EmbreeScene

from .mesh import Mesh

# Rays per embreex call: large enough to amortise the call, small enough to bound memory.
_CHUNK = 1 << 18


@dataclass
class Hits:
    t: np.ndarray  # (N,) distance, inf on a miss
    mesh: np.ndarray  # (N,) index into the tracer's meshes, -1 on a miss
    point: np.ndarray  # (N, 3) float64 hit point (NaN on a miss)
    normal: np.ndarray  # (N, 3) interpolated unit shading normal
    geometric: np.ndarray  # (N, 3) unit geometric normal
    triangle: np.ndarray  # (N,) triangle index in its mesh (0 on a miss)

    @property
    def hit(self) -> np.ndarray:
        return self.mesh >= 0


class Tracer:
    """One Embree scene over some meshes; geometry id = position in ``meshes``.

    Thread-safe for concurrent ``intersect`` calls once constructed (the BVH is committed here).
    """

    def __init__(self, meshes: list[Mesh]):
        self.meshes = list(meshes)
        self._scene = EmbreeScene()
        self._keep = []
        for m in self.meshes:
            v = np.ascontiguousarray(m.vertices, dtype=np.float32)
            t = np.ascontiguousarray(m.triangles, dtype=np.int32)
            self._keep.append((v, t))
            TriangleMesh(self._scene, v, t)
        # Embree builds the BVH on the first query: do it now, on one thread, before any worker.
        self._scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), output=1)

    def intersect(self, origins: np.ndarray, directions: np.ndarray, offset: float = 0.0) -> Hits:
        """First hits of rays ``origins + t * directions`` with t > ``offset`` (directions unit)."""
        n = len(origins)
        t = np.full(n, np.inf)
        mesh = np.full(n, -1, dtype=np.int64)
        prim = np.zeros(n, dtype=np.int64)
        uv = np.zeros((n, 2))
        start = np.asarray(origins, dtype=np.float64) + offset * directions
        for a in range(0, n, _CHUNK):
            b = min(a + _CHUNK, n)
            r = self._scene.run(start[a:b].astype(np.float32), directions[a:b].astype(np.float32), output=1)
            ok = r["geomID"] >= 0
            idx = np.nonzero(ok)[0] + a
            t[idx] = r["tfar"][ok] + offset
            mesh[idx] = r["geomID"][ok]
            prim[idx] = r["primID"][ok]
            uv[idx, 0] = r["u"][ok]
            uv[idx, 1] = r["v"][ok]
        return self._shade(origins, directions, t, mesh, prim, uv)

    def _shade(self, origins, directions, t, mesh, prim, uv) -> Hits:
        n = len(t)
        point = np.full((n, 3), np.nan)
        normal = np.full((n, 3), np.nan)
        geometric = np.full((n, 3), np.nan)
        w = np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        for k, m in enumerate(self.meshes):
            sel = np.nonzero(mesh == k)[0]
            if len(sel) == 0:
                continue
            tri = m.triangles[prim[sel]]
            corners = m.vertices[tri]  # (n, 3, 3)
            # Barycentric hit point in float64: more exact than origin + t * dir from float32 tfar.
            point[sel] = np.einsum("nc,ncd->nd", w[sel], corners)
            nrm = np.einsum("nc,ncd->nd", w[sel], m.corner_normals[prim[sel]].astype(np.float64))
            normal[sel] = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
            g = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
            geometric[sel] = g / np.linalg.norm(g, axis=1, keepdims=True)
        return Hits(t, mesh, point, normal, geometric, prim)
