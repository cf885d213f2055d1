"""The GLSL functions against their numpy counterparts, one by one, on shared test vectors (the
harness: gpu_parity.py): ray-map coordinates, patch evaluation with the map's border, Newton
from a fixed start (1, 2 and 3 bounces), Newton at an eye off the location, the eye derivative (1 to 4 bounces), the corner blend,
the straddle test and the texel records. Each check also fails when one side alone changes a
constant or a formula: the perturbation tests show the harness notices."""

import shutil

import numpy as np
import pytest

from blender_support import bpy_ready

# Share of test vectors on which the two sides must agree (float32 round-off may tip a vector
# sitting on a threshold), and under which a perturbed side must fall.
AGREE = 0.995


@pytest.fixture(scope="module")
def harness():
    bpy_ready()
    from addon.blender.gpu.context import ensure_gpu

    ensure_gpu()
    import gpu_parity

    return gpu_parity


@pytest.fixture(scope="module")
def locations(tmp_path_factory):
    """One sampling location's projector of a sphere (1 bounce), and of a wall facing a sphere
    (up to 3 bounces: wall, sphere, wall; curved in the middle)."""
    from addon.core import BuildSettings, Grid, build_cache
    from addon.core.primitives import uv_sphere
    from validation.scenes import wall_mirror

    folder = tmp_path_factory.mktemp("parity")
    sphere = build_cache([uv_sphere((0, 0, 0), 1.0, 96, 48)], [], Grid([5, 0.2, 0.4], [5, 0.2, 0.4], (1, 1, 1)),
                         BuildSettings(ray_map=64), folder / "sphere.reflmorph",
                         box=(np.array([-6.0, -6, -3]), np.array([6.0, 6, 3])))
    pair = build_cache([wall_mirror(0.0, 3.0), uv_sphere((3.0, 0, 0), 1.0, 96, 48, name="ball")], [],
                       Grid([6.5, 0.6, 0.3], [6.5, 0.6, 0.3], (1, 1, 1)), BuildSettings(ray_map=128, bounces=3),
                       folder / "pair.reflmorph", box=(np.array([-1.0, -5, -5]), np.array([9.0, 5, 5])))
    yield {"sphere": sphere.location(0), "pair": pair.location(0)}
    shutil.rmtree(folder, ignore_errors=True)


def _maps(table, layers):
    from addon.blender.gpu.textures import array_texture
    from addon.core.gpu_data import ray_segments

    return array_texture(np.concatenate([ray_segments(table, l) for l in layers]))


# -- ray-map coordinates ---------------------------------------------------------------------

def _map_coords(harness, constants=None):
    from addon.core.gpu_layout import MAP_CAMERA
    from addon.core.raymap import RayMapCamera

    kernel = harness.Kernel(
        ("ray_map",), {"origin": "vec3", "forward": "vec3", "right": "vec3", "up": "vec3", "window": "vec4",
                       "size": "float", "point": "vec3"}, {"pixel": "vec2", "front": "float"}, """
  MapCamera cam;
  cam.origin = vec4(a.origin, 0.0);
  cam.forward = vec4(a.forward, 0.0);
  cam.right = vec4(a.right, 0.0);
  cam.up = vec4(a.up, 0.0);
  cam.window = a.window;
  bool front;
  r.pixel = map_coords(cam, a.size, a.point, front);
  r.front = front ? 1.0 : 0.0;""", structs=(MAP_CAMERA,), constants=constants)
    rng = np.random.default_rng(1)
    args, pixel, front = {k: [] for k in kernel.args.offsets}, [], []
    for _ in range(16):
        origin = rng.normal(size=3) * 4
        towards = rng.normal(size=3)
        cloud = rng.normal(size=(40, 3)) * rng.uniform(0.3, 2.0) + origin + towards / np.linalg.norm(towards) * 8
        cam = RayMapCamera.fit(origin, cloud, int(rng.choice([64, 256])))
        points = np.concatenate([cloud + rng.normal(size=cloud.shape) * 0.3, origin - (cloud - origin)])  # some behind
        ci, cj, ahead = cam.project(points)
        for k in ("origin", "forward", "right", "up", "window"):
            args[k].append(np.repeat(getattr(cam, k)[None], len(points), axis=0))
        args["size"].append(np.full(len(points), cam.size))
        args["point"].append(points)
        pixel.append(np.stack([ci, cj], axis=1))
        front.append(ahead)
    got = kernel.run(**{k: np.concatenate(v) for k, v in args.items()})
    pixel, front = np.concatenate(pixel), np.concatenate(front)
    same = (got["front"] == 1.0) == front
    same[front] &= harness.close(got["pixel"][front], pixel[front], scale=256.0, rtol=1e-5)
    return same.mean()


