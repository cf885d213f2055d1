"""Build the sample scenes shipped with Reflection Morphing.

Run from the repository root::

    .venv/bin/python sample_scenes/make_scenes.py [--out DIR] [--only NAME ...]

It writes, into ``sample_scenes/`` (or ``DIR``):

- ``sphere_mirror.blend``: a chrome sphere on a checker floor, objects near (1.5-2 radii) and far
  (4-6 radii) from it.
- ``curved_reflectors.blend``: a chrome torus and a chrome cylinder among coloured objects.
- ``two_mirrors.blend``: two facing planar mirrors 5 units apart, objects between them, 2 bounces.
- ``moving_object.blend``: a chrome sphere and a ball orbiting near it (``reflmorph.dynamic``).

and four *general mirrors* (issue 11: what a user tags first), each among eight small coloured
balls (radius BALL_SHARE of the mirror's size), two or more of them beside or behind the camera
(seen only in the mirror), with 2 bounces, cells of about 1/15 of the eye's distance:

- ``bowl.blend``: the inside of a hemispherical bowl with a rounded lip, seen from above at an
  angle (inverted and doubled images).
- ``wavy_sheet.blend``: the sheet z = a sin(f x) sin(f y) standing upright like a fun-house
  mirror (bumps, hollows, saddles and folds).
- ``vase.blend``: a vase with a convex body, a concave neck and a flared lip that hides part of
  the neck and the inside (self-occlusion).
- ``knot.blend``: a smooth (2, 3) torus-knot tube (high curvature everywhere).

Their mirrors are ``addon.core.primitives`` meshes with exact smooth normals, given to Blender as
custom normals so that Cycles shades the same surface the engine reflects.

Every scene starts from an empty factory scene and has: a checker floor made of geometry (16 x 16
one-unit square faces, two alternating materials, top at z = 0), Principled materials whose
``diffuse_color`` equals their Base Color, reflectors tagged ``reflmorph.reflector`` (Principled,
metallic 1, roughness 0, base 0.9 grey), a 50 mm camera (960 x 540) keyframed over frames 1-48,
a sampling volume (a cube empty) holding the whole camera path with a margin, a sun and an area
light, and a grey-blue world. The script checks its own scenes (the volume holds the camera at every
frame, it does not touch a reflector, the camera stays >= 2 units from every reflector) and is
deterministic: the same input gives the same scenes, apart from Blender's file timestamps.

Building all eight takes ~4 s here (2-core VM); their caches (``bpy.ops.reflmorph.build_cache()``,
256^2 ray maps) 1-5 s each for the first four (12-20 locations), 4-10 s for the general mirrors
(20 locations, 2 bounces, 1.6-4.1 MB per location).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from addon.blender import register_standalone  # noqa: E402
from addon.blender.versions import node_tree  # noqa: E402
from addon.core import primitives  # noqa: E402

FRAMES = (1, 48)
RESOLUTION = (960, 540)
WORLD_COLOUR = (0.40, 0.45, 0.55)
MIRROR_COLOUR = (0.9, 0.9, 0.9, 1.0)
FLOOR_COLOURS = ((0.8, 0.8, 0.8, 1.0), (0.1, 0.1, 0.1, 1.0))
FLOOR_TILES = 16  # tiles per side, 1 unit each, centred on the origin
VOLUME_MARGIN = 0.25  # between the camera path's box and the sampling volume's faces
MIN_CAMERA_DISTANCE = 2.0  # from the camera to any reflector's bounding box
BALL_SHARE = 0.05  # a general mirror's balls: radius / the largest side of the mirror's box
NORMAL_TOLERANCE = 5e-3  # Blender's stored custom normals against the engine's: it quantises them (~6e-4 here)
PALETTE = {
    "Red": (0.80, 0.05, 0.05, 1.0),
    "Green": (0.05, 0.60, 0.10, 1.0),
    "Blue": (0.05, 0.15, 0.85, 1.0),
    "Yellow": (0.90, 0.75, 0.05, 1.0),
    "Orange": (0.90, 0.30, 0.02, 1.0),
    "Purple": (0.45, 0.08, 0.65, 1.0),
    "Cyan": (0.05, 0.65, 0.75, 1.0),
    "White": (0.85, 0.85, 0.85, 1.0),
}


# -- building blocks ------------------------------------------------------------------------------

def reset():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    register_standalone()
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = FRAMES
    scene.frame_current = FRAMES[0]
    r = scene.render
    r.resolution_x, r.resolution_y = RESOLUTION
    r.resolution_percentage = 100
    return scene


def material(name, colour, metallic=0.0, roughness=0.5):
    m = bpy.data.materials.get(name)
    if m is not None:
        return m
    m = bpy.data.materials.new(name)
    m.diffuse_color = colour
    m.metallic = metallic
    m.roughness = roughness
    bsdf = node_tree(m).nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = colour
    bsdf.inputs["Metallic"].default_value = metallic
    bsdf.inputs["Roughness"].default_value = roughness
    return m


def mirror_material():
    return material("Chrome", MIRROR_COLOUR, metallic=1.0, roughness=0.0)


def colour_material(colour_name):
    return material(colour_name, PALETTE[colour_name])


def _finish(ob, name, mat, smooth=True):
    ob.name = name
    ob.data.name = name
    if smooth:
        ob.data.shade_smooth()
    ob.data.materials.append(mat)
    return ob


def uv_sphere(name, location, radius, mat, segments=32, rings=16):
    bpy.ops.mesh.primitive_uv_sphere_add(segments=segments, ring_count=rings, radius=radius,
                                         location=(location[0], location[1], location[2]))
    return _finish(bpy.context.active_object, name, mat)


def box(name, location, size, mat):
    """An axis-aligned box; ``size`` (x, y, z) full lengths; ``location`` its centre."""
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
    ob = _finish(bpy.context.active_object, name, mat, smooth=False)
    ob.scale = size
    return ob


def cylinder(name, location, radius, depth, mat, vertices=48):
    bpy.ops.mesh.primitive_cylinder_add(vertices=vertices, radius=radius, depth=depth, location=location)
    ob = _finish(bpy.context.active_object, name, mat)
    ob.data.set_sharp_from_angle(angle=math.radians(30.0))  # flat caps, smooth side
    return ob


def cone(name, location, radius, depth, mat, vertices=48):
    bpy.ops.mesh.primitive_cone_add(vertices=vertices, radius1=radius, radius2=0.0, depth=depth, location=location)
    ob = _finish(bpy.context.active_object, name, mat)
    ob.data.set_sharp_from_angle(angle=math.radians(30.0))
    return ob


def reflector(ob):
    ob.reflmorph.reflector = True
    return ob


def mesh_object(mesh, name, mat, location=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0)):
    """An engine ``Mesh`` (addon.core.mesh) as a Blender object: its triangles, and its corner
    normals as custom normals (Blender 4.1+ uses them without auto smooth), checked as stored."""
    me = bpy.data.meshes.new(name)
    me.from_pydata(mesh.vertices.tolist(), [], mesh.triangles.tolist())
    me.shade_smooth()
    normals = mesh.corner_normals.reshape(-1, 3)  # from_pydata keeps each triangle's corner order
    me.normals_split_custom_set(normals.tolist())
    stored = np.empty(normals.size, np.float32)
    me.corner_normals.foreach_get("vector", stored)
    off = float(np.abs(stored.reshape(-1, 3) - normals).max())
    assert off <= NORMAL_TOLERANCE, f"{name}: Blender keeps its custom normals {off:.2g} off"
    me.materials.append(mat)
    ob = bpy.data.objects.new(name, me)
    ob.location = location
    ob.rotation_euler = tuple(math.radians(a) for a in rotation)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def balls(mirror, places):
    """Small balls (radius BALL_SHARE of the mirror's largest side) at ``places``, a colour name
    -> centre (x, y, z) map, in that order; a centre lower than the radius is raised onto the floor."""
    bpy.context.view_layer.update()
    lo, hi = world_box(mirror)
    r = BALL_SHARE * max(h - l for l, h in zip(lo, hi))
    return [uv_sphere(f"{colour} Ball", (x, y, max(z, r)), r, colour_material(colour))
            for colour, (x, y, z) in places.items()]


def checker_floor(tiles=FLOOR_TILES, z=0.0):
    """A grid of ``tiles`` x ``tiles`` one-unit square faces (top at ``z``), two materials alternating."""
    n = tiles + 1
    h = tiles / 2.0
    verts = [(i - h, j - h, z) for j in range(n) for i in range(n)]
    faces = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(tiles) for i in range(tiles)]
    me = bpy.data.meshes.new("Floor")
    me.from_pydata(verts, [], faces)
    me.materials.append(material("FloorLight", FLOOR_COLOURS[0], roughness=0.7))
    me.materials.append(material("FloorDark", FLOOR_COLOURS[1], roughness=0.7))
    me.polygons.foreach_set("material_index", [(i + j) % 2 for j in range(tiles) for i in range(tiles)])
    me.update()
    ob = bpy.data.objects.new("Floor", me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def world():
    w = bpy.data.worlds.new("World")
    w.color = WORLD_COLOUR
    bg = node_tree(w).nodes["Background"]
    bg.inputs["Color"].default_value = (*WORLD_COLOUR, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    bpy.context.scene.world = w
    return w


def lights(sun_rotation=(40.0, 10.0, 30.0), area_location=(2.0, -3.0, 5.0)):
    scene = bpy.context.scene
    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy = 3.0
    sun.angle = math.radians(3.0)
    ob = bpy.data.objects.new("Sun", sun)
    ob.rotation_euler = tuple(math.radians(a) for a in sun_rotation)
    scene.collection.objects.link(ob)
    area = bpy.data.lights.new("Area", "AREA")
    area.energy = 400.0
    area.size = 3.0
    ob = bpy.data.objects.new("Area", area)
    ob.location = area_location
    ob.rotation_euler = Vector(area_location).to_track_quat("Z", "Y").to_euler()  # -Z (its light) to the origin
    scene.collection.objects.link(ob)


def _look(location, target, previous=None):
    q = (Vector(target) - Vector(location)).to_track_quat("-Z", "Y")
    return q.to_euler("XYZ", previous) if previous is not None else q.to_euler("XYZ")


def camera(path, target, keys=7):
    """A 50 mm camera keyframed at ``keys`` frames spread over 1..48 on ``path(t)``, t in 0..1,
    always looking at ``target``."""
    scene = bpy.context.scene
    data = bpy.data.cameras.new("Camera")
    data.lens = 50.0
    data.clip_start = 0.1
    data.clip_end = 100.0
    cam = bpy.data.objects.new("Camera", data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    previous = None
    for k in range(keys):
        t = k / (keys - 1)
        frame = round(FRAMES[0] + t * (FRAMES[1] - FRAMES[0]))
        cam.location = path(t)
        previous = _look(cam.location, target, previous)
        cam.rotation_euler = previous
        cam.keyframe_insert("location", frame=frame)
        cam.keyframe_insert("rotation_euler", frame=frame)
    scene.frame_set(FRAMES[0])
    return cam


def arc(centre, radius, height, azimuth_from, azimuth_to):
    """Points on a horizontal arc around ``centre`` (azimuth in degrees, 0 = -y side, counterclockwise)."""

    def at(t):
        a = math.radians(azimuth_from + t * (azimuth_to - azimuth_from))
        return (centre[0] + radius * math.sin(a), centre[1] - radius * math.cos(a), height)

    return at


def dolly(start, end):
    def at(t):
        return tuple(s + t * (e - s) for s, e in zip(start, end))

    return at


def camera_path_box(scene):
    """Bounding box of the camera's location over frames 1..48 (as keyframed)."""
    pts = []
    for f in range(FRAMES[0], FRAMES[1] + 1):
        scene.frame_set(f)
        pts.append(tuple(scene.camera.matrix_world.translation))
    scene.frame_set(FRAMES[0])
    lo = tuple(min(p[a] for p in pts) for a in range(3))
    hi = tuple(max(p[a] for p in pts) for a in range(3))
    return lo, hi, pts


def sampling_volume(resolution, ray_map=256, bounces=1):
    """A cube empty holding the camera path (plus VOLUME_MARGIN), set as the scene's volume."""
    scene = bpy.context.scene
    lo, hi, _ = camera_path_box(scene)
    vol = bpy.data.objects.new("Sampling Volume", None)
    vol.empty_display_type = "CUBE"
    vol.empty_display_size = 1.0
    vol.location = tuple((lo[a] + hi[a]) / 2 for a in range(3))
    vol.scale = tuple((hi[a] - lo[a]) / 2 + VOLUME_MARGIN for a in range(3))
    scene.collection.objects.link(vol)
    s = scene.reflmorph
    s.volume = vol
    s.resolution = resolution
    s.ray_map = ray_map
    s.bounces = bounces
    return vol


def world_box(ob):
    """World-space axis-aligned bounding box (lo, hi) of an object at the current frame."""
    pts = [ob.matrix_world @ Vector(c) for c in ob.bound_box]
    return tuple(min(p[a] for p in pts) for a in range(3)), tuple(max(p[a] for p in pts) for a in range(3))


def volume_box(vol):
    """World-space box (lo, hi) of a cube empty, as the add-on reads it (display size times the matrix)."""
    s = vol.empty_display_size
    pts = [vol.matrix_world @ Vector((x * s, y * s, z * s)) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    return tuple(min(p[a] for p in pts) for a in range(3)), tuple(max(p[a] for p in pts) for a in range(3))


def box_distance(p, box_):
    lo, hi = box_
    return math.sqrt(sum(max(lo[a] - p[a], 0.0, p[a] - hi[a]) ** 2 for a in range(3)))


def boxes_overlap(a, b):
    return all(a[0][i] <= b[1][i] and b[0][i] <= a[1][i] for i in range(3))


def check_scene(scene):
    """The rules every sample scene keeps (raises AssertionError otherwise)."""
    scene.frame_set(FRAMES[0])  # also brings matrix_world up to date
    vol = scene.reflmorph.volume
    mirrors = [ob for ob in scene.objects if ob.type == "MESH" and ob.reflmorph.reflector]
    assert mirrors, "no reflector"
    nodes = math.prod(scene.reflmorph.resolution)
    assert nodes <= 30, f"{nodes} sampling locations"
    vbox = volume_box(vol)
    _, _, path = camera_path_box(scene)
    for p in path:
        assert all(vbox[0][a] < p[a] < vbox[1][a] for a in range(3)), f"camera {p} outside the volume"
        for m in mirrors:
            d = box_distance(p, world_box(m))
            assert d >= MIN_CAMERA_DISTANCE, f"camera {p} {d:.2f} from {m.name}"
    for m in mirrors:
        assert not boxes_overlap(vbox, world_box(m)), f"the volume touches {m.name}"


# -- the scenes -----------------------------------------------------------------------------------

def sphere_mirror():
    scene = reset()
    world()
    lights()
    checker_floor()
    reflector(uv_sphere("Chrome Sphere", (0, 0, 1), 1.0, mirror_material(), 128, 64))
    # near: 1.5-2 radii from the sphere's centre (0, 0, 1)
    uv_sphere("Red Ball", (1.3, -1.0, 0.3), 0.3, colour_material("Red"))
    box("Green Cube", (-1.5, -0.6, 0.25), (0.5, 0.5, 0.5), colour_material("Green"))
    cone("Blue Cone", (0.4, 1.6, 0.4), 0.3, 0.8, colour_material("Blue"))
    uv_sphere("Yellow Ball", (-0.9, 1.3, 0.25), 0.25, colour_material("Yellow"))
    # far: 4-6 radii
    box("Orange Box", (4.0, 2.0, 0.4), (0.8, 0.8, 0.8), colour_material("Orange"))
    cylinder("Purple Pillar", (-4.0, 2.5, 0.8), 0.4, 1.6, colour_material("Purple"))
    uv_sphere("Cyan Ball", (2.5, -4.5, 0.5), 0.5, colour_material("Cyan"))
    cone("White Cone", (-3.0, -4.0, 0.6), 0.4, 1.2, colour_material("White"))
    box("Red Tower", (0.5, 5.0, 1.0), (0.6, 0.6, 2.0), colour_material("Red"))
    camera(arc((0, 0), 6.5, 2.4, -12.0, 12.0), (0, 0, 0.8))
    sampling_volume((5, 2, 2))
    return scene


def curved_reflectors():
    scene = reset()
    world()
    lights()
    checker_floor()
    bpy.ops.mesh.primitive_torus_add(major_segments=96, minor_segments=32, major_radius=1.2, minor_radius=0.45,
                                     location=(-1.3, 0.3, 0.45))
    reflector(_finish(bpy.context.active_object, "Chrome Torus", mirror_material()))
    reflector(cylinder("Chrome Cylinder", (1.6, 0.0, 1.0), 0.5, 2.0, mirror_material(), vertices=96))
    uv_sphere("Red Ball", (-1.3, 0.3, 0.35), 0.35, colour_material("Red"))  # in the torus' hole
    box("Green Cube", (0.2, -1.2, 0.3), (0.6, 0.6, 0.6), colour_material("Green"))
    uv_sphere("Blue Ball", (2.7, -1.0, 0.35), 0.35, colour_material("Blue"))
    cone("Yellow Cone", (0.3, 1.6, 0.5), 0.35, 1.0, colour_material("Yellow"))
    box("Orange Box", (3.5, 2.5, 0.5), (1.0, 1.0, 1.0), colour_material("Orange"))
    cylinder("Purple Pillar", (-4.0, -1.5, 0.6), 0.35, 1.2, colour_material("Purple"))
    uv_sphere("Cyan Ball", (-3.0, 3.0, 0.5), 0.5, colour_material("Cyan"))
    camera(arc((0, 0), 7.5, 3.0, -10.0, 10.0), (-0.2, 0.2, 0.6))
    sampling_volume((4, 2, 2))
    return scene


def two_mirrors():
    scene = reset()
    world()
    lights(area_location=(0.0, -2.0, 5.0))
    checker_floor()
    mat = mirror_material()
    for name, x, facing in (("Mirror West", -2.5, 1.0), ("Mirror East", 2.5, -1.0)):
        # a 3 (y) x 2 (z) quad whose normal points at the other mirror
        ys = (-1.5, 1.5) if facing > 0 else (1.5, -1.5)
        verts = [(0.0, ys[0], -1.0), (0.0, ys[1], -1.0), (0.0, ys[1], 1.0), (0.0, ys[0], 1.0)]
        me = bpy.data.meshes.new(name)
        me.from_pydata(verts, [], [(0, 1, 2, 3)])
        me.materials.append(mat)
        me.update()
        ob = bpy.data.objects.new(name, me)
        ob.location = (x, 0.0, 1.2)
        scene.collection.objects.link(ob)
        reflector(ob)
    # behind the camera (seen in the west mirror), and in front of the west mirror
    uv_sphere("Red Ball", (1.2, 0.2, 0.4), 0.4, colour_material("Red"))
    cone("Blue Cone", (1.4, -1.0, 0.45), 0.3, 0.9, colour_material("Blue"))
    box("Orange Box", (1.0, 1.0, 0.25), (0.5, 0.5, 0.5), colour_material("Orange"))
    box("Green Cube", (-1.5, -0.3, 0.3), (0.6, 0.6, 0.6), colour_material("Green"))
    uv_sphere("Yellow Ball", (-1.2, -1.3, 0.25), 0.25, colour_material("Yellow"))
    cylinder("Purple Pillar", (-1.0, 0.9, 0.6), 0.2, 1.2, colour_material("Purple"))
    # between the mirrors, 2.3-2.5 from both, looking at the west one 15 degrees off its normal:
    # half of it shows the east mirror (the second bounce)
    camera(dolly((0.2, -1.2, 1.3), (0.0, -0.7, 1.4)), (-2.5, -0.3, 0.9))
    sampling_volume((3, 2, 2), bounces=2)
    return scene


def moving_object():
    scene = reset()
    world()
    lights()
    checker_floor()
    reflector(uv_sphere("Chrome Sphere", (0, 0, 1), 1.0, mirror_material(), 128, 64))
    ball = uv_sphere("Moving Ball", (0, 0, 0.3), 0.3, colour_material("Red"))
    ball.reflmorph.dynamic = True
    keys = 5
    for k in range(keys):  # an arc 1.8 from the sphere's axis, passing in front of it
        t = k / (keys - 1)
        a = math.radians(-160.0 + 140.0 * t)
        ball.location = (1.8 * math.cos(a), 1.8 * math.sin(a), 0.3)
        ball.keyframe_insert("location", frame=round(FRAMES[0] + t * (FRAMES[1] - FRAMES[0])))
    box("Green Cube", (-1.6, 0.9, 0.3), (0.6, 0.6, 0.6), colour_material("Green"))
    cone("Blue Cone", (1.2, 1.4, 0.45), 0.3, 0.9, colour_material("Blue"))
    box("Yellow Box", (3.8, 2.5, 0.5), (1.0, 1.0, 1.0), colour_material("Yellow"))
    cylinder("Purple Pillar", (-3.5, 3.0, 0.8), 0.4, 1.6, colour_material("Purple"))
    camera(arc((0, 0), 5.8, 1.8, 8.0, -8.0), (0, 0, 0.8))
    sampling_volume((4, 2, 2))
    scene.frame_set(FRAMES[0])
    return scene


# -- general mirrors (issue 11): eye ~7.5 from the mirror's centre, cells 0.5 ------------------------

def bowl():
    """A hemispherical bowl (inner radius 1.5, 0.08 thick, rounded lip) resting on the floor,
    seen from 50 degrees above the horizon: balls inside it, above it and around the camera."""
    scene = reset()
    world()
    lights()
    checker_floor()
    inner, thickness = 1.5, 0.08
    theta = np.linspace(0.0, np.pi / 2, 64)
    outer = inner + thickness
    profile = primitives.shell_profile(np.stack([outer * np.sin(theta), outer * (1 - np.cos(theta))], 1), thickness)
    mirror = reflector(mesh_object(primitives.lathe(profile, 128), "Chrome Bowl", mirror_material()))
    balls(mirror, {
        "Red": (0.45, -0.35, 0.5),  # inside, hovering below the focal point
        "Green": (-0.6, 0.3, 0.9),  # inside, near the focal point
        "Blue": (0.2, 0.5, 1.9),  # above the rim
        "Yellow": (-0.4, -0.9, 2.4),  # above the near rim, between the camera and the bowl
        "Orange": (2.3, 0.8, 0.0),  # on the floor beside the bowl
        "Purple": (-2.2, -1.6, 0.0),
        "Cyan": (1.6, -5.6, 6.0),  # beside the camera
        "White": (-0.8, -6.3, 7.2),  # behind and above the camera
    })
    camera(arc((0, 0), 4.8, 6.35, -9.0, 9.0), (0, 0, 0.6))
    sampling_volume((5, 2, 2), bounces=2)
    return scene


def wavy_sheet():
    """The sheet z = 0.1 sin(pi x) sin(pi y), 2.6 x 2.6, standing upright facing -y: two full bumps
    and hollows and half ones each way, saddles between; balls in front, beside and behind the camera."""
    scene = reset()
    world()
    lights()
    checker_floor()
    sheet = primitives.wavy_sheet(half=1.3, amplitude=0.1, frequency=math.pi, cells=128)
    # Turned +90 degrees about x: the sheet's +z (its normals' side) faces -y, its y goes up.
    mirror = reflector(mesh_object(sheet, "Chrome Sheet", mirror_material(), location=(0.0, 0.0, 1.6),
                                   rotation=(90.0, 0.0, 0.0)))
    balls(mirror, {
        "Red": (0.7, -0.9, 0.0),  # on the floor in front of the sheet
        "Green": (-0.5, -0.6, 1.3),  # hovering in front of a hollow
        "Blue": (0.3, -1.8, 2.4),
        "Yellow": (-1.2, -2.5, 0.0),
        "Orange": (1.8, -3.5, 1.0),
        "Purple": (-2.6, -6.8, 1.2),  # beside the camera
        "Cyan": (0.6, -9.5, 1.8),  # behind the camera
        "White": (2.4, -8.2, 0.6),  # behind and beside
    })
    camera(dolly((-0.75, -7.5, 1.6), (0.75, -7.5, 1.6)), (0.0, 0.0, 1.6))
    sampling_volume((5, 2, 2), bounces=2)
    return scene


def vase():
    """A lathe-made vase 2.4 tall: a convex body, a concave neck and a flared lip (0.05 thick,
    rounded) that hides part of the neck and the inside, seen from 25 degrees above the horizon."""
    scene = reset()
    world()
    lights()
    checker_floor()
    control = np.array([(0, 0), (0.38, 0), (0.6, 0.02), (0.86, 0.36), (0.89, 0.96), (0.5, 1.44), (0.24, 1.74),
                        (0.24, 2.04), (0.5, 2.28), (0.72, 2.4)])
    profile = primitives.shell_profile(primitives.bspline(control, 160), 0.05)
    mirror = reflector(mesh_object(primitives.lathe(profile, 128), "Chrome Vase", mirror_material()))
    balls(mirror, {
        "Red": (0.9, -1.1, 0.0),  # on the floor near the body
        "Green": (-1.2, -0.5, 0.0),
        "Blue": (0.5, -0.7, 1.9),  # beside the neck, under the lip
        "Yellow": (0.0, 0.0, 2.75),  # above the mouth
        "Orange": (-0.4, 1.3, 0.6),  # behind the vase
        "Purple": (1.4, 0.4, 1.2),
        "Cyan": (-2.4, -3.6, 0.0),  # beside the camera's view, nearer the vase
        "White": (2.5, -4.5, 1.8),
    })
    camera(arc((0, 0), 6.8, 4.5, -6.0, 6.0), (0.0, 0.0, 1.3))
    sampling_volume((5, 2, 2), bounces=2)
    return scene


def knot():
    """A (2, 3) torus-knot tube (radius 1.2, tube 0.3) floating above the floor, from 30
    degrees above the horizon: balls in its holes, around it and around the camera."""
    scene = reset()
    world()
    lights()
    checker_floor()
    tube = primitives.torus_knot(2, 3, radius=1.2, tube=0.3, samples=384, sides=32)
    mirror = reflector(mesh_object(tube, "Chrome Knot", mirror_material(), location=(0.0, 0.0, 1.1)))
    balls(mirror, {
        "Red": (0.0, 0.0, 1.1),  # in the middle hole
        "Green": (0.9, 1.3, 0.0),  # on the floor under a lobe
        "Blue": (-1.4, -0.6, 0.0),
        "Yellow": (0.3, -0.9, 2.3),  # above the near lobe
        "Orange": (2.6, -0.6, 0.9),
        "Purple": (-1.0, 2.4, 1.6),  # behind the knot
        "Cyan": (2.2, -6.0, 4.2),  # beside the camera
        "White": (-0.7, -8.2, 5.0),  # behind the camera
    })
    camera(arc((0, 0), 6.5, 4.8, -6.5, 6.5), (0.0, 0.0, 1.05))
    sampling_volume((5, 2, 2), bounces=2)
    return scene


SCENES = {
    "sphere_mirror": sphere_mirror,
    "curved_reflectors": curved_reflectors,
    "two_mirrors": two_mirrors,
    "moving_object": moving_object,
    "bowl": bowl,
    "wavy_sheet": wavy_sheet,
    "vase": vase,
    "knot": knot,
}


def build(name, out_dir) -> Path:
    scene = SCENES[name]()
    check_scene(scene)
    path = Path(out_dir) / f"{name}.blend"
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        path.unlink()  # else Blender keeps the old file as a .blend1 backup
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True, check_existing=False)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent), help="folder for the .blend files")
    ap.add_argument("--only", nargs="+", choices=sorted(SCENES), help="build only these scenes")
    args = ap.parse_args(argv)
    for name in args.only or SCENES:
        print(build(name, args.out))


if __name__ == "__main__":
    main()
