"""Every defect of issue 12 through the command line, as a user meets it: a refusal is exit
status 2 with one line on stderr (no traceback, no 'Exception ignored'); what should work, works.

The commands run one after the other in one Python process (bpy loads once), each through
cli.main as ``python -m addon`` runs it, with its own stdout and stderr.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GRID = ["--grid-lo", "4.8,-0.2,0.2", "--grid-hi", "5.2,0.2,0.6", "--grid-shape", "2,2,2", "--ray-map", "32"]

SCENE = """
import sys; sys.path[:0] = [{tests!r}, {root!r}]
import bpy
from blender_support import add_camera, add_sphere, bpy_ready
bpy = bpy_ready()
add_sphere(bpy, "Mirror", (0, 0, 0), 1.0, (0.9, 0.9, 0.9, 1), 64, 32)
add_sphere(bpy, "Ball", (1.6, -1.5, 0.6), 0.2, (1, 0, 0, 1))
add_sphere(bpy, "Hidden", (0, -3, 0), 0.5, (1, 1, 1, 1)).hide_viewport = True
far = add_camera(bpy, (7.6, 0.0, 0.4), (0, 0, 0))
far.name = "FarCamera"  # 2.4 beyond the grid's +x face
add_camera(bpy, (5.0, 0.0, 0.4), (0, 0, 0))
bpy.ops.object.light_add(type="POINT", location=(0, 0, 5))
bpy.context.active_object.name = "Light"
bpy.ops.object.empty_add(location=(0, 0, 3))
bpy.context.active_object.name = "Empty"
bpy.context.scene.collection.objects.link(bpy.data.objects.new("EmptyMesh", bpy.data.meshes.new("EmptyMesh")))
bpy.ops.curve.primitive_bezier_circle_add(radius=0.8, location=(0, 2.5, 0))
bpy.context.active_object.name = "FlatCurve"
bpy.ops.curve.primitive_bezier_circle_add(radius=0.8, location=(0, -2.5, 0))
bpy.context.active_object.name = "Tube"
bpy.context.active_object.data.bevel_depth = 0.2
bpy.ops.object.text_add(location=(0, 0, -2.5))
bpy.context.active_object.name = "Label"
bpy.ops.object.metaball_add(type="BALL", radius=0.6, location=(-1.0, 2.0, 1.5))
bpy.context.active_object.name = "Blob"
bpy.ops.mesh.primitive_plane_add(size=2.0, location=(0, 5, 0))
bpy.context.active_object.name = "Plane"
bpy.ops.wm.save_as_mainfile(filepath={blend!r})
"""

# One case: (label, command line, what is set up around it, expected exit status, words expected
# in its output: stderr for a refusal, stdout and stderr otherwise).
CASES = [
    # 1. Not a .blend file.
    ("1 text file", ["build", "{dir}/text.blend"], None, 2, "is not a .blend file"),
    ("1 empty file", ["build", "{dir}/empty.blend"], None, 2, "is not a .blend file"),
    ("1 random bytes", ["render", "{dir}/random.blend", "--out", "{dir}/x.png"], None, 2, "is not a .blend file"),
    ("1 truncated", ["build", "{dir}/truncated.blend"], None, 2, "cannot open"),
    ("1 a folder", ["build", "{dir}/folder.blend"], None, 2, "is a folder"),
    ("1 missing", ["build", "{dir}/missing.blend"], None, 2, "No such file"),
    # 2. A reflector without geometry.
    ("2 empty mesh", ["build", "{blend}", "--reflectors", "EmptyMesh", *GRID], None, 2, "reflector 'EmptyMesh' has no faces"),
    # 3. Out-of-range settings are refused, not clamped.
    *[(f"3 {opt} {v}", ["build", "{blend}", "--reflectors", "Mirror", *GRID, opt, v], None, 2, words)
      for opt, v, words in [("--ray-map", "0", "ray map must be from 8 to 4096"), ("--ray-map", "1", "ray map must be from 8"),
                            ("--ray-map", "-5", "ray map must be from 8"), ("--ray-map", "100000", "to 4096"),
                            ("--bounces", "0", "bounces must be from 1 to 4"), ("--bounces", "5", "bounces must be from 1 to 4"),
                            ("--bounces", "100", "bounces must be"), ("--depth", "0", "octree depth must be from 1 to 8"),
                            ("--depth", "99", "octree depth must be"), ("--ray-map", "1.5", "'1.5' is not a whole number"),
                            ("--grid-shape", "2.5,2,2", "'2.5' is not a whole number"),
                            ("--seed-stride", "0", "seed stride must be from 1 to 16"),
                            ("--seed-stride", "17", "seed stride must be from 1 to 16"),
                            ("--workers", "0", "workers must be from 1")]],
    # 4. Objects that are no reflectors are named; curves, surfaces, metaballs and text are converted.
    ("4 a camera", ["build", "{blend}", "--reflectors", "Mirror,Camera", *GRID], None, 2, "'Camera' is a camera"),
    ("4 a light", ["build", "{blend}", "--reflectors", "Light", *GRID], None, 2, "'Light' is a light"),
    ("4 an empty", ["build", "{blend}", "--reflectors", "Empty", *GRID], None, 2, "'Empty' is an empty"),
    ("4 hidden", ["build", "{blend}", "--reflectors", "Hidden", *GRID], None, 2, "reflector 'Hidden' is hidden"),
    ("4 flat curve", ["build", "{blend}", "--reflectors", "FlatCurve", *GRID], None, 2, "'FlatCurve' has no faces (a curve"),
    ("4 no such object", ["build", "{blend}", "--reflectors", "Nope", *GRID], None, 2, "no object named Nope"),
    ("4 curve, text, metaball", ["build", "{blend}", "--reflectors", "Tube,Label,Blob", *GRID, "--ray-map", "16",
                                 "--out", "{dir}/shapes"], None, 0, "cache ready: 8 locations"),
    # 5. A location edge-on to a mirror: an empty location, and the cache works.
    ("5 edge-on build", ["build", "{blend}", "--reflectors", "Plane", "--grid-lo", "3,5,0", "--grid-hi", "3.5,5,1",
                         "--grid-shape", "2,1,2", "--ray-map", "16", "--out", "{dir}/edge"], None, 0, "cache ready: 4 locations"),
    ("5 edge-on info", ["info", "{dir}/edge"], None, 0, "layers [(0,)]"),
    # The cache the other cases use.
    ("main build", ["build", "{blend}", "--reflectors", "Mirror", *GRID], None, 0, "cache ready: 8 locations"),
    # 6. Resume rebuilds a damaged location file.
    ("6 damaged, resumed", ["build", "{blend}", "--reflectors", "Mirror", *GRID], "damage location", 0, "cache ready"),
    ("6 then used", ["render", "{blend}", "--out", "{dir}/six.png", "--resolution", "32x24"], None, 0, "wrote"),
    # 7. The manifest is checked against its own inputs hash.
    ("7 grid lo edited", ["info", "{cache}"], "edit grid lo", 2, "was edited"),
    ("7 grid shape edited", ["render", "{blend}", "--out", "{dir}/x.png"], "edit grid shape", 2, "was edited"),
    # 8. Manifests of the wrong types.
    *[(f"8 {what}", ["info", "{cache}"], f"manifest {what}", 2, words) for what, words in [
        ("locations an int", "locations must be a list"), ("locations strings", "locations[0] must be an object"),
        ("entry without file", "locations[0].file is missing"), ("box missing", "box is missing"),
        ("box a string", "box must be a list"), ("inputs missing", "inputs is missing"),
        ("nested 10^5 deep", "nests deeper than"), ("stats missing", "stats is missing"),
        ("layers garbage", "locations[0].layers"), ("shape overflow", "grid.shape[0] must be between 1 and")]],
    # 9. Crafted location files (the manifest made to agree).
    ("9 octree out of range", ["render", "{blend}", "--out", "{dir}/x.png"], "craft octree", 2, "oct_node point to children"),
    ("9 zip bomb", ["render", "{blend}", "--out", "{dir}/x.png"], "craft bomb", 2, "is compressed"),
    # 10. FIFOs are refused, not opened; a manifest without file sizes is refused.
    ("10 FIFO location", ["build", "{blend}", "--reflectors", "Mirror", *GRID], "fifo location", 2, "is a FIFO"),
    ("10 FIFO manifest", ["info", "{cache}"], "fifo manifest", 2, "is a FIFO"),
    ("10 no file_bytes", ["info", "{cache}"], "manifest no file_bytes", 2, "file_bytes is missing"),
    # 11. A second build of other settings refuses while one holds the folder.
    ("11 locked", ["build", "{blend}", "--reflectors", "Mirror", *GRID, "--ray-map", "24"], "lock", 2,
     "another build is writing into"),
    # 12. A full disk: one message.
    ("12 disk full", ["build", "{blend}", "--reflectors", "Mirror", *GRID], "disk full", 2, "the disk is full"),
    # 13. The free-disk check counts what is left to build.
    ("13 one location left", ["build", "{blend}", "--reflectors", "Mirror", *GRID], "little disk, one left", 0, "cache ready"),
    ("13 all left", ["build", "{blend}", "--reflectors", "Mirror", *GRID, "--out", "{dir}/big"], "little disk", 2,
     "need ~"),
    # 14. Bad render resolutions and outputs.
    ("14 0x0", ["render", "{blend}", "--out", "{dir}/x.png", "--resolution", "0x0"], None, 2, "--resolution must be WxH"),
    ("14 =-5x10", ["render", "{blend}", "--out", "{dir}/x.png", "--resolution=-5x10"], None, 2, "got -5x10"),
    ("14 -5x10", ["render", "{blend}", "--out", "{dir}/x.png", "--resolution", "-5x10"], None, 2, "got -5x10"),
    ("14 abc", ["render", "{blend}", "--out", "{dir}/x.png", "--resolution", "abc"], None, 2, "expected WxH"),
    ("14 out a folder", ["render", "{blend}", "--out", "{dir}"], None, 2, "is a folder; name the PNG file"),
    ("14 out nowhere", ["render", "{blend}", "--out", "{dir}/no/such/x.png"], None, 2, "does not exist"),
    # 15. Malformed shard manifests.
    *[(f"15 {what}", ["merge", "{dir}/farm"], f"shard {what}", 2, words) for what, words in [
        ("locations an int", "locations must be a list"), ("entry without file", "file is missing"),
        ("not JSON", "is not valid JSON"), ("of another shard", "holds locations of another shard")]],
    # 17. An empty --out.
    ("17 empty --out", ["build", "{blend}", "--reflectors", "Mirror", *GRID, "--out", ""], None, 2, "--out is empty"),
    # Usability: negative coordinates as written; the eye outside the sampling volume.
    ("negative coordinates", ["build", "{blend}", "--reflectors", "Mirror", "--grid-lo", "-5.2,-0.2,-0.6", "--grid-hi",
                              "-4.8,0.2,-0.2", "--grid-shape", "2,2,2", "--ray-map", "16", "--out", "{dir}/neg"], None, 0,
     "cache ready"),
    ("negative coordinates info", ["info", "{dir}/neg"], None, 0, "from [-5.2, -0.2, -0.6]"),
    ("outside the volume", ["render", "{blend}", "--camera", "FarCamera", "--out", "{dir}/far.png", "--resolution", "64x48"],
     None, 0, "warning: camera 'FarCamera' is outside the sampling volume by 2.4 m: reflections approximate"),
]

RUNNER = """
import contextlib, errno, hashlib, io, json, os, shutil, sys, traceback
sys.path[:0] = [{root!r}]
from pathlib import Path
import numpy as np
from addon import cli
from addon.core import build, cachefile
from addon.core.buildlock import BuildLock

