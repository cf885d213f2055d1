"""Exact reflections computed independently of the engine, and pixel-error measurement."""

from __future__ import annotations

import numpy as np


def sphere_reflection(centre, radius, eye, points, iterations: int = 80) -> tuple[np.ndarray, np.ndarray]:
    """The point on a sphere mirror where ``eye`` sees each of ``points`` (all outside), and
    whether the point is seen at all.

    The reflection point lies in the plane of centre, eye and point; on the great circle
    A(theta) = c + r (cos theta e1 + sin theta e2) the mirror law says the unit vectors to the
    eye and to the point make equal angles with the normal, i.e. their sum has no tangential
    part. Both eye and point must be above the tangent plane at A, which bounds theta to
    [theta_P - acos(r/|P|), acos(r/|E|)] (empty: the sphere hides the point from itself);
    there the function changes sign once: bisection.
    """
    c = np.asarray(centre, np.float64)
    E = np.asarray(eye, np.float64) - c
    P = np.asarray(points, np.float64) - c
    e1 = E / np.linalg.norm(E)
    perp = P - (P @ e1)[:, None] * e1
    norm = np.linalg.norm(perp, axis=1, keepdims=True)
    fallback = np.cross(e1, [0.0, 0.0, 1.0] if abs(e1[2]) < 0.9 else [1.0, 0.0, 0.0])
    e2 = np.where(norm > 1e-12, perp / np.maximum(norm, 1e-300), fallback / np.linalg.norm(fallback))
    theta_p = np.arctan2(np.einsum("nd,nd->n", P, e2), P @ e1)

    def g(theta):
        n = np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2
        tangent = -np.sin(theta)[:, None] * e1 + np.cos(theta)[:, None] * e2
        A = radius * n
        ue = E - A
        up = P - A
        ue /= np.linalg.norm(ue, axis=1, keepdims=True)
        up /= np.linalg.norm(up, axis=1, keepdims=True)
        return np.einsum("nd,nd->n", ue + up, tangent)

    a = np.maximum(theta_p - np.arccos(radius / np.linalg.norm(P, axis=1)), 0.0)
    b = np.minimum(theta_p, np.arccos(radius / np.linalg.norm(E)))
    seen = a < b
    b = np.where(seen, b, a)
    ga = g(a)
    for _ in range(iterations):
        m = (a + b) / 2
        gm = g(m)
        left = np.sign(gm) == np.sign(ga)
        a = np.where(left, m, a)
        ga = np.where(left, gm, ga)
        b = np.where(left, b, m)
    theta = (a + b) / 2
    return c + radius * (np.cos(theta)[:, None] * e1 + np.sin(theta)[:, None] * e2), seen


def plane_reflection(origin, normal, eye, points) -> np.ndarray:
    """Where the eye sees points in a planar mirror: the line to the mirror image meets the plane."""
    n = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    o = np.asarray(origin, np.float64)
    E = np.asarray(eye, np.float64)
    P = np.asarray(points, np.float64)
    image = P - 2 * ((P - o) @ n)[:, None] * n
    d = image - E
    t = ((o - E) @ n) / (d @ n)
    return E + t[:, None] * d


class PixelCamera:
    """A pinhole camera (default 1920x1080, 40 degrees vertical) looking from eye at target."""

    def __init__(self, eye, target, width: int = 1920, height: int = 1080, vfov_deg: float = 40.0):
        self.eye = np.asarray(eye, np.float64)
        f = np.asarray(target, np.float64) - self.eye
        self.forward = f / np.linalg.norm(f)
        helper = np.array([0.0, 0.0, 1.0]) if abs(self.forward[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
        r = np.cross(self.forward, helper)
        self.right = r / np.linalg.norm(r)
        self.up = np.cross(self.right, self.forward)
        self.width, self.height = width, height
        self.focal = (height / 2) / np.tan(np.radians(vfov_deg) / 2)

    def pixels(self, points) -> np.ndarray:
        d = np.asarray(points, np.float64) - self.eye
        z = d @ self.forward
        return np.stack([d @ self.right / z * self.focal + self.width / 2,
                         -(d @ self.up) / z * self.focal + self.height / 2], axis=1)

    def error(self, estimated, exact) -> np.ndarray:
        """Distance in pixels between where two sets of world points appear."""
        return np.linalg.norm(self.pixels(estimated) - self.pixels(exact), axis=1)


def environment_map_reflection(centre, radius, eye, points) -> tuple[np.ndarray, np.ndarray]:
    """Where an environment map (a sphere probe at the mirror's centre) shows each point: it
    treats the point as infinitely far in the direction it has from the probe."""
    c = np.asarray(centre, np.float64)
    u = np.asarray(points, np.float64) - c
    far = c + u / np.linalg.norm(u, axis=1, keepdims=True) * 1e6 * radius
    return sphere_reflection(c, radius, eye, far)


def ray_sphere(origins, directions, centre, radius) -> np.ndarray:
    """Nearest positive hit distance of rays with a sphere (inf on a miss); directions unit."""
    oc = origins - np.asarray(centre, np.float64)
    b = np.einsum("nd,nd->n", oc, directions)
    c = np.einsum("nd,nd->n", oc, oc) - radius * radius
    disc = b * b - c
    root = np.sqrt(np.maximum(disc, 0.0))
    t = np.where(-b - root > 1e-9, -b - root, -b + root)
    return np.where((disc >= 0) & (t > 1e-9), t, np.inf)


def trace_reflection(origins, directions, mirror, balls) -> np.ndarray:
    """Ray-trace an analytic mirror and coloured balls: per ray, the index of the ball seen in
    the mirror (-1: none, -2: the ray misses the mirror). ``mirror`` is ("sphere", centre,
    radius) or ("rect", centre, normal, u_half_axis, v_half_axis); ``balls`` are (centre, radius)."""
    o = np.asarray(origins, np.float64)
    d = np.asarray(directions, np.float64)
    if mirror[0] == "sphere":
        _, c, r = mirror
        t = ray_sphere(o, d, c, r)
        hit = np.isfinite(t)
        p = o + np.where(hit, t, 0)[:, None] * d
        n = (p - c) / r
    else:
        _, c, n0, u, v = (np.asarray(x, np.float64) if i else x for i, x in enumerate(mirror))
        n = np.broadcast_to(n0 / np.linalg.norm(n0), d.shape)
        denom = d @ n[0]
        t = ((c - o) @ n[0]) / np.where(np.abs(denom) > 1e-12, denom, np.nan)
        p = o + np.nan_to_num(t)[:, None] * d
        q = p - c
        hit = (t > 0) & (np.abs(q @ u) <= u @ u) & (np.abs(q @ v) <= v @ v)
    r_dir = d - 2 * np.einsum("nd,nd->n", d, n)[:, None] * n
    best = np.full(len(o), np.inf)
    label = np.where(hit, -1, -2)
    for k, (bc, br) in enumerate(balls):
        tb = ray_sphere(p + 1e-9 * r_dir, r_dir, bc, br)
        closer = hit & (tb < best)
        best = np.where(closer, tb, best)
        label = np.where(closer, k, label)
    return label
