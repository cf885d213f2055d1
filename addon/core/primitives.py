"""Analytic shapes as meshes, for tests, benchmarks and the demo."""

from __future__ import annotations

import numpy as np

from .mesh import Mesh


def uv_sphere(centre=(0.0, 0.0, 0.0), radius: float = 1.0, segments: int = 128, rings: int = 64, name: str = "sphere",
              smooth: bool = True) -> Mesh:
    """A closed UV sphere; smooth normals are the exact sphere normals at the vertices."""
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    T, PH = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(PH), np.sin(T) * np.sin(PH), np.cos(T)], axis=-1).reshape(-1, 3)
    unit = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])
    s = segments
    nxt = (np.arange(s) + 1) % s
    cur = np.arange(s)
    tris = [np.stack([np.zeros(s, int), 1 + cur, 1 + nxt], axis=1)]
    r = np.arange(rings - 2)[:, None]
    a, b = 1 + r * s + cur, 1 + r * s + nxt
    c, d = a + s, b + s
    tris.append(np.stack([a, c, b], axis=-1).reshape(-1, 3))
    tris.append(np.stack([b, c, d], axis=-1).reshape(-1, 3))
    last = 1 + (rings - 2) * s
    tris.append(np.stack([last + cur, np.full(s, len(unit) - 1), last + nxt], axis=1))
    return Mesh(unit * radius + np.asarray(centre, float), np.concatenate(tris), unit if smooth else None, name)


def quad(centre, u_axis, v_axis, name: str = "quad", subdivisions: int = 1) -> Mesh:
    """A flat rectangle centre +- u_axis +- v_axis, split into subdivisions^2 cells."""
    n = subdivisions + 1
    g = np.linspace(-1, 1, n)
    U, V = np.meshgrid(g, g, indexing="ij")
    v = np.asarray(centre, float) + U.reshape(-1, 1) * np.asarray(u_axis, float) + V.reshape(-1, 1) * np.asarray(v_axis, float)
    i, j = np.meshgrid(np.arange(subdivisions), np.arange(subdivisions), indexing="ij")
    a = (i * n + j).ravel()
    t = np.concatenate([np.stack([a, a + n, a + 1], 1), np.stack([a + 1, a + n, a + n + 1], 1)])
    return Mesh(v, t, None, name)
