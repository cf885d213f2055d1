"""Live-path figures (Blender headless, llvmpipe here): frame time of the CPU and GPU paths for
static and moving geometry, cell change and cache load costs, the GPU morph rate against
numpy's, and Embree tracing the same frame's reflections directly."""

from __future__ import annotations

import contextlib
import sys
import tempfile
import time
import threading
from pathlib import Path

import numpy as np

from .table import header, row

ROOT = Path(__file__).resolve().parents[1]
FRAME = (1920, 1080)


def _scene(bpy, folder: Path, n: int, dynamic: bool):
    """A sphere mirror over an n x n vertex floor (2 (n-1)^2 triangles), camera 5 away."""
    sys.path.insert(0, str(ROOT / "tests"))
    from blender_support import add_camera, add_sphere, add_volume, bpy_ready

    bpy = bpy_ready()
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 96, 48)
    mirror.reflmorph.reflector = True
    g = np.linspace(-5, 5, n)
    X, Y = np.meshgrid(g, g)
    Z = -1.05 + 0.05 * np.sin(X * 1.3) * np.cos(Y * 0.7)
    verts = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    quads = np.column_stack([a, a + 1, a + n + 1, a + n])
    me = bpy.data.meshes.new("Floor")
    me.vertices.add(len(verts))
    me.vertices.foreach_set("co", verts.ravel().astype(np.float32))
    me.loops.add(quads.size)
    me.loops.foreach_set("vertex_index", quads.ravel().astype(np.int32))
    me.polygons.add(len(quads))
    me.polygons.foreach_set("loop_start", (np.arange(len(quads)) * 4).astype(np.int32))
    me.update()
    floor = bpy.data.objects.new("Floor", me)
    bpy.context.scene.collection.objects.link(floor)
    floor.reflmorph.dynamic = dynamic
    add_camera(bpy, (5.0, 0.0, 0.4), (0, 0, 0))
    vol = add_volume(bpy, (5.0, 0.0, 0.4), 0.25, (3, 2, 2))
    vol.scale = (0.5, 0.25, 0.25)
    bpy.ops.wm.save_as_mainfile(filepath=str(folder / "bench.blend"))
    return bpy


class _Frame:
    """Draws a ReflectionView into a 1080p offscreen; sync reads one pixel back."""

    def __init__(self, bpy, view):
        import gpu

        from addon.blender.render import camera_matrices

        self.gpu, self.view = gpu, view
        scene = bpy.context.scene
        self.view_proj, self.eye = camera_matrices(scene, scene.camera, *FRAME, bpy.context.evaluated_depsgraph_get())
        self.objects = scene.objects
        self.offscreen = gpu.types.GPUOffScreen(*FRAME, format="RGBA32F")
        self._pixel = np.zeros(4, np.float32)

    def __call__(self, eye, viewport=None, wait=True):
        """(CPU seconds to submit, total seconds with the GPU done); ``wait=False``: as the
        viewport draws (a cell not ready is not waited for)."""
        t = time.perf_counter()
        with self.offscreen.bind():
            self.view.draw(self.view_proj, FRAME, np.asarray(eye), self.objects, viewport=viewport, wait=wait)
            submitted = time.perf_counter()
            fb = self.gpu.state.active_framebuffer_get()
            fb.read_color(0, 0, 1, 1, 4, 0, "FLOAT", data=self.gpu.types.Buffer("FLOAT", 4, self._pixel))
        return submitted - t, time.perf_counter() - t


class _PeakMemory:
    """The most resident memory (Linux /proc) above the start, sampled every 5 ms."""

    def __enter__(self):
        self._start = self._peak = _resident()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self):
        while not self._done.wait(0.005):
            self._peak = max(self._peak, _resident())

    def __exit__(self, *exc):
        self._done.set()
        self._thread.join()
        self.above = max(self._peak, _resident()) - self._start


def _resident() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


@contextlib.contextmanager
def _dispatch_skipped(gpu):
    """llvmpipe runs a compute dispatch on the calling CPU thread; a real GPU queues it. Skipping
    it leaves what the CPU does per frame on a real GPU: uniforms and the dispatch call."""
    dispatch = gpu.compute.dispatch
    gpu.compute.dispatch = lambda *args: None
    try:
        yield
    finally:
        gpu.compute.dispatch = dispatch