folder, cases = Path(sys.argv[1]), json.loads(Path(sys.argv[2]).read_text())
cache = folder / "scene.reflmorph"


def manifest_edit(fn, path=None):
    path = path or cache / "manifest.json"
    m = json.loads(path.read_text())
    fn(m)
    path.write_text(json.dumps(m))


def entry0(m):
    return m["locations"][0]


def crafted(change):
    name = cache / "loc_000000.npz"
    with np.load(name) as z:
        a = {{k: z[k] for k in z.files}}
    meta = json.loads(str(a.pop("meta")))
    change(a)
    size, sha = cachefile.write_location(name, a, meta)
    manifest_edit(lambda m: entry0(m).update(file_bytes=size, sha256=sha))


def bomb():
    import zipfile
    name = cache / "loc_000000.npz"
    with zipfile.ZipFile(name) as z:
        members = {{i.filename: z.read(i) for i in z.infolist()}}
    members["p0_dir.npy"] = members["p0_dir.npy"][:128] + bytes(256 << 20)
    with zipfile.ZipFile(name, "w", zipfile.ZIP_DEFLATED) as z:
        for k, v in members.items():
            z.writestr(k, v)
    data = name.read_bytes()
    manifest_edit(lambda m: entry0(m).update(file_bytes=len(data), sha256=hashlib.sha256(data).hexdigest()))


