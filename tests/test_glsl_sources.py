"""The GLSL files hold no numbers of their own beyond small structural ones (indices, halves):
every tolerance and constant comes from the core module that owns it (gpu/sources.py) or is a
shader's own named define, so a change is made in one place."""

import re
from pathlib import Path

GLSL = Path(__file__).resolve().parents[1] / "addon" / "blender" / "gpu" / "glsl"
# Array indices and face numbers, vec4 packing ([k / 4][k % 4]), a pixel's centre, a half step.
STRUCTURAL = {"0", "1", "2", "3", "4", "5", "0.0", "0.5", "1.0", "2.0"}


def test_no_bare_numbers_in_glsl():
    files = sorted(GLSL.glob("*.glsl"))
    assert len(files) > 20
    for path in files:
        code = re.sub(r"/\*.*?\*/", "", path.read_text(), flags=re.S)
        numbers = set(re.findall(r"(?<![\w.])\d+\.?\d*(?:[eE][-+]?\d+)?(?![\w.])", code))
        assert numbers <= STRUCTURAL, (path.name, numbers - STRUCTURAL)


def test_shared_constants_are_glsl_literals():
    from addon.blender.gpu import sources

    constants = sources.shared_constants()
    assert constants["ITERATIONS"] == "8" and constants["EDGE_TOLERANCE"] == "0.0001"
    assert constants["UNSEEN"].startswith("(-") and all(re.fullmatch(r"\(?-?[\d.e+-]+\)?", v) for v in constants.values())
    for module, name in sources.SHARED:
        assert any(name in p.read_text() for p in GLSL.glob("*.glsl")), f"{name} is shared but no GLSL uses it"