def _frames(frame, eyes):
    out = [frame(e) for e in eyes]
    return np.median([o[0] for o in out]), np.median([o[1] for o in out])


POLL_S = 0.02  # a viewport redrawn at 50 Hz while it waits for its cell


def _settling(view, objects, eye, gpu) -> tuple[float, float]:
    """A viewport (no waiting) redrawn every POLL_S at ``eye`` until it draws the eye's cell
    whole: its longest frame's own work (no drawing, no dispatch: a real GPU's CPU cost) and
    the seconds until then."""
    path = view.viewport("settling")
    longest, t = 0.0, time.perf_counter()
    with _dispatch_skipped(gpu):
        while not path.settled(eye):
            longest = max(longest, _timed(lambda: view.items(eye, objects, "settling", wait=False)))
            time.sleep(POLL_S)
    return longest, time.perf_counter() - t


def _one_size(n: int, dynamic: bool, folder: Path):
    import bpy

    from addon.blender import scene as scn
    from addon.blender.view import ReflectionView
    from addon.core import load_cache

    bpy = _scene(bpy, folder, n, dynamic)
    t = time.perf_counter()
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    build = time.perf_counter() - t
    t = time.perf_counter()
    cache = load_cache(scn.cache_path())
    for i in range(cache.grid.count):
        cache.location(i)
    load = (time.perf_counter() - t) / cache.grid.count
    eyes = [np.array([4.7 + 0.02 * k, 0.0, 0.4]) for k in range(5)]  # dollying through one cell towards the next
    other = np.array([5.3, 0.0, 0.4])  # the neighbouring cell
    out = {"load": load, "build": build}
    # Cold: nothing kept beside the cache yet (the refinement made and kept); every view after
    # this one is warm. Peak memory: the process's resident size above what it held before.
    with _PeakMemory() as peak:
        t = time.perf_counter()
        view = ReflectionView(bpy.context, cache, path="CPU")
        out["cold"] = time.perf_counter() - t
    out["peak"] = peak.above
    out["culled"] = view.culled_share
    view.close()
    for path in ("CPU", "GPU"):
        t = time.perf_counter()
        view = ReflectionView(bpy.context, cache, path=path)
        setup = time.perf_counter() - t
        frame = _Frame(bpy, view)
        first = frame(eyes[0])[1]
        frame(eyes[1])  # moving: what lies ahead is prepared in the background
        cache.wait_background()
        cpu, total = _frames(frame, eyes[1:])
        # Our own per-frame work, without drawing: uniforms (and, GPU path, the dispatch).
        own = np.median([_timed(lambda: view.items(e, frame.objects)) for e in eyes[1:]])
        with _dispatch_skipped(frame.gpu):
            uniforms = np.median([_timed(lambda: view.items(e, frame.objects)) for e in eyes[1:]])
        change = frame(other)[1]
        # Two viewports, eyes in neighbouring cells, both redrawn: each keeping its own cell, and
        # (as before each viewport had its own) one state for both, which re-prepares a cell per draw.
        pairs = {key: np.median([frame(eyes[1], key[0])[1] + frame(other, key[1])[1] for _ in range(3)])
                 for key in (("left", "right"), ("both", "both"))}
        # A viewport (no waiting) jumping into a cell not prepared: the cell it drew stands in.
        jump = ReflectionView(bpy.context, cache, path=path)
        jumped = _Frame(bpy, jump)
        viewport_first = jumped(eyes[0], "viewport", wait=False)[1]
        cache.wait_background()
        jumped(eyes[0], "viewport", wait=False)
        cold_cell = jumped(other, "viewport", wait=False)[1]
        cache.wait_background()
        jump.close()
        # A viewport (no waiting) turned on, then crossing into the cell its eye approached.
        settling = ReflectionView(bpy.context, cache, path=path)
        first_frame, first_whole = _settling(settling, frame.objects, eyes[0], frame.gpu)
        for e in eyes[1:]:
            settling.items(e, frame.objects, "settling", wait=False)
        cache.wait_background()
        crossing_frame, crossing_whole = _settling(settling, frame.objects, other, frame.gpu)
        settling.close()
        triangles = view.static_triangles + sum(len(g.mesh.triangles) for g in view.moving_geometry.values())
        vertices = view.static_vertices + sum(len(g.mesh.positions) for g in view.moving_geometry.values())
        edit = drag = dragged = None
        if not dynamic:
            # Dragging the floor: its first update makes it moving, the later ones cost nothing.
            edit = _timed(lambda: view.edit(bpy.context, {"Floor": False}))
            drag = _timed(lambda: view.edit(bpy.context, {"Floor": False}))
            dragged = frame(eyes[1])[1]
        out[path] = dict(setup=setup, first=first, viewport_first=viewport_first, cold_cell=cold_cell, edit=edit,
                         drag=drag, dragged=dragged, first_frame=first_frame, first_whole=first_whole,
                         crossing_frame=crossing_frame, crossing_whole=crossing_whole,
                         cpu=cpu, total=total, change=change, own=own, uniforms=uniforms,
                         two_views=pairs["left", "right"], two_views_shared=pairs["both", "both"],
                         triangles=triangles, vertices=vertices)
        view.close()
    cache.wait_background()  # nothing of this size's work runs on into the next size's
    return out


