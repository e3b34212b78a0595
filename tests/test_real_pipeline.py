"""Perception pipeline on synthetic camera photos: each stage, then raster agreement with the simulator."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from asciivla.core import ascii as A
from asciivla.core.render import encode_scene
from asciivla.core.scenes import generate_scene
from asciivla.core.sim import initial_state
from asciivla.real import masks as mk
from asciivla.real.pipeline import gripper_cell, load_config, perceive, raster_agreement
from asciivla.real.synthetic import SyntheticRig, fit_parallax
from asciivla.real.workspace import PerceptionError, WorkspaceError, locate_tags

CASES = [(5, "simple"), (6, "complex"), (7, "blocked"), (8, "narrow"), (9, "undefined"), (10, "simple"), (11, "complex"), (12, "blocked")]


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def runs(cfg):
    """Perceive one photo per case, each from its own random camera pose, lighting and noise."""
    out = []
    for seed, regime in CASES:
        scene = generate_scene(seed, regime)
        state = initial_state(scene)
        rig = SyntheticRig(seed=seed)
        photo = rig.photo(scene, state)
        p = perceive(photo, replace(cfg, parallax=rig.true_parallax()))
        out.append((scene, state, rig, photo, p, encode_scene(scene, state)))
    return out


def _truth_agreement(perceived: str, truth: str) -> tuple[int, int]:
    a, b = A.cells_from_raster(perceived), A.cells_from_raster(truth)
    keep = b != A.BACKGROUND
    return int((a[keep] == b[keep]).sum()), int(keep.sum())


def test_raster_matches_simulator(runs):
    """>= 95% of the simulator's non-background cells match (pooled), every scene >= 90%."""
    hit = tot = 0
    for scene, state, _, _, p, truth in runs:
        h, n = _truth_agreement(p.raster, truth)
        assert h / n >= 0.90, (scene.seed, scene.regime, h / n)
        hit, tot = hit + h, tot + n
    assert hit / tot >= 0.95, hit / tot
    # false positives count too: agreement over cells non-background in either raster
    union = np.mean([raster_agreement(p.raster, truth) for *_, p, truth in runs])
    assert union >= 0.93, union


def test_gripper_within_one_cell(runs):
    for scene, state, _, _, p, truth in runs:
        pc, tc = gripper_cell(p.raster), gripper_cell(truth)
        assert pc is not None and tc is not None
        assert abs(pc[0] - tc[0]) <= 1 and abs(pc[1] - tc[1]) <= 1, (scene.seed, pc, tc)
        # the corrected centre itself, in canvas pixels (one raster cell is 20 px)
        assert np.hypot(*np.subtract(p.gripper.centre, state.gripper)) < 8.0


def test_parallax_is_real_and_corrected(cfg, runs):
    """Without the correction the gripper is seen far from where it is; the fitted model fixes it."""
    scene, state, rig, photo, _, _ = runs[0]
    raw = perceive(photo, cfg)  # no parallax model
    assert np.hypot(*np.subtract(raw.gripper.seen, state.gripper)) > 25.0
    model = fit_parallax(rig, scene, cfg, n=9)
    assert model.rms < 2.0  # canvas px, from detected centres
    fixed = perceive(photo, replace(cfg, parallax=model))
    assert np.hypot(*np.subtract(fixed.gripper.centre, state.gripper)) < 5.0