def full(fd):
    raise OSError(errno.ENOSPC, "No space left on device")


MANIFESTS = {{
    "locations an int": lambda m: m.update(locations=3), "locations strings": lambda m: m.update(locations=["a", "b"]),
    "entry without file": lambda m: entry0(m).pop("file"), "box missing": lambda m: m.pop("box"),
    "box a string": lambda m: m.update(box="box"), "inputs missing": lambda m: m.pop("inputs"),
    "stats missing": lambda m: m.pop("stats"), "layers garbage": lambda m: entry0(m).update(layers=[["x", {{}}]]),
    "shape overflow": lambda m: m["grid"].update(shape=[2 ** 62, 2 ** 62, 4]), "no file_bytes": lambda m: entry0(m).pop("file_bytes"),
}}


@contextlib.contextmanager
def setup(what):
    what = what or ""
    saved = {{p.name: p.read_bytes() for p in cache.glob("*") if p.is_file()}} if cache.exists() else {{}}
    patches = []
    try:
        if what == "damage location":
            p = cache / "loc_000003.npz"
            data = bytearray(p.read_bytes())
            data[-3000] ^= 0xFF
            p.write_bytes(bytes(data))
            (cache / "manifest.json").unlink()
        elif what == "edit grid lo":
            manifest_edit(lambda m: m["grid"]["lo"].__setitem__(0, 4.7))
        elif what == "edit grid shape":
            manifest_edit(lambda m: m["grid"].update(shape=[2, 2, 3]))
        elif what.startswith("manifest "):
            key = what[len("manifest "):]
            if key == "nested 10^5 deep":
                (cache / "manifest.json").write_text("[" * 100000 + "]" * 100000)
            else:
                manifest_edit(MANIFESTS[key])
        elif what == "craft octree":
            crafted(lambda a: a.update(oct_node=np.where(a["oct_node"] >= 0, a["oct_node"] + 99999, a["oct_node"]).astype(np.int32)))
        elif what == "craft bomb":
            bomb()
        elif what == "fifo location":
            (cache / "loc_000000.npz").unlink()
            os.mkfifo(cache / "loc_000000.npz")
        elif what == "fifo manifest":
            (cache / "manifest.json").unlink()
            os.mkfifo(cache / "manifest.json")
        elif what == "lock":
            patches.append(BuildLock(cache, "0" * 64, "a test holding the lock").__enter__())
        elif what == "disk full":
            for k in (5, 6, 7):
                (cache / cachefile.location_name(k)).unlink()
            patches.append(("fsync", os.fsync))
            os.fsync = full
        elif what.startswith("little disk"):
            if what.endswith("one left"):
                (cache / "loc_000002.npz").unlink()
            per_location = build.estimate(build.Grid([4.8, -0.2, 0.2], [5.2, 0.2, 0.6], (2, 2, 2)),
                                          build.BuildSettings(ray_map=32), 1).disk_bytes // 8
            patches.append(("free_disk", build.free_disk))
            build.free_disk = lambda path: int(1.5 * per_location)
        elif what.startswith("shard "):
            key = what[len("shard "):]
            shard = folder / "farm" / "shard_001_of_002.json"
            shutil.copy(shard, folder / "shard.saved")
            if key == "not JSON":
                shard.write_text("{{not json")
            elif key == "of another shard":
                shutil.copy(folder / "farm" / "shard_000_of_002.json", shard)
            else:
                manifest_edit(MANIFESTS[key], shard)
        yield
    finally:
        for p in patches:
            if isinstance(p, BuildLock):
                p.__exit__(None, None, None)
            elif p[0] == "fsync":
                os.fsync = p[1]
            else:
                build.free_disk = p[1]
        if what.startswith("shard "):
            shutil.copy(folder / "shard.saved", folder / "farm" / "shard_001_of_002.json")
        elif what and what != "damage location":  # a resumed build's result is kept
            for p in list(cache.glob("*")):
                if p.name not in saved or not p.is_file():
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
            for name, data in saved.items():
                if not (cache / name).is_file() or (cache / name).read_bytes() != data:
                    (cache / name).unlink(missing_ok=True)
                    (cache / name).write_bytes(data)