def _embree_frame(n: int):
    """Trace the mirror pixels of the same 1080p frame and their reflections off the floor."""
    from addon.core.mesh import Mesh
    from addon.core.primitives import uv_sphere
    from addon.core.tracing import Tracer
    from validation.exact import PixelCamera

    g = np.linspace(-5, 5, n)
    X, Y = np.meshgrid(g, g)
    verts = np.column_stack([X.ravel(), Y.ravel(), (-1.05 + 0.05 * np.sin(X * 1.3) * np.cos(Y * 0.7)).ravel()])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    tris = np.concatenate([np.column_stack([a, a + 1, a + n + 1]), np.column_stack([a, a + n + 1, a + n])])
    floor = Tracer([Mesh(verts, tris)])
    mirror = Tracer([uv_sphere(segments=96, rings=48)])
    eye = np.array([5.0, 0.0, 0.4])
    cam = PixelCamera(eye, [0, 0, 0], *FRAME)
    jj, ii = np.meshgrid(np.arange(FRAME[0]) + 0.5, np.arange(FRAME[1]) + 0.5)
    d = (cam.forward[None] + ((jj.ravel() - FRAME[0] / 2) / cam.focal)[:, None] * cam.right
         - ((ii.ravel() - FRAME[1] / 2) / cam.focal)[:, None] * cam.up)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = time.perf_counter()
    hits = mirror.intersect(np.broadcast_to(eye, d.shape), d)
    sel = hits.hit
    nrm = hits.normal[sel]
    r = d[sel] - 2 * np.einsum("nd,nd->n", d[sel], nrm)[:, None] * nrm
    floor.intersect(hits.point[sel] + 1e-5 * nrm, r)
    return time.perf_counter() - t


def _morph_rates(n: int, folder: Path):
    """Dynamic vertices morphed per second: the GPU compute pass against numpy, same points."""
    import bpy

    from addon.blender import scene as scn
    from addon.blender.view import ReflectionView
    from addon.core import load_cache

    bpy = _scene(bpy, folder, n, dynamic=True)
    bpy.ops.reflmorph.build_cache()
    cache = load_cache(scn.cache_path())
    view = ReflectionView(bpy.context, cache, path="GPU")
    gmesh = view.scene.moving["Floor"]
    objects = bpy.context.scene.objects
    eyes = [np.array([4.7 + 0.02 * k, 0.02 * k, 0.4]) for k in range(4)]
    view.items(eyes[0], objects)  # the cell's textures

    def gpu_frame(e):
        view.items(e, objects)
        gmesh.output((0,)).read()  # waits for the compute pass

    gpu_s = np.median([_timed(lambda: gpu_frame(e)) for e in eyes[1:]])
    points = view.moving_geometry["Floor"].mesh.positions  # identity matrix: object = world space
    cache.morph(points, eyes[0])
    cpu_s = np.median([_timed(lambda: cache.morph(points, e)) for e in eyes[1:3]])
    return len(points), gpu_s, cpu_s