def test_map_coords(harness):
    assert _map_coords(harness) == 1.0


def test_harness_sees_a_changed_define(harness):
    """The in-front test's constant changed on the GPU side only (points far behind count as in
    front): the parity check fails."""
    assert _map_coords(harness, {"IN_FRONT": "(-1.0e6)"}) < AGREE


# -- patch evaluation --------------------------------------------------------------------------

def _patches(harness, locations, constants=None):
    from addon.core import projection

    kernel = harness.Kernel(
        ("patch",), {"pixel": "vec2"}, {"S": "vec3", "Su": "vec3", "Sv": "vec3", "R": "vec3", "Ru": "vec3", "Rv": "vec3",
                                        "before": "float", "len": "float", "ok": "float"}, """
  Patch p = patch_at(0, a.pixel);
  r.S = p.S; r.Su = p.Su; r.Sv = p.Sv; r.R = p.R; r.Ru = p.Ru; r.Rv = p.Rv;
  r.before = p.before; r.len = p.len;
  r.ok = p.ok ? 1.0 : 0.0;""", records=_records("RAY_SEGMENT"), maps=True, constants=constants)
    rng = np.random.default_rng(2)
    shares = []
    for projector in locations.values():
        table = projector.patches
        w = table.size
        edge = projection.EDGE_TOLERANCE
        for l in range(len(projector.layers)):
            pixel = rng.uniform(-0.6, w - 0.4, size=(20_000, 2)).astype(np.float32)
            # On the map's border, inside and outside its tolerance, next to valid cells.
            border = np.array([-0.5 * edge, -2 * edge, w - 1 + 0.5 * edge, w - 1 + 2 * edge], np.float32)
            rows = np.nonzero(table.valid.reshape(-1, w - 1, w - 1)[l].any(axis=1))[0]
            if len(rows):
                across = rng.choice(rows, 400).astype(np.float32) + 0.5
                pixel = np.concatenate([pixel, np.stack([across, np.repeat(border, 100)], 1),
                                        np.stack([np.repeat(border, 100), across], 1)])
            got = kernel.run(_maps(table, [l]), pixel=pixel)
            ref = projection.patch_point(table, l, pixel[:, 0], pixel[:, 1])
            same = (got["ok"] == 1.0) == ref.ok
            for name, scale in (("S", 10.0), ("Su", 1.0), ("Sv", 1.0), ("R", 10.0), ("Ru", 1.0), ("Rv", 1.0)):
                same[ref.ok] &= harness.close(got[name][ref.ok], getattr(ref, name).T[ref.ok], scale, 1e-5)
            for name, attr in (("before", "before"), ("len", "length")):
                same[ref.ok] &= harness.close(got[name][ref.ok], getattr(ref, attr)[ref.ok], 10.0, 1e-5)
            shares.append(same.mean())
    return min(shares)


def _records(*names):
    from addon.core import gpu_layout

    return tuple(getattr(gpu_layout, n) for n in names)


def test_patch_evaluation_and_the_map_border(harness, locations):
    assert _patches(harness, locations) == 1.0


def test_harness_sees_another_border_on_the_gpu(harness, locations):
    """The GPU checks the map's border without numpy's tolerance: the parity check fails."""
    assert _patches(harness, locations, {"EDGE_TOLERANCE": "0.0"}) < 1.0


# -- Newton from a fixed start, and its eye derivative -----------------------------------------

