"""Shared fixtures. Tests that need ../shared/data skip cleanly when it is absent."""

from pathlib import Path

import numpy as np
import pytest

from circlecal.camera import CameraModel

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED_DATA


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