def run():
    with tempfile.TemporaryDirectory() as tmp:
        header("GPU morph rate, moving vertices, 8 corner locations (llvmpipe: software GPU on the same 2 cores)")
        for label, n in (("100k", 317), ("1M", 1000)):
            folder = Path(tmp) / f"rate_{label}"
            folder.mkdir()
            count, gpu_s, cpu_s = _morph_rates(n, folder)
            row(f"{count:,} vertices: GPU compute morph", count / gpu_s, "vertices/s", 20_000, "paper 20,000/s")
            row(f"{count:,} vertices: numpy morph (2 threads)", count / cpu_s, "vertices/s", 20_000, "paper 20,000/s")
            row(f"{count:,} vertices: GPU over numpy", cpu_s / gpu_s, "x")
            row(f"{count:,} vertices: GPU frame morph time", gpu_s * 1000, "ms")
        for label, n in (("50k", 159), ("500k", 501), ("2M", 1001)):
            for dynamic in (False, True) if label != "2M" else (False,):
                kind = "moving" if dynamic else "static"
                folder = Path(tmp) / f"{label}_{kind}"
                folder.mkdir()
                r = _one_size(n, dynamic, folder)
                tri = r["GPU"]["triangles"]
                header(f"Live path, {kind} floor of ~{label} triangles ({tri:,} after refinement, "
                       f"{r['GPU']['vertices']:,} vertices), 1920x1080 offscreen, llvmpipe")
                for path in ("CPU", "GPU"):
                    p = r[path]
                    row(f"{path} path: frame (morph + upload + draw, GPU finished)", p["total"] * 1000, "ms")
                    row(f"{path} path: its own per-frame work, no drawing", p["own"] * 1000, "ms")
                    if path == "GPU":
                        row("GPU path: the same, compute shader not run (a real GPU's CPU cost)",
                            p["uniforms"] * 1000, "ms")
                    row(f"{path} path: cell change frame, the cell prepared while the eye approached", p["change"] * 1000, "ms")
                    row(f"{path} path: two viewports in neighbouring cells, both redrawn", p["two_views"] * 1000, "ms")
                    row(f"{path} path: the same with one state for both viewports", p["two_views_shared"] * 1000, "ms")
                    row(f"{path} path: first frame after setup ({p['setup']:.2f} s setup, refinements kept)",
                        p["first"] * 1000, "ms")
                    row(f"{path} path: a viewport's first frame (draws what is ready)", p["viewport_first"] * 1000, "ms")
                    row(f"{path} path: a viewport jumping into a cell not prepared", p["cold_cell"] * 1000, "ms")
                    row(f"{path} path: a viewport turned on, its reflections whole after", p["first_whole"], "s")
                    row(f"{path} path: the same, its longest frame's own work", p["first_frame"] * 1000, "ms", 50,
                        "issue 13: 50 ms", higher_is_better=False)
                    row(f"{path} path: a viewport crossing into the cell it approached, whole after", p["crossing_whole"],
                        "s")
                    row(f"{path} path: the same, its longest frame's own work", p["crossing_frame"] * 1000, "ms", 50,
                        "issue 13: 50 ms", higher_is_better=False)
                    if p["edit"] is not None:
                        row(f"{path} path: moving the floor, first update (static -> moving)", p["edit"] * 1000, "ms")
                        row(f"{path} path: moving the floor, each later update", p["drag"] * 1000, "ms")
                        row(f"{path} path: frame while the floor is dragged (morphed per frame)", p["dragged"] * 1000, "ms")
                row("building the cache, its reach and ray spacing grids included", r["build"], "s")
                row("turning Live Reflections on, cold (refinements made and kept)", r["cold"], "s")
                row("turning Live Reflections on, warm (CPU path, refinements kept)", r["CPU"]["setup"], "s")
                row("peak resident memory of the cold setup, above what the process held", r["peak"] / 2 ** 20, "MB")
                row("static triangles culled (no mirror shows them to any eye in the volume)", r["culled"] * 100, "%")
                row("GPU path speed-up over CPU path, per frame", r["CPU"]["total"] / r["GPU"]["total"], "x")
                row("cache load per location", r["load"] * 1000, "ms")
                row("Embree tracing the frame's reflections directly", _embree_frame(n) * 1000, "ms")
