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


def _grid_triangles(rows: int, cols: int, wrap_cols: bool = False, wrap_rows: bool = False) -> np.ndarray:
    """Two triangles per cell of a rows x cols vertex grid (index = row * cols + col)."""
    r = np.arange(rows if wrap_rows else rows - 1)
    c = np.arange(cols if wrap_cols else cols - 1)
    R, C = np.meshgrid(r, c, indexing="ij")
    a = R * cols + C
    b = R * cols + (C + 1) % cols
    d = ((R + 1) % rows) * cols + C
    e = ((R + 1) % rows) * cols + (C + 1) % cols
    return np.concatenate([np.stack([a, b, e], -1).reshape(-1, 3), np.stack([a, e, d], -1).reshape(-1, 3)])


def lathe(profile, segments: int = 128, centre=(0.0, 0.0, 0.0), name: str = "lathe") -> Mesh:
    """A surface of revolution about the z axis: ``profile`` (n, 2) of (radius, height) points,
    in order along the curve, revolved through ``segments`` steps. Radii are > 0, except that
    an end of the profile may lie on the axis (radius 0): the surface is closed there by one
    pole vertex. Smooth normals are the profile's own (its tangent turned by -90 degrees in the
    (radius, height) plane: outward for a profile that runs up the outside), so a densely
    sampled profile gives the exact surface normals; at a pole they are along the axis."""
    rz = np.asarray(profile, np.float64)
    pole = rz[:, 0] == 0.0
    if np.any(rz[:, 0] < 0) or np.any(pole[1:-1]):
        raise ValueError("a lathe profile needs radii > 0 (0 only at its ends)")
    tangent = np.gradient(rz, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    n_r = np.where(pole, 0.0, tangent[:, 1])
    n_z = np.where(pole, np.sign(-tangent[:, 0]), -tangent[:, 0])
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    cos, sin = np.cos(phi)[None, :], np.sin(phi)[None, :]
    v = np.stack([rz[:, :1] * cos, rz[:, :1] * sin, np.broadcast_to(rz[:, 1:], cos.shape * np.array([len(rz), 1]))], -1)
    n = np.stack([n_r[:, None] * cos, n_r[:, None] * sin, np.broadcast_to(n_z[:, None], v.shape[:2])], -1)
    # A pole ring's copies become its first vertex; the triangles that lose a corner go.
    index = np.arange(v.shape[0] * segments).reshape(-1, segments)
    index[pole] = index[pole][:, :1]
    tris = index.ravel()[_grid_triangles(len(rz), segments, wrap_cols=True)]
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 2] != tris[:, 0])]
    used, tris = np.unique(tris, return_inverse=True)
    return Mesh(v.reshape(-1, 3)[used] + np.asarray(centre, float), tris.reshape(-1, 3), n.reshape(-1, 3)[used], name)


def shell_profile(outer, thickness: float, lip: int = 16) -> np.ndarray:
    """The closed profile of a thin shell, for ``lathe``: the open (radius, height) curve
    ``outer`` (a dense polyline starting on the axis and running up the outside), a semicircular
    lip of diameter ``thickness`` (``lip`` points) at its far end, and ``outer`` offset inward by
    ``thickness`` back to the axis. A bowl or a vase with a rounded rim."""
    c = np.asarray(outer, np.float64)
    tangent = np.gradient(c, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)  # outward, as lathe turns it
    inner = c - thickness * normal
    inner[c[:, 0] == 0.0, 0] = 0.0  # a point on the axis stays on it
    a = np.linspace(0, np.pi, lip + 2)[1:-1, None]
    rim = c[-1] - 0.5 * thickness * normal[-1] + 0.5 * thickness * (np.cos(a) * normal[-1] + np.sin(a) * tangent[-1])
    return np.concatenate([c, rim, inner[::-1]])


