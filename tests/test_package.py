"""`make build`'s extension zip installs into a fresh Blender user folder and works there."""

import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = textwrap.dedent("""
    import sys, bpy, addon_utils
    zip_path, blend = sys.argv[-2], sys.argv[-1]
    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    name = "bl_ext.user_default.reflection_morphing"
    assert name in {m.__name__ for m in addon_utils.modules()}, "not installed"
    assert addon_utils.check(name)[1], "not enabled"
    assert hasattr(bpy.types, "REFLMORPH_OT_build_cache") and hasattr(bpy.types.Object, "reflmorph")
    import importlib
    importlib.import_module(name + ".blender.gpu.context").ensure_gpu()
    shaders = importlib.import_module(name + ".blender.gpu.shaders")
    shaders.reflected_blend(), shaders.morph_compute()  # the GLSL loads from the installed files
    core = importlib.import_module(name + ".core")
    assert "bl_ext" in core.__name__
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0)
    mirror = bpy.context.active_object
    mirror.reflmorph.reflector = True
    vol = bpy.data.objects.new("Volume", None)
    vol.empty_display_type = "CUBE"
    vol.location = (5, 0, 0)
    vol.scale = (0.2, 0.2, 0.2)
    bpy.context.scene.collection.objects.link(vol)
    s = bpy.context.scene.reflmorph
    s.volume, s.resolution, s.ray_map = vol, (2, 2, 2), 32
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    assert bpy.ops.reflmorph.build_cache() == {"FINISHED"}
    import glob, os
    python = "python%d.%d" % sys.version_info[:2]
    site = os.path.join(bpy.utils.user_resource("EXTENSIONS"), ".local", "lib", python, "site-packages")
    assert glob.glob(os.path.join(site, "embreex", "__init__.py")), "the bundled wheel was not installed"
    bpy.ops.preferences.addon_disable(module=name)
    assert not hasattr(bpy.types, "REFLMORPH_OT_build_cache")
    print("INSTALLED-OK")
""")


@pytest.mark.slow  # builds the extension and installs it into a fresh Blender: make test-slow
def test_built_zip_installs_and_runs(tmp_path):
    out = tmp_path / "dist"
    subprocess.run([sys.executable, str(ROOT / "tools" / "build_extension.py"), "--platforms", "linux-x64",
                    "--out", str(out)], check=True, capture_output=True)
    (zip_path,) = out.glob("reflection_morphing-*-linux_x64.zip")
    shipped = {Path(n).name for n in zipfile.ZipFile(zip_path).namelist() if n.endswith(".glsl")}
    assert shipped == {p.name for p in (ROOT / "addon" / "blender" / "gpu" / "glsl").glob("*.glsl")}  # the shaders' GLSL
    script = tmp_path / "install.py"
    script.write_text(SCRIPT)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    run = subprocess.run([sys.executable, str(script), str(zip_path), str(tmp_path / "scene.blend")],
                         env=env, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert "INSTALLED-OK" in run.stdout, run.stdout[-3000:] + run.stderr[-3000:]
    assert (tmp_path / "scene.reflmorph" / "manifest.json").exists()