def _newton(harness, locations, bounces, constants=None):
    from addon.core import morph, projection

    kernel = harness.Kernel(
        ("patch", "linear", "eye_derivative", "newton"), {"point": "vec3", "start": "vec2", "eye": "vec3", "bounces": "float"},
        {"ok": "float", "pixel": "vec2", "A": "vec3", "after": "float", "J": "mat3", "grad": "vec3", "image": "float"}, """
  Corner c = newton(0, int(a.bounces), a.point, a.start, a.eye);
  r.ok = c.ok ? 1.0 : 0.0;
  r.image = float(c.image);
  r.pixel = c.pixel; r.A = c.A; r.after = c.after; r.J = c.J; r.grad = c.grad;""",
        records=_records("RAY_SEGMENT"), maps=True, constants=constants)
    rng = np.random.default_rng(3)
    shares = []
    for projector in locations.values():
        table, layers, eye = projector.patches, projector.layers, projector.rays.eye
        for l, layer in enumerate(layers):
            if len(layer) != bounces:
                continue
            chain = [layers.index(layer[:j]) for j in range(1, len(layer) + 1)]
            n1 = table.size - 1
            cells = np.nonzero(table.valid[l * n1 * n1:(l + 1) * n1 * n1])[0]
            if len(cells) < 100:
                continue  # a sliver (the ball seen in itself at a grazing ray)
            cells = rng.choice(cells, 3000)
            at = np.stack([cells // n1, cells % n1], 1) + rng.uniform(0.1, 0.9, (len(cells), 2))
            p = projection.patch_point(table, l, at[:, 0], at[:, 1])
            point = (p.S + rng.uniform(0.1, 0.9, len(cells)) * p.length / np.linalg.norm(p.R, axis=0) * p.R).T
            # Starts a little off and, on first-bounce layers, some far enough for the trust region
            # to clamp the steps (from far off, on a thin strip of a multi-bounce layer, float32
            # round-off may lead the two to different solutions).
            far = np.where(rng.random((len(at), 1)) < 0.2, 12.0 if bounces == 1 else 0.5, 0.5)
            start = (at + rng.normal(size=at.shape) * far).astype(np.float32)
            got = kernel.run(_maps(table, chain), point=point, start=start, eye=np.repeat(eye[None], len(at), 0),
                             bounces=np.full(len(at), float(bounces)))
            ref = projection.newton(table, chain, point, start, eye)
            ok = ref.valid
            same = (got["ok"] == 1.0) == ok
            same[ok] &= got["image"][ok] == ref.image[ok]
            after = ref.depth - np.linalg.norm(ref.reflection_point - eye, axis=1)
            for name, values, scale, rtol in (("pixel", ref.pixel, 1.0, 2e-3), ("A", ref.reflection_point, 1.0, 1e-4),
                                              ("after", after, 1.0, 1e-4), ("J", ref.jacobian, 1e-3, 2e-3),
                                              ("grad", ref.path_gradient, 1e-3, 2e-3)):
                same[ok] &= harness.close(got[name][ok], values[ok], scale, rtol)
            assert ok.mean() > 0.25  # the vectors are mostly solvable (multi-bounce layers are thin strips)
            shares.append(same.mean())
    assert shares, f"no {bounces}-bounce layer in the test scenes"
    return min(shares)


@pytest.mark.parametrize("bounces", [1, 2, 3])
def test_newton_from_a_fixed_start(harness, locations, bounces):
    assert _newton(harness, locations, bounces) >= AGREE


def test_harness_sees_a_changed_numpy_constant(harness, locations, monkeypatch):
    """Newton's trust region changed in numpy only: from the far starts the two sides part."""
    from addon.blender.gpu import sources
    from addon.core import projection

    constants = sources.shared_constants()  # the GPU keeps the original
    monkeypatch.setattr(projection, "TRUST_PIXELS", 1.0)
    assert _newton(harness, locations, 1, constants) < AGREE


def _eye_vectors(locations, rng, off: float = 0.0):
    """Test vectors at the eye: points on the rays the sphere's map reflects for an eye a cell
    away from its location, at a random distance, pushed sideways by up to ``off`` ray spacings,
    and starts a little off their rays' map coordinates. Returns the map's table, its location,
    the eye, the points and the starts."""
    from addon.core import projection

    projector = locations["sphere"]
    table, location = projector.patches, projector.rays.eye
    n1 = table.size - 1
    cells = rng.choice(np.nonzero(table.valid[:n1 * n1])[0], 3000)
    at = np.stack([cells // n1, cells % n1], 1) + rng.uniform(0.1, 0.9, (len(cells), 2))
    eye = location + np.array([0.2, -0.25, 0.15])
    S, Su, Sv, R, Ru, Rv = projection._patch(table.hot, *projection._cell(table, 0, at[:, 0].astype(np.float32),
                                                                          at[:, 1].astype(np.float32)))
    R_eye = projection.seen_from(S, Su, Sv, R, Ru, Rv, location.astype(np.float32), eye.astype(np.float32))[3]
    point = (S + rng.uniform(0.5, 4.0, len(cells)) * R_eye).T.astype(np.float64)
    if off > 0:
        side = np.cross(R_eye.T, rng.normal(size=(len(cells), 3)))
        spacing = np.sqrt(projection.dot(Su, Su))
        point += side * (rng.uniform(0.0, off, len(cells)) * spacing / np.linalg.norm(side, axis=1))[:, None]
    start = (at + rng.normal(size=at.shape) * 0.5).astype(np.float32)
    return table, location, eye, point, start


def _newton_at_eye(harness, locations, constants=None):
    """projection.newton_at_eye against glsl newton_at_eye: points reflected for an eye a cell
    away from the location the maps were traced from, solved from a start a little off."""
    from addon.core import projection

    kernel = harness.Kernel(
        ("patch", "linear", "eye_derivative", "newton"),
        {"point": "vec3", "start": "vec2", "location": "vec3", "eye": "vec3"},
        {"ok": "float", "A": "vec3", "after": "float", "image": "float"}, """
  vec3 A;
  float after;
  int image;
  r.ok = newton_at_eye(0, a.point, a.start, a.location, a.eye, A, after, image) ? 1.0 : 0.0;
  r.A = A; r.after = after; r.image = float(image);""",
        records=_records("RAY_SEGMENT"), maps=True, constants=constants)
    table, location, eye, point, start = _eye_vectors(locations, np.random.default_rng(5))
    got = kernel.run(_maps(table, [0]), point=point, start=start, location=np.repeat(location[None], len(point), 0),
                     eye=np.repeat(eye[None], len(point), 0))
    ok, A, after, image = projection.newton_at_eye(table, 0, point, start, location, eye)
    same = (got["ok"] == 1.0) == ok
    same[ok] &= got["image"][ok] == image[ok]
    for values, name in ((A, "A"), (after, "after")):
        same[ok] &= harness.close(got[name][ok], values[ok], 1.0, 1e-4)
    return same.mean(), ok.mean()


def test_newton_at_the_eye(harness, locations):
    share, solved = _newton_at_eye(harness, locations)
    assert share >= AGREE and solved > 0.8


def test_harness_sees_a_changed_step_at_the_eye(harness, locations, monkeypatch):
    """The eye's Newton with a trust region too small to reach the answer, in numpy only."""
    from addon.blender.gpu import sources
    from addon.core import projection

    constants = sources.shared_constants()
    monkeypatch.setattr(projection, "TRUST_PIXELS", 0.02)
    assert _newton_at_eye(harness, locations, constants)[0] < AGREE


def _settle_at_eye(harness, locations, constants=None):
    """projection.settle_at_eye against glsl settle_at_eye: points pushed off the rays the sphere
    reflects for an eye a cell away by up to three ray spacings, settled from a start a little
    off. On a convex mirror most of them have an image, which the damped step converges to; near
    its rim, where the eye grazes it, they are not settled."""
    from addon.core import projection

    kernel = harness.Kernel(
        ("patch", "linear", "eye_derivative", "newton"),
        {"point": "vec3", "start": "vec2", "location": "vec3", "eye": "vec3"},
        {"ok": "float", "A": "vec3", "after": "float", "X": "vec3"}, """
  vec3 A, X;
  float after;
  r.ok = settle_at_eye(0, a.point, a.start, a.location, a.eye, 0, A, after, X) ? 1.0 : 0.0;
  r.A = A; r.after = after; r.X = X;""",
        records=_records("RAY_SEGMENT"), maps=True, constants=constants)
    table, location, eye, point, start = _eye_vectors(locations, np.random.default_rng(6), 3.0)
    got = kernel.run(_maps(table, [0]), point=point, start=start, location=np.repeat(location[None], len(point), 0),
                     eye=np.repeat(eye[None], len(point), 0))
    ok, A, after, X = projection.settle_at_eye(table, 0, point, start, location, eye, 0)
    same = (got["ok"] == 1.0) == ok
    for values, name in ((A, "A"), (after, "after"), (X, "X")):
        same[ok] &= harness.close(got[name][ok], values[ok], 1.0, 1e-4)
    return same.mean(), ok.mean()


def test_settle_at_the_eye(harness, locations):
    share, settled = _settle_at_eye(harness, locations)
    assert share >= AGREE and 0.2 < settled < 0.95, (share, settled)


def test_harness_sees_a_changed_damping(harness, locations, monkeypatch):
    """The settling step damped a hundred times more, in numpy only: it falls short."""
    from addon.blender.gpu import sources
    from addon.core import projection

    constants = sources.shared_constants()
    monkeypatch.setattr(projection, "SETTLE_DAMPING", 1.0)
    assert _settle_at_eye(harness, locations, constants)[0] < AGREE


def _eye_derivatives(harness, bounces, edit=None):
    """projection._eye_derivatives against glsl/eye_derivative.glsl on synthetic paths (any
    patches: the formula, not a scene)."""
    from addon.blender.gpu.textures import array_texture
    from addon.core import projection
    from addon.core.settings import MAX_BOUNCES

    names = ("S", "Su", "Sv", "R", "Ru", "Rv")
    args = {f"{k}{j}": "vec3" for j in range(MAX_BOUNCES) for k in names}
    patches = "\n".join(f"  Patch p{j};\n" + "\n".join(f"  p{j}.{k} = a.{k}{j};" for k in names) for j in range(MAX_BOUNCES))
    folds = "\n".join(f"  if (count > {j}) eye_motion_bounce(motion, p{j});" for j in range(1, MAX_BOUNCES))
    kernel = harness.Kernel(
        ("patch", "linear", "eye_derivative"), {**args, "count": "float", "Ju": "vec3", "Jv": "vec3", "t": "float", "eye": "vec3"},
        {"jac": "mat3", "grad": "vec3"}, f"""
  int count = int(a.count);
{patches}
  EyeMotion motion = eye_motion(p0, a.eye);
{folds}
  mat3 jac;
  vec3 grad;
  eye_derivatives(motion, a.Ju, a.Jv, count == 1 ? a.R0 : count == 2 ? a.R1 : count == 3 ? a.R2 : a.R3, a.t, jac, grad);
  r.jac = jac;
  r.grad = grad;""", records=_records("RAY_SEGMENT"), maps=True, edit=edit)
    rng = np.random.default_rng(4)
    n = 4000

    def unit(x):
        return x / np.linalg.norm(x, axis=1, keepdims=True)

    S = [rng.normal(size=(n, 3)) * 0.5]
    for _ in range(MAX_BOUNCES):
        S.append(S[-1] + unit(rng.normal(size=(n, 3))) * rng.uniform(1, 3, (n, 1)))
    values = {}
    for j in range(MAX_BOUNCES):
        values |= {f"S{j}": S[j], f"R{j}": (S[j + 1] - S[j]) * rng.uniform(0.5, 2, (n, 1))}
        values |= {f"{k}{j}": rng.normal(size=(n, 3)) * 0.02 for k in ("Su", "Sv", "Ru", "Rv")}
    values = {k: v.astype(np.float32) for k, v in values.items()}
    last = bounces - 1
    t = rng.uniform(0.5, 3, n).astype(np.float32)
    Ju = values[f"Su{last}"] + t[:, None] * values[f"Ru{last}"]
    Jv = values[f"Sv{last}"] + t[:, None] * values[f"Rv{last}"]
    eye = np.array([5.0, 0.5, -0.3], np.float32)
    segments = [tuple(np.ascontiguousarray(values[f"{k}{j}"].T) for k in names) for j in range(bounces)]
    with np.errstate(all="ignore"):
        jac, grad = projection._eye_derivatives(segments, Ju.T, Jv.T, segments[-1][3], t, eye)
        exact, _ = projection._eye_derivatives([tuple(x.astype(np.float64) for x in s) for s in segments],
                                               Ju.T.astype(np.float64), Jv.T.astype(np.float64),
                                               segments[-1][3].astype(np.float64), t.astype(np.float64),
                                               eye.astype(np.float64))
    jac, grad, exact = jac.transpose(2, 0, 1), grad.T, exact.transpose(2, 0, 1)
    # Paths whose float32 answer is far from the float64 one are ill-conditioned: judged by neither.
    fair = harness.close(jac, exact, 1e-3, 1e-4)
    assert fair.mean() > 0.9
    got = kernel.run(array_texture(np.zeros((2, 2, 2, 4), np.float32)), **values, count=np.full(n, float(bounces)),
                     Ju=Ju, Jv=Jv, t=t, eye=np.repeat(eye[None], n, 0))
    same = harness.close(got["jac"][fair], jac[fair], 1e-3, 1e-3) & harness.close(got["grad"][fair], grad[fair], 1e-3, 1e-3)
    return same.mean()


@pytest.mark.parametrize("bounces", [1, 2, 3, 4])
def test_eye_derivative(harness, bounces):
    assert _eye_derivatives(harness, bounces) >= AGREE


def test_harness_sees_a_changed_formula(harness):
    """The mirror's curvature left out of the GPU's eye derivative: one bounce still agrees (it
    has none), two and three do not."""
    edit = {"mat3 dN = outerProduct(nu, du) + outerProduct(nv, dv);": "mat3 dN = mat3(0.0);"}
    assert _eye_derivatives(harness, 1, edit) >= AGREE
    assert _eye_derivatives(harness, 2, edit) < AGREE
    assert _eye_derivatives(harness, 3, edit) < AGREE


# -- the corner blend --------------------------------------------------------------------------

def _blend(harness, constants=None):
    from addon.core import morph
    from addon.core.grid import CELL_CORNERS, CORNER_OFFSETS

    per_corner = ("w", "valid", "A", "step", "after", "after_step")
    kinds = dict(zip(per_corner, ("float", "float", "vec3", "vec3", "float", "float")))
    args = {f"{k}{c}": kinds[k] for c in range(CELL_CORNERS) for k in per_corner}
    adds = "\n".join(f"  if (a.valid{c} != 0.0) add_corner(first, second, a.w{c}, a.A{c}, a.step{c}, a.after{c}, "
                     f"a.after_step{c}, a.eye, a.tolerance);" for c in range(CELL_CORNERS))
    kernel = harness.Kernel(
        ("corner_blend",), {**args, "eye": "vec3", "tolerance": "float", "total": "float", "min_share": "float"},
        {"shown": "float", "A": "vec3", "after": "float"}, f"""
  Image first = no_image(), second = no_image();
{adds}
  vec3 A;
  float after;
  r.shown = blended(first, second, a.total, a.min_share, A, after) ? 1.0 : 0.0;
  r.A = A;
  r.after = after;""", constants=constants)
    rng = np.random.default_rng(5)
    shares = []
    for trial in range(6):
        n, C = 5000, CELL_CORNERS
        f = rng.uniform(0, 1, 3)  # the eye's place in its cell: trilinear weights, heaviest first
        weight = np.sort(np.prod(np.where(CORNER_OFFSETS == 1, f, 1 - f), axis=1))[::-1]
        eye = rng.normal(size=3) + [5.0, 0, 0]
        base = rng.normal(size=(n, 3))
        A = base + rng.normal(size=(C, n, 3)) * 1e-3
        # Some corners found another image (and a few a third one), far apart from the eye.
        other = rng.random((C, n)) < 0.25
        A[other] += np.array([0.0, 0.8, 0.0])
        A[rng.random((C, n)) < 0.05] -= np.array([0.0, 0.0, 0.9])
        step = rng.normal(size=(C, n, 3)) * 1e-3
        after = rng.uniform(0.5, 3, (C, n))
        after_step = rng.normal(size=(C, n)) * 1e-2
        valid = rng.random((C, n)) < (0.6 if trial % 2 else 0.97)
        tolerance = 0.01
        shown, A_eye, after_eye = morph.blend_corners(weight, valid, A, step, after, after_step, eye, tolerance,
                                                      weight.sum())
        values = {"eye": np.repeat(eye[None], n, 0), "tolerance": np.full(n, tolerance),
                  "total": np.full(n, weight.sum()), "min_share": np.full(n, morph.MIN_WEIGHT)}
        for c in range(C):
            values |= {f"w{c}": np.full(n, weight[c]), f"valid{c}": valid[c].astype(float), f"A{c}": A[c],
                       f"step{c}": step[c], f"after{c}": after[c], f"after_step{c}": after_step[c]}
        got = kernel.run(**values)
        same = (got["shown"] == 1.0) == shown
        same[shown] &= harness.close(got["A"][shown], A_eye[shown], 1.0, 1e-5)
        same[shown] &= harness.close(got["after"][shown], after_eye[shown], 1.0, 1e-5)
        shares.append(same.mean())
    return min(shares)


def test_corner_blend(harness):
    assert _blend(harness) >= AGREE


def test_harness_sees_a_changed_blend(harness, monkeypatch):
    """numpy's half-step rule changed on its side only (every blend a whole step): they part."""
    from addon.blender.gpu import sources
    from addon.core import morph

    constants = sources.shared_constants()  # the GPU keeps the original
    monkeypatch.setattr(morph, "FULL_WEIGHT", 2.0)
    assert _blend(harness, constants) < AGREE


# -- the straddle test -------------------------------------------------------------------------

def _straddle(harness, constants=None):
    from addon.core.subdivision import STRADDLE_PIXELS, straddling

    kernel = harness.Kernel(("straddle",), {"p0": "vec2", "p1": "vec2", "p2": "vec2", "known": "vec3"}, {"torn": "float"},
                            "  r.torn = straddles(a.p0, a.p1, a.p2, notEqual(a.known, vec3(0.0))) ? 1.0 : 0.0;",
                            constants=constants)
    rng = np.random.default_rng(6)
    n = 20_000
    p = rng.uniform(0, 2.2 * STRADDLE_PIXELS, (n, 3, 2)).astype(np.float32)
    known = rng.random((n, 3)) < 0.8
    pixel = np.where(known[..., None], p, np.nan).reshape(-1, 2)
    ref = straddling(np.arange(3 * n).reshape(n, 3), pixel)
    got = kernel.run(p0=p[:, 0], p1=p[:, 1], p2=p[:, 2], known=known.astype(float))
    return ((got["torn"] == 1.0) == ref).mean()


def test_straddle(harness):
    assert _straddle(harness) == 1.0


def test_harness_sees_a_changed_span(harness):
    assert _straddle(harness, {"STRADDLE_PIXELS": "16.0"}) < AGREE


# -- the texel records -------------------------------------------------------------------------

def test_records_read_in_glsl_as_numpy_packs_them(harness):
    """Every record of core.gpu_layout packed by numpy and unpacked by the GLSL it declares:
    each field dotted with (1, 2, 3, 4) (a matrix: times (1, 2, 3)) on both sides."""
    from addon.core import gpu_layout

    records = [r for r in vars(gpu_layout).values() if isinstance(r, gpu_layout.TexelRecord)]
    assert len(records) >= 6
    probe = {"float": "1.0", "vec2": "vec2(1.0, 2.0)", "vec3": "vec3(1.0, 2.0, 3.0)", "vec4": "vec4(1.0, 2.0, 3.0, 4.0)"}
    rng = np.random.default_rng(7)
    for rec in records:
        kinds = {f.name: f.type for f in rec.fields}
        results = {k: {"mat3": "vec3", "mat3x2": "vec2"}.get(t, "float") for k, t in kinds.items()}
        body = "\n".join(f"  r.{k} = a.{k} * vec3(1.0, 2.0, 3.0);" if t.startswith("mat") else
                         f"  r.{k} = a.{k} * 1.0;" if t == "float" else f"  r.{k} = dot(a.{k}, {probe[t]});"
                         for k, t in kinds.items())
        kernel = harness.Kernel((), kinds, results, body)
        shapes = {"float": (), "vec2": (2,), "vec3": (3,), "vec4": (4,), "mat3": (3, 3), "mat3x2": (2, 3)}
        values = {k: rng.normal(size=(500,) + shapes[t]).astype(np.float32) for k, t in kinds.items()}
        assert kernel.args.offsets == rec.offsets  # the same layout as the record's
        got = kernel.run(**values)
        for k, t in kinds.items():
            v = values[k]
            expected = v @ np.arange(1.0, 4.0) if t.startswith("mat") else v if t == "float" else v @ np.arange(1.0, len(v[0]) + 1)
            assert np.allclose(got[k], expected, atol=1e-5), (rec.name, k)
