"""The GPU morph (compute shader) against the numpy reference: per vertex and per pixel."""

import numpy as np

from blender_support import add_camera, add_sphere, add_volume, bpy_ready


def _scene(bpy, tmp_path):
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 96, 48)
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", (1.6, -1.5, 0.6), 0.35, (1, 0, 0, 1), 64, 32)
    bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0, 0, -1.0))
    add_camera(bpy, (5.0, 0.0, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.0, 0.4), 0.25, (2, 2, 2))
    bpy.context.scene.reflmorph.ray_map = 128
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "gpu.blend"))
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}


def test_per_vertex_equals_numpy(tmp_path):
    bpy = bpy_ready()
    _scene(bpy, tmp_path)
    from addon.blender import scene as scn
    from addon.blender.gpu.textures import read_rows
    from addon.blender.view import ReflectionView
    from addon.core.gpu_data import SETTLED
    from addon.core.gpu_layout import MORPHED_VERTEX

    cache = scn.open_current_cache(bpy.context)
    view = ReflectionView(bpy.context, cache, path="GPU")
    assert view.path == "GPU"
    for eye in ([5.1, 0.1, 0.5], [4.85, -0.2, 0.3], [5.0, 0.0, 0.4]):
        view.items(np.array(eye), bpy.context.scene.objects)
        cell = cache.locate(eye)
        by_key = {}
        for name in ("Plane", "Ball"):  # each static object is a part of its own
            P = view.static[name].mesh.positions
            reference = {p.key: p for p in cache.morph(P, eye)}
            # Points seen from few of the cell's corners (next to a silhouette) may tip either
            # way: the two solvers start from different places, a corner's answer found by one
            # of them only is polished into an exact image at the eye. Judge the points most
            # corners see (a few floor points where it touches the sphere stay delicate: t = 0
            # at a grazing ray).
            share = sum(w * cache.project(P, int(i))[0].valid for i, w in zip(cell.corners, cell.weights))
            for key, out in view.scene.static[name].outputs.items():
                got = MORPHED_VERTEX.unpack(read_rows(out, len(P) * MORPHED_VERTEX.texels))
                ref = reference.get(key)
                if ref is None:  # an image numpy finds nowhere (a seed of it at the rim): none here either
                    assert (got["seen"] > 0.5).mean() < 1e-2
                    continue
                by_key.setdefault(key, []).append((got["virtual_point"], got["seen"] == 1.0, ref.virtual_point,
                                                   ref.valid, share, got["seen"] == SETTLED, ref.settled))
        for key, parts in by_key.items():
            got, seen, ref, valid, share, settled, ref_settled = (np.concatenate(x) for x in zip(*parts))
            if key[1] > 0:  # a convex mirror's other image: stray points at the rim (the halo)
                assert valid.sum() + seen.sum() < 0.03 * len(valid)
                continue
            assert valid.sum() > 1000
            clear = share > 0.7
            agree = (seen == valid)[clear].mean()
            assert agree >= 0.99, agree
            # Settled alike (on the sphere's rim: points just past it, whose ray passes near them).
            assert (settled == ref_settled)[clear].mean() >= 0.99
            assert (settled & ref_settled).sum() >= 0.5 * ref_settled.sum()  # 2-4 of 3-4 on this sphere's rim
            both = seen & valid
            err = np.linalg.norm(got[both] - ref[both], axis=1)
            assert np.median(err) < 1e-5  # float32 round-off
            seen_by_all = share[both] > 0.999  # elsewhere the two may blend different corners
            assert (err[seen_by_all] > 1e-4).mean() < 0.01


def test_images_equal_cpu_path(tmp_path):
    bpy = bpy_ready()
    _scene(bpy, tmp_path)
    from addon.blender import scene as scn
    from addon.blender.render import render_camera
    from addon.blender.view import ReflectionView

    cache = scn.open_current_cache(bpy.context)
    frames = {path: render_camera(bpy.context, cache, size=(256, 256), view=ReflectionView(bpy.context, cache, path=path))
              for path in ("CPU", "GPU")}
    diff = np.abs(frames["CPU"].colour - frames["GPU"].colour).max(axis=2)
    assert (diff > 1e-3).mean() < 1e-3  # a few pixels on a reflected edge at most