unraisable = []
sys.unraisablehook = unraisable.append
results = {{}}
for label, argv, what in cases:
    out, err = io.StringIO(), io.StringIO()
    unraisable.clear()
    with setup(what), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = cli.main(argv)
        except SystemExit as e:
            rc = e.code
        except BaseException:
            rc = "traceback"
            traceback.print_exc()
    results[label] = {{"rc": rc, "stdout": out.getvalue(), "stderr": err.getvalue(),
                      "unraisable": [repr(u.exc_value) for u in unraisable]}}
print("RESULTS" + json.dumps(results))
"""


def _files(folder: Path):
    (folder / "text.blend").write_text("hello")
    (folder / "empty.blend").write_bytes(b"")
    (folder / "random.blend").write_bytes(bytes(range(256)) * 8)
    blend = (folder / "scene.blend").read_bytes()
    (folder / "truncated.blend").write_bytes(blend[: len(blend) // 2])
    (folder / "folder.blend").mkdir()


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    blend = folder / "scene.blend"
    scene = SCENE.format(tests=str(ROOT / "tests"), root=str(ROOT), blend=str(blend))
    subprocess.run([sys.executable, "-c", scene], check=True, capture_output=True, timeout=300)
    _files(folder)
    for i in range(2):  # a farm's shards, for merge
        subprocess.run([sys.executable, "-m", "addon", "build", str(blend), "--reflectors", "Mirror", *GRID, "--ray-map",
                        "16", "--shard", f"{i}/2", "--out", str(folder / "farm")], cwd=ROOT, check=True,
                       capture_output=True, timeout=300)
    fill = {"dir": str(folder), "blend": str(blend), "cache": str(folder / "scene.reflmorph")}
    cases = [(label, [a.format(**fill) for a in argv], what) for label, argv, what, _, _ in CASES]
    (folder / "cases.json").write_text(json.dumps(cases))
    r = subprocess.run([sys.executable, "-c", RUNNER.format(root=str(ROOT)), str(folder), str(folder / "cases.json")],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULTS")]
    assert line, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(line[0][len("RESULTS"):])


@pytest.mark.parametrize("label, expect_rc, words", [(c[0], c[3], c[4]) for c in CASES], ids=[c[0] for c in CASES])
def test_cli(results, label, expect_rc, words):
    r = results[label]
    assert "Traceback" not in r["stderr"] and r["rc"] != "traceback", r["stderr"]
    assert not r["unraisable"] and "Exception ignored" not in r["stderr"]
    assert r["rc"] == expect_rc, r
    if expect_rc == 2:
        lines = [x for x in r["stderr"].replace("\r", "\n").splitlines() if x.strip() and not x.lstrip()[0].isdigit()]
        assert len(lines) == 1 and lines[0].startswith("error: "), r["stderr"]
        assert words in lines[0], lines[0]
    else:
        assert words in r["stdout"] + r["stderr"], r
