"""The shaders' GLSL: the files of glsl/ (one per family of functions, and each stage's main),
the layouts' declarations (core.gpu_layout) and the numbers the GLSL shares with numpy,
defined under their names in the core modules that own them.

A constant added to the method is one more entry in SHARED; a shader reads it by that name.
"""

from __future__ import annotations

from importlib import resources

from ...core import gpu_data, grid, morph, projection, raymap, subdivision

# (module, name) of every number the GLSL shares with numpy.
SHARED = (
    (projection, "ITERATIONS"), (projection, "TRUST_PIXELS"), (projection, "CONVERGED_PIXELS"),
    (projection, "RESIDUAL_PIXELS"), (projection, "SETTLED_SPACINGS"), (projection, "SETTLE_DAMPING"),
    (projection, "SETTLE_GRAZING"), (projection, "EDGE_TOLERANCE"), (raymap, "IN_FRONT"),
    (morph, "MIN_WEIGHT"), (morph, "POLISH_WEIGHT"), (morph, "FULL_WEIGHT"), (morph, "NEGLIGIBLE_WEIGHT"),
    (subdivision, "STRADDLE_PIXELS"), (gpu_data, "SEED_GRID"), (gpu_data, "SEED_STEP_PIXELS"),
    (gpu_data, "SEED_SOLVED"), (gpu_data, "SEED_NONE"), (gpu_data, "UNSEEN"), (gpu_data, "SETTLED"),
    (grid, "CELL_CORNERS"),
)


def read(name: str) -> str:
    """glsl/<name>.glsl (inside the extension: importlib.resources finds it in a zip too)."""
    return (resources.files(__package__) / "glsl" / f"{name}.glsl").read_text(encoding="utf-8")


def literal(value) -> str:
    """A Python number as a GLSL literal: ints stay ints, floats keep a decimal point or exponent."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{value!r} is no number for GLSL")
    text = str(value) if isinstance(value, int) else repr(float(value))
    return f"({text})" if text.startswith("-") else text


def shared_constants() -> dict[str, str]:
    """SHARED's current values, as GLSL literals."""
    return {name: literal(getattr(module, name)) for module, name in SHARED}


def define(info, constants: dict[str, str] | None = None, **own):
    """Define the shared constants (``constants`` in place of shared_constants(), e.g. to test a
    changed one) and a shader's own numbers on a GPUShaderCreateInfo."""
    for name, value in {**(constants or shared_constants()), **{k: literal(v) for k, v in own.items()}}.items():
        info.define(name, value)


def compose(*names: str, records=()) -> str:
    """The GLSL of layouts (core.gpu_layout TexelRecords), then glsl files, in order."""
    return "\n".join([r.glsl() for r in records] + [read(n) for n in names])
