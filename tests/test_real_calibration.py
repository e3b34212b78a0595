"""Checkerboard calibration round trip through a synthetic distorted lens, then the full pipeline."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from asciivla.core.render import encode_scene
from asciivla.core.scenes import generate_scene
from asciivla.core.sim import initial_state
from asciivla.real.calibration import CalibrationError, CameraCalibration, calibrate_folder, calibrate_images, undistort
from asciivla.real.pipeline import gripper_cell, load_config, perceive, raster_agreement
from asciivla.real.synthetic import SyntheticConfig, SyntheticRig
from asciivla.real.workspace import WorkspaceError

DIST = (-0.25, 0.08, 0.0, 0.0, 0.0)  # strong barrel distortion


@pytest.fixture(scope="module")
def rig():
    return SyntheticRig(SyntheticConfig(dist=DIST), seed=3)


@pytest.fixture(scope="module")
def calib(rig):
    return calibrate_images(rig.checkerboard_views(12), (9, 6), 0.05)


def test_calibration_recovers_the_lens(rig, calib):
    assert calib.n_views == 12
    assert calib.rms < 0.3  # reprojection, px
    assert np.allclose(np.diag(calib.K)[:2], np.diag(rig.K)[:2], rtol=0.01)
    assert np.allclose(calib.K[:2, 2], rig.K[:2, 2], atol=3.0)
    # the recovered model undoes the distortion where the boards were seen (80% of the field)
    pts = np.array([[[x, y]] for x in (160, 640, 1120) for y in (120, 480, 840)], np.float32)
    true = cv2.undistortPoints(pts, rig.K, rig.dist, P=rig.K)
    est = cv2.undistortPoints(pts, calib.K, calib.dist, P=calib.K)
    assert np.abs(true - est).max() < 2.5  # of corrections up to ~70 px


def test_calibrated_pipeline_matches_simulator(rig, calib):
    cfg = load_config()
    scene = generate_scene(7, "complex")
    state = initial_state(scene)
    photo = rig.photo(scene, state)
    truth = encode_scene(scene, state)
    p = perceive(photo, replace(cfg, calibration=calib, parallax=rig.true_parallax()))
    assert raster_agreement(p.raster, truth) >= 0.95
    pc, tc = gripper_cell(p.raster), gripper_cell(truth)
    assert abs(pc[0] - tc[0]) <= 1 and abs(pc[1] - tc[1]) <= 1
    # without undistortion the same photo is refused (its bent tags fail the geometry check) or much
    # worse: the step matters; any other exception is a failure
    try:
        bad = raster_agreement(perceive(photo, replace(cfg, parallax=rig.true_parallax())).raster, truth)
    except WorkspaceError as e:
        assert str(e).startswith("workspace tags: ")
        bad = 0.0
    assert bad < 0.85


def test_json_round_trip_and_folder(tmp_path, rig, calib):
    calib.save(tmp_path / "camera.json")
    back = CameraCalibration.load(tmp_path / "camera.json")
    assert np.allclose(back.K, calib.K) and np.allclose(back.dist, calib.dist) and back.image_size == calib.image_size
    img = np.zeros((960, 1280, 3), np.uint8)
    assert undistort(img, back).shape == img.shape
    with pytest.raises(CalibrationError, match="calibration is for"):
        undistort(np.zeros((10, 10, 3), np.uint8), back)
    for i, v in enumerate(rig.checkerboard_views(6, rng=np.random.default_rng(5))):
        cv2.imwrite(str(tmp_path / f"v{i}.png"), v)
    assert calibrate_folder(tmp_path, (9, 6), 0.05).n_views == 6
    (tmp_path / "bad").mkdir()
    cv2.imwrite(str(tmp_path / "bad" / "x.png"), np.full((100, 100), 128, np.uint8))
    with pytest.raises(CalibrationError, match="found in 0 of 1"):
        calibrate_folder(tmp_path / "bad")


def test_calibrate_cli(tmp_path, rig, capsys):
    from asciivla.real.cli import calibrate_main

    for i, v in enumerate(rig.checkerboard_views(6, rng=np.random.default_rng(6))):
        cv2.imwrite(str(tmp_path / f"v{i}.png"), v)
    out = tmp_path / "cam.json"
    assert calibrate_main(["camera", str(tmp_path), "--out", str(out), "--square-mm", "50"]) == 0
    assert "reprojection RMS" in capsys.readouterr().out
    assert CameraCalibration.load(out).n_views == 6
