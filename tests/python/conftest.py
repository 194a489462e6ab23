"""Shared fixtures for the Python tests: repository paths and the robot models of the peers."""

import pathlib
import sysconfig

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
ICUB_URDF = ROOT / "assets" / "icub" / "model.urdf"


def panda_urdf() -> pathlib.Path:
    """The Franka Panda URDF shipped by example-robot-data (a data-only wheel under cmeel.prefix)."""
    base = pathlib.Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data"
    path = base / "robots" / "panda_description" / "urdf" / "panda.urdf"
    if not path.exists():
        pytest.fail(f"example-robot-data is not installed where expected: {path}")
    return path


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT
