"""configs/robots ships its URDFs as published: byte for byte the files of the
``example-robot-data`` package (when installed: ``pip install ".[robots]"``)."""

from __future__ import annotations

import hashlib

import pytest

from .conftest import CONFIGS

ROBOTS = CONFIGS / "robots"
PUBLISHED = {
    "panda.urdf": ("robots/panda_description/urdf/panda.urdf",
                   "63792d2679f22c4e41cda2c4d9d903644e628970ad0656b9eec8485113941555"),
    "ur5_robot.urdf": ("robots/ur_description/urdf/ur5_robot.urdf",
                       "cede880fc2a987ef9dd23bbcda3e0ad1e7b1df8b58d638d100cfbff8ebc806cb"),
    "xarm7.urdf": ("robots/xarm_description/urdf/xarm7.urdf",
                   "fa967d080d05b53e2171499fc0a77dc7d51bf5d2992c0334eb0e886faa5a04a1"),
}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_the_shipped_urdf_is_the_one_the_readme_names(name):
    digest = hashlib.sha256((ROBOTS / name).read_bytes()).hexdigest()
    assert digest == PUBLISHED[name][1]
    assert PUBLISHED[name][1] in (ROBOTS / "README.md").read_text()


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_the_shipped_urdf_is_the_published_file(name):
    metadata = pytest.importorskip("importlib.metadata")
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip('example-robot-data not installed (pip install ".[robots]")')
    published = dist.locate_file(f"cmeel.prefix/share/example-robot-data/{PUBLISHED[name][0]}")
    assert (ROBOTS / name).read_bytes() == published.read_bytes()
