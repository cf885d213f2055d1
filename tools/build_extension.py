"""`make build`: the installable extension zips, one per platform, with the embreex wheels.

Stages the add-on package with the manifest and the wheels, then runs Blender's own extension
builder (``blender_ext.py`` from the bpy module: the same code as ``blender --command extension
build``). Needs no bpy import and no running Blender.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


# Wheel platform tags of each Blender platform.
PLATFORM_TAGS = {"linux-x64": "manylinux", "windows-x64": "win_amd64", "macos-x64": "macosx_13_0_x86_64",
                 "macos-arm64": "macosx_13_0_arm64"}


def wheel_names(platforms=None) -> list[str]:
    text = (ROOT / "blender_manifest.toml").read_text()
    names = re.findall(r'"\./wheels/([^"]+\.whl)"', text)
    if platforms is None:
        return names
    return [n for n in names if any(PLATFORM_TAGS[p] in n for p in platforms)]


def staged_manifest(platforms) -> str:
    """The manifest, narrowed to some platforms and their wheels."""
    text = (ROOT / "blender_manifest.toml").read_text()
    if platforms is None:
        return text
    text = re.sub(r"platforms = \[[^\]]*\]", "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]", text)
    keep = set(wheel_names(platforms))
    return "\n".join(line for line in text.splitlines()
                     if not (line.strip().startswith('"./wheels/') and line.split("/")[-1].rstrip('",') not in keep)) + "\n"


def fetch_wheels(folder: Path, platforms=None):
    """Download the manifest's wheels that are missing (pip, no dependencies)."""
    folder.mkdir(exist_ok=True)
    for name in wheel_names(platforms):
        if (folder / name).exists():
            continue
        dist, version, py, _, plat = re.match(r"([^-]+)-([^-]+)-(cp\d+)-(cp\d+)-(.+)\.whl", name).groups()
        plats = plat.split(".")
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", "--only-binary=:all:",
               "--python-version", f"{py[2]}.{py[3:]}", "--dest", str(folder), f"{dist}=={version}"]
        for p in plats:
            cmd += ["--platform", p]
        subprocess.run(cmd, check=True)
        if not (folder / name).exists():
            raise SystemExit(f"pip did not produce {name}")


def builder() -> Path:
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("the bpy module is needed for Blender's extension builder: run make setup")
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise SystemExit("blender_ext.py not found in the bpy module")
    return found[-1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--platforms", help=f"comma-separated subset of {', '.join(PLATFORM_TAGS)} (default: all)")
    p.add_argument("--out", default=str(ROOT / "dist"), help="output folder")
    args = p.parse_args(argv)
    platforms = args.platforms.split(",") if args.platforms else None
    wheels = ROOT / "wheels"
    fetch_wheels(wheels, platforms)
    out = Path(args.out)
    stage = out.parent / (out.name + ".stage")
    shutil.rmtree(stage, ignore_errors=True)
    shutil.copytree(ROOT / "addon", stage, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    (stage / "blender_manifest.toml").write_text(staged_manifest(platforms))
    (stage / "wheels").mkdir()
    for name in wheel_names(platforms):
        shutil.copy(wheels / name, stage / "wheels" / name)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    subprocess.run([sys.executable, str(builder()), "build", "--source-dir", str(stage), "--output-dir", str(out),
                    "--split-platforms"], check=True)
    shutil.rmtree(stage)
    for z in sorted(out.glob("*.zip")):
        print(f"{z}  {z.stat().st_size / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