def bspline(control, samples: int) -> np.ndarray:
    """A smooth curve from ``control`` points (n, d): the uniform cubic B-spline with its end
    points tripled, so it starts and ends on them heading along the first and last legs;
    ``samples`` points evenly spaced along its length."""
    P = np.asarray(control, np.float64)
    P = np.concatenate([P[:1], P[:1], P, P[-1:], P[-1:]])
    u = np.linspace(0, 1, 64, endpoint=False)[:, None]
    basis = np.concatenate([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3], 1) / 6
    k = np.arange(len(P) - 3)[:, None] + np.arange(4)[None, :]  # each span's 4 control points
    dense = np.concatenate([np.einsum("uj,sjd->sud", basis, P[k]).reshape(-1, P.shape[1]), P[-1:]])
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    s = np.linspace(0, along[-1], samples)
    return np.stack([np.interp(s, along, dense[:, d]) for d in range(P.shape[1])], axis=1)


def wavy_sheet(half: float = 2.0, amplitude: float = 0.3, frequency: float = 1.5, cells: int = 160,
               centre=(0.0, 0.0, 0.0), name: str = "sheet") -> Mesh:
    """The sheet z = a sin(f x) sin(f y) over |x|, |y| <= ``half``: bumps, hollows and saddles."""
    g = np.linspace(-half, half, cells + 1)
    X, Y = np.meshgrid(g, g, indexing="ij")
    Z = amplitude * np.sin(frequency * X) * np.sin(frequency * Y)
    dx = amplitude * frequency * np.cos(frequency * X) * np.sin(frequency * Y)
    dy = amplitude * frequency * np.sin(frequency * X) * np.cos(frequency * Y)
    n = np.stack([-dx, -dy, np.ones_like(dx)], -1)
    v = np.stack([X, Y, Z], -1).reshape(-1, 3) + np.asarray(centre, float)
    # Reversed: wound counterclockwise seen from +z, the side its normals face.
    return Mesh(v, _grid_triangles(cells + 1, cells + 1)[:, ::-1], n.reshape(-1, 3), name)


def torus_knot(p: int = 2, q: int = 3, radius: float = 1.0, tube: float = 0.25, samples: int = 512, sides: int = 32,
               centre=(0.0, 0.0, 0.0), name: str = "knot") -> Mesh:
    """A closed tube of radius ``tube`` around the (p, q) torus knot on a torus of major radius
    ``radius`` (minor radius radius / 2). The tube's frame is transported along the curve
    without twist (and the residual twist spread evenly), so the tube closes smoothly; normals
    are exact: from the curve to the surface point."""
    t = np.linspace(0, 2 * np.pi, samples, endpoint=False)
    r = radius * (1 + 0.5 * np.cos(q * t))
    curve = np.stack([r * np.cos(p * t), r * np.sin(p * t), 0.5 * radius * np.sin(q * t)], -1)
    tangent = np.roll(curve, -1, axis=0) - np.roll(curve, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    frame = np.empty_like(curve)
    helper = np.cross(tangent[0], [0.0, 0.0, 1.0])
    frame[0] = helper / np.linalg.norm(helper)
    for k in range(1, samples):  # parallel transport: remove the part along the new tangent
        f = frame[k - 1] - (frame[k - 1] @ tangent[k]) * tangent[k]
        frame[k] = f / np.linalg.norm(f)
    end = frame[-1] - (frame[-1] @ tangent[0]) * tangent[0]
    twist = np.arctan2(np.cross(end, frame[0]) @ tangent[0], end @ frame[0])
    angle = twist * np.arange(samples) / samples
    binormal = np.cross(tangent, frame)
    frame, binormal = (np.cos(angle)[:, None] * frame + np.sin(angle)[:, None] * binormal,
                       np.cos(angle)[:, None] * binormal - np.sin(angle)[:, None] * frame)
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    n = np.cos(a)[None, :, None] * frame[:, None, :] + np.sin(a)[None, :, None] * binormal[:, None, :]
    v = curve[:, None, :] + tube * n
    tris = _grid_triangles(samples, sides, wrap_cols=True, wrap_rows=True)
    return Mesh(v.reshape(-1, 3) + np.asarray(centre, float), tris, n.reshape(-1, 3), name)
