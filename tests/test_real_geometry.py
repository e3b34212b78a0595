"""Tags that disagree with the configured geometry are refused, in words that say what is off."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from asciivla.core.scenes import generate_scene
from asciivla.core.sim import initial_state
from asciivla.real.pipeline import load_config, perceive
from asciivla.real.synthetic import SyntheticConfig, SyntheticRig
from asciivla.real.workspace import WorkspaceError, check_tags, locate_tags, workspace_homography

SEED = 5
MARGIN_M = 0.02  # the synthetic tags' white margin (a quarter of the 8 cm black square)


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def _photo(seed: int = SEED, **rig) -> np.ndarray:
    scene = generate_scene(seed, "simple")
    return SyntheticRig(SyntheticConfig(**rig), seed=seed).photo(scene, initial_state(scene))


def _check(photo: np.ndarray, cfg) -> None:
    corners, tags = locate_tags(photo, cfg.workspace)
    check_tags(corners, tags, workspace_homography(corners, tags, cfg.workspace), cfg.workspace)


def test_legitimate_poses_pass(cfg):
    """Camera poses, lighting and noise the rig draws (seeds the perception tests do not use)."""
    for seed in range(20, 32):
        _check(_photo(seed), cfg)


@pytest.mark.parametrize("size_m, word", [(0.10, "larger"), (0.06, "smaller")])
def test_wrong_tag_size_is_refused(cfg, size_m, word):
    with pytest.raises(WorkspaceError, match=rf"all four tags are 2\d(-2\d)?% {word} than the configured 8 cm relative to the 144 x 81 cm workspace"):
        perceive(_photo(tag_size_m=size_m), cfg)


@pytest.mark.parametrize("gaps", [(MARGIN_M,) * 4, (0.0, 0.0, MARGIN_M, 0.0)], ids=["all", "tag2"])
def test_white_margin_on_the_corner_is_refused(cfg, gaps):
    with pytest.raises(WorkspaceError, match=r"do not fit the configured layout: tag \d .* px from where it belongs.*white margin") as e:
        perceive(_photo(tag_gap_m=gaps), cfg)
    if gaps.count(0.0) == 3:
        assert "tag 2 (bottom_right)" in str(e.value)


def _exact_tags(rig: SyntheticRig, turn_deg: float = 0.0, stretch: float = 1.0) -> tuple[np.ndarray, list[np.ndarray]]:
    """Noise-free image corners of the four tags as placed; tag 1 turned about its touching corner,
    tag 3 stretched along x."""
    W, H, s = 1.44, 0.81, 0.08
    quads = [
        [(-s, -s), (0, -s), (0, 0), (-s, 0)],
        [(W, -s), (W + s, -s), (W + s, 0), (W, 0)],
        [(W, H), (W + s, H), (W + s, H + s), (W, H + s)],
        [(-s * stretch, H), (0, H), (0, H + s), (-s * stretch, H + s)],
    ]
    a = math.radians(turn_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    quads[1] = [np.array([W, 0]) + rot @ np.subtract(p, (W, 0)) for p in quads[1]]
    Hw = rig.plane_homography(0.0)
    tags = [cv2.perspectiveTransform(np.array(q, float).reshape(1, 4, 2), Hw)[0] for q in quads]
    touching = np.array([tags[0][2], tags[1][3], tags[2][0], tags[3][1]])
    return touching, tags


@pytest.mark.parametrize(
    "turn_deg, stretch, match",
    [(0.0, 1.0, None), (10.0, 1.0, r"tag 1 \(top_right\) is turned 10\.0 deg"), (0.0, 1.3, r"tag 3 \(bottom_left\) is not square: sides 8\.0-10\.4 cm")],
)
def test_quad_shape_and_orientation(cfg, turn_deg, stretch, match):
    corners, tags = _exact_tags(SyntheticRig(seed=SEED), turn_deg, stretch)
    H = workspace_homography(corners, tags, cfg.workspace)
    if match is None:
        check_tags(corners, tags, H, cfg.workspace)
    else:
        with pytest.raises(WorkspaceError, match=match):
            check_tags(corners, tags, H, cfg.workspace)


def test_configured_size_is_what_is_checked(cfg):
    """The same 8 cm photo, configured as 10 cm tags, is refused; configured right, it perceives."""
    photo = _photo()
    wrong = replace(cfg, workspace=replace(cfg.workspace, tag_size_cm=10.0))
    with pytest.raises(WorkspaceError, match=r"all four tags are 2\d(-2\d)?% smaller than the configured 10 cm"):
        perceive(photo, wrong)
    assert len(perceive(photo, cfg).raster.split("\n")) == 54


def test_perceive_cli_refuses_in_one_line(tmp_path, capsys):
    from asciivla.real.cli import perceive_main

    path = tmp_path / "margin.png"
    cv2.imwrite(str(path), _photo(tag_gap_m=(MARGIN_M,) * 4)[..., ::-1])
    assert perceive_main([str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().split("\n")
    assert len(lines) == 1 and lines[0].startswith("asciivla perceive: workspace tags do not fit the configured layout")
