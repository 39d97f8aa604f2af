"""Shared fixtures. The real photos ship with circlecal (circlecal/data), so the tests that
read them run on every clone."""

import sys
from pathlib import Path

import numpy as np
import pytest

from circlecal.camera import CameraModel
from circlecal.datasets import DATA_DIR

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/helpers.py


@pytest.fixture
def shared_data() -> Path:
    """The shipped real images (``circlecal/data``)."""
    return DATA_DIR


@pytest.fixture
def brown_camera() -> CameraModel:
    """The calibration issue's camera: 1280x960, fx = fy = 1200, Brown-Conrady distortion."""
    return CameraModel(1280, 960, 1200.0, 1200.0, 640.5, 480.5, 0.0,
                       np.array([-0.25, 0.1, 0.001, -0.0005, 0.0]))


@pytest.fixture
def rational_camera() -> CameraModel:
    return CameraModel(1280, 960, 1100.0, 1105.0, 630.2, 470.9, 0.0,
                       np.array([-0.3, 0.12, 0.0008, -0.0006, -0.02, 0.05, 0.01, 0.002]),
                       model="rational8")


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory):
    """One `circlecal demo` per test session, shared by every test that reads it: the output
    folder and what the command printed."""
    import contextlib
    import io

    from circlecal.cli import main

    out = tmp_path_factory.mktemp("demo")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["demo", "--out", str(out), "--quiet"]) == 0
    return out, printed.getvalue()
