"""Building small Blender scenes for the tests, and the camera rays of a rendered frame."""

from __future__ import annotations

import numpy as np


def bpy_ready():
    """Import bpy, register the add-on (once per process) and give an empty scene."""
    import bpy

    from addon.blender import register_standalone

    bpy.ops.wm.read_factory_settings(use_empty=True)
    register_standalone()
    return bpy


def material(bpy, name, colour):
    from addon.blender.versions import node_tree

    m = bpy.data.materials.new(name)
    m.diffuse_color = colour
    node_tree(m).nodes["Principled BSDF"].inputs["Base Color"].default_value = colour
    return m


def add_sphere(bpy, name, location, radius, colour, segments=48, rings=24):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=radius, location=location)
    ob = bpy.context.active_object
    ob.name = name
    bpy.ops.object.shade_smooth()
    ob.data.materials.append(material(bpy, name, colour))
    return ob


def add_box(bpy, name, location, size, colour):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
    ob = bpy.context.active_object
    ob.name = name
    ob.scale = size
    ob.data.materials.append(material(bpy, name, colour))
    return ob


def add_camera(bpy, location, target, lens=50.0):
    import mathutils

    scene = bpy.context.scene
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = lens
    scene.collection.objects.link(cam)
    scene.camera = cam
    cam.location = location
    cam.rotation_euler = (mathutils.Vector(target) - mathutils.Vector(location)).to_track_quat("-Z", "Y").to_euler()
    bpy.context.view_layer.update()
    return cam


def add_volume(bpy, centre, half, resolution):
    vol = bpy.data.objects.new("Volume", None)
    vol.empty_display_type = "CUBE"
    vol.location = centre
    vol.scale = (half,) * 3
    bpy.context.scene.collection.objects.link(vol)
    s = bpy.context.scene.reflmorph
    s.volume = vol
    s.resolution = resolution
    return vol


def pixel_rays(view_proj: np.ndarray, eye, width: int, height: int):
    """World rays through every pixel centre (row 0 at the bottom, as the frame read back)."""
    x, y = np.meshgrid((np.arange(width) + 0.5) / width * 2 - 1, (np.arange(height) + 0.5) / height * 2 - 1)
    ndc = np.stack([x.ravel(), y.ravel(), np.ones(x.size), np.ones(x.size)], axis=1)
    far = ndc @ np.linalg.inv(view_proj).T
    far = far[:, :3] / far[:, 3:]
    d = far - np.asarray(eye)
    return np.broadcast_to(np.asarray(eye, float), d.shape), d / np.linalg.norm(d, axis=1, keepdims=True)


def red(colour: np.ndarray) -> np.ndarray:
    """Pixels of the pure red test ball (any shading)."""
    return (colour[..., 0] > 0.02) & (colour[..., 1] < 0.005) & (colour[..., 2] < 0.005)


def add_two_cell_scene(bpy, ball, camera_x: float):
    """The sphere mirror, a red ball ``(centre, radius)`` and a sampling volume of two cells
    along x (x 4.75-5.25 at y 0, z 0.4), the camera at ``camera_x`` looking at the mirror."""
    mirror = add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 128, 64)
    mirror.reflmorph.reflector = True
    add_sphere(bpy, "Ball", *ball, (1, 0, 0, 1), 48, 24)
    add_camera(bpy, (camera_x, 0.0, 0.4), (0, 0, 0))
    add_volume(bpy, (5.0, 0.0, 0.4), 0.25, (3, 2, 2)).scale = (0.5, 0.25, 0.25)