def test_missing_or_duplicate_tag_is_an_error(cfg, runs):
    _, _, rig, photo, p, _ = runs[0]
    corners, tags = locate_tags(photo, cfg.workspace)
    covered = photo.copy()
    quad = tags[2]
    c = quad.mean(axis=0)
    cv2.fillConvexPoly(covered, np.round(c + 1.3 * (quad - c)).astype(np.int32), (150, 142, 128))
    with pytest.raises(WorkspaceError, match="tag 2 .*not found"):
        perceive(covered, cfg)
    # a second copy of tag 0 elsewhere on the table
    x0, y0 = np.floor(tags[0].min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(tags[0].max(axis=0)).astype(int) + 4
    dup = photo.copy()
    patch = photo[y0:y1, x0:x1]
    dup[y0 + 300 : y1 + 300, x0 + 10 : x1 + 10] = patch
    with pytest.raises(WorkspaceError, match="tag 0 .*seen 2 times"):
        perceive(dup, cfg)
    assert issubclass(WorkspaceError, PerceptionError)


def test_color_masks_classify_nominal_palette(cfg):
    colors = {"red": (215, 45, 45), "green": (50, 175, 70), "blue": (50, 90, 215), "white": (240, 240, 240), "obstacle": (45, 45, 50)}
    img = np.zeros((200, 600, 3), np.uint8)
    img[:] = (128, 128, 120)
    for i, rgb in enumerate(colors.values()):
        img[50:150, 20 + 110 * i : 110 + 110 * i] = rgb
    img[160:190, 20:110] = (210, 185, 40)  # yellow obstacle
    m = mk.color_masks(img, cfg.masks)
    for i, name in enumerate(colors):
        region = m[name][50:150, 20 + 110 * i : 110 + 110 * i]
        assert region.all(), name
        others = [k for k in m if k != name]
        assert not any(m[k][50:150, 20 + 110 * i : 110 + 110 * i].any() for k in others), name
    assert m["obstacle"][160:190, 20:110].all()
    assert not any(v[5:45, :].any() for v in m.values())  # background is nothing


def test_a_dark_obstacle_tinted_blue_is_an_obstacle_not_a_blue_entity(cfg):
    """A black obstacle drawn with a cyan-blue tint ((34, 54, 58): a test scene's, after the scene's colour
    jitter) has the blue band's hue and nearly its saturation; on a dim, noisy photo part of it passed as
    blue, and the recomposed raster showed a blue object inside the obstacle (a phantom the controller
    then named). Dark is an obstacle whatever its hue."""
    img = np.zeros((120, 240, 3), np.uint8)
    img[:] = (128, 128, 120)
    img[20:100, 20:100] = (34, 54, 58)
    img[20:100, 60:100, 2] = 66  # bluer still: HSV (101, 124, 66), inside the blue band (hue 95-132, S >= 110, V >= 50)
    img[20:100, 140:220] = (50, 90, 215)  # a real blue object beside it
    m = mk.color_masks(img, cfg.masks)
    assert m["obstacle"][20:100, 20:100].all() and not m["blue"][20:100, 20:100].any()
    assert m["blue"][20:100, 140:220].all() and not m["obstacle"][20:100, 140:220].any()


def test_denoise_drops_speckle_keeps_entities(cfg):
    rng = np.random.default_rng(0)
    mask = rng.random((400, 400)) < 0.02  # salt noise
    cv2.circle(mask.view(np.uint8), (200, 200), 18, 1, -1)  # an object-sized disk
    clean = mk.denoise(mask, cfg.denoise)
    assert clean[190:210, 190:210].all()
    clean[170:231, 170:231] = False
    assert clean.sum() == 0


def test_gripper_detection_centre_radius_and_split(cfg):
    white = np.zeros((1080, 1920), np.uint8)
    cv2.circle(white, (700, 400), 45, 1, -1)
    white[395:405, 600:800] = 0  # a target stroke crossing the gripper
    cv2.circle(white, (1500, 900), 20, 1, -1)  # a smaller white blob
    g = mk.detect_gripper(white.astype(bool), cfg.denoise)
    assert np.hypot(g.seen[0] - 700, g.seen[1] - 400) < 1.0
    assert abs(g.radius_seen - 45) < 1.5
    assert mk.detect_gripper(np.zeros((100, 100), bool), cfg.denoise) is None


def test_perceive_debug_stages_and_cli(tmp_path, cfg, runs, capsys):
    from asciivla.real.cli import perceive_main

    _, _, _, photo, _, _ = runs[1]
    path = tmp_path / "photo.png"
    cv2.imwrite(str(path), photo[..., ::-1])
    assert perceive_main([str(path), "--debug", str(tmp_path / "dbg")]) == 0
    out = capsys.readouterr().out.rstrip("\n").split("\n")
    assert len(out) == 54 and all(len(line) == 96 for line in out)
    names = sorted(p.stem for p in (tmp_path / "dbg").glob("*.png"))
    assert names == ["1_raw", "2_undistorted", "3_workspace", "4_rgb_masks_raw", "5_rgb_masks_denoised", "6_white_mask", "7_obstacle_mask", "8_recomposed", "figure"]
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 128, np.uint8))
    assert perceive_main([str(blank)]) == 1
    assert "not found" in capsys.readouterr().err


def test_previous_frame_restores_obstacles_hidden_by_the_gripper(cfg):
    """Seed 10 undefined: the gripper, seen displaced towards the edge, hides an obstacle."""
    scene = generate_scene(10, "undefined")
    state = initial_state(scene)
    rig = SyntheticRig(seed=10)
    c = replace(cfg, parallax=rig.true_parallax())
    truth = encode_scene(scene, state)
    alone = perceive(rig.photo(scene, state), c)
    earlier = perceive(rig.photo(scene, replace(state, gripper=(900.0, 500.0))), c)  # gripper elsewhere
    helped = perceive(rig.photo(scene, state), c, prior=earlier)
    h0, n = _truth_agreement(alone.raster, truth)
    h1, _ = _truth_agreement(helped.raster, truth)
    assert h0 / n < 0.93 and h1 / n >= 0.95, (h0 / n, h1 / n)
