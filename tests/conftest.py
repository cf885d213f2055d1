import sys
from pathlib import Path

import pytest

# Tests import the add-on package and the validation tools from the checkout.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from addon.core import BuildSettings, build_cache  # noqa: E402
from validation.scenes import SphereScene  # noqa: E402


@pytest.fixture(scope="session")
def sphere_scene():
    return SphereScene()


@pytest.fixture(scope="session")
def sphere_cache(tmp_path_factory, sphere_scene):
    """The accuracy targets' setting: unit sphere, eyes ~5 away, 3^3 locations 0.5 apart."""
    s = sphere_scene
    return build_cache([s.mirror()], [], s.grid(), BuildSettings(), tmp_path_factory.mktemp("c") / "sphere.reflmorph",
                       box=s.box)
