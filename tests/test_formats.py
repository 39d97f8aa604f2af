"""The documented example files (docs/examples) are what the product reads and writes."""

import json
from pathlib import Path

import numpy as np

import circlecal
from circlecal.exports import rig_from_document
from circlecal.io import read_pixel_pairs
from circlecal.simulate.poses import pose_from_dict

EXAMPLES = Path(__file__).resolve().parents[1] / "docs" / "examples"


def test_every_example_file_loads():
    target = circlecal.load_target(EXAMPLES / "target.yaml")
    assert target.grid_shape == (5, 4) and target.layout == "asymmetric"
    cal = circlecal.Calibration.load(EXAMPLES / "camera.json")
    assert cal.camera.model == "radial2" and len(cal.camera.dist_opencv()) == 5
    assert np.all(np.isfinite(cal.projection_std(np.array([[320.0, 240.0]]))))
    assert circlecal.load_camera(EXAMPLES / "camera.json").size == (640, 480)
    for name in ("pose.json", "pose_lookat.json"):
        R, t = pose_from_dict(json.loads((EXAMPLES / name).read_text()))
        assert np.allclose(R.T @ R, np.eye(3)) and t[2] > 0
    rig = rig_from_document(json.loads((EXAMPLES / "rig.json").read_text()))
    pairs = read_pixel_pairs(EXAMPLES / "points.csv")
    located = rig.triangulate(pairs.left, pairs.right)
    assert located.points.shape == (3, 3) and pairs.lines == [2, 3, 4]
    det = json.loads((EXAMPLES / "detection.json").read_text())
    assert det["schema"] == "circlecal.detection/1" and len(det["circles"]) == len(target)


def test_the_detection_example_is_what_detect_writes_today():
    """The example is regenerated output, not hand-written: detecting its image again gives
    the same document."""
    det = json.loads((EXAMPLES / "detection.json").read_text())
    from circlecal.datasets import image_set

    image = image_set("boofcv-circle-asym")[0]
    target = circlecal.load_target(EXAMPLES / "target.yaml")
    again = circlecal.detect(image, target).to_document(target, image.name)
    assert [c["id"] for c in again["circles"]] == [c["id"] for c in det["circles"]]
    got = np.array([c["center_px"] for c in again["circles"]])
    want = np.array([c["center_px"] for c in det["circles"]])
    assert np.abs(got - want).max() < 1e-6
