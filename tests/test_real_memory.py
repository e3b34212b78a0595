"""What the raised gripper hides, remembered (issue 53): tags it covers, objects and targets under it,
the object it carries and the one it puts down; and the camera path as an eval mode."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from asciivla.core import ascii as A
from asciivla.core import sim
from asciivla.core.errors import InputError
from asciivla.core.scenes import generate_scene
from asciivla.real.pipeline import load_config, perceive
from asciivla.real.synthetic import SyntheticRig
from asciivla.real.workspace import WorkspaceError, find_tags, workspace_from_tags

CELL = 20  # canvas px per raster cell


@pytest.fixture(scope="module")
def rig():
    return SyntheticRig(seed=0)  # the pose `deploy --camera synthetic` uses


@pytest.fixture(scope="module")
def cfg(rig):
    return replace(load_config(), parallax=rig.true_parallax())


def _char(raster: str, x: float, y: float) -> str:
    return raster.split("\n")[int(y // CELL)][int(x // CELL)]


def _cells(raster: str, char: str, x: float, y: float, r: float) -> int:
    """Cells showing `char` within `r` canvas px of (x, y)."""
    cells = A.cells_from_raster(raster)
    want = A.CLASS_CHARS.index(char)
    ys, xs = np.nonzero(cells == want)
    return int(np.sum(np.hypot(xs * CELL + CELL / 2 - x, ys * CELL + CELL / 2 - y) <= r))


def test_a_tag_the_gripper_hides_is_taken_from_the_frame_before(rig, cfg):
    """Seed 13, the frames `deploy` refused: the raised gripper beside the top-right tag hides part of
    it, and the detector puts a corner past the fit tolerance (1.2 px) or finds no tag 1 at all. The
    frame before, whose other three tags show the camera has not moved, mends it."""
    scene = generate_scene(13, "simple")
    s0 = sim.initial_state(scene)
    rng = np.random.default_rng(3)
    before = perceive(rig.photo(scene, s0, rng), cfg)
    assert before.tags_from_prior == ()
    gone = rig.photo(scene, replace(s0, gripper=(1880.0, 60.0)), rng)  # tag 1 wholly under the gripper
    assert find_tags(gone, cfg.workspace)[1] is None
    with pytest.raises(WorkspaceError, match="tag 1"):
        workspace_from_tags(gone, cfg.workspace)
    _, tags, _, kept = workspace_from_tags(gone, cfg.workspace, before.tags)
    assert kept == ("top_right",) and np.array_equal(tags[1], before.tags[1])
    refused = 0
    for _ in range(6):  # MOVE(183,9) of seed 13: a corner of tag 1 lands 1.2-2 px off in most frames
        photo = rig.photo(scene, replace(s0, gripper=(1835.0, 95.0)), rng)
        try:
            perceive(photo, cfg)
        except WorkspaceError:
            refused += 1
            assert perceive(photo, cfg, prior=before).tags_from_prior == ("top_right",)
        else:
            assert perceive(photo, cfg, prior=before).gripper is not None
    assert refused >= 2, refused


def test_tags_that_moved_since_the_frame_before_are_still_refused(rig, cfg):
    """The frame before may stand in for one hidden tag only while the other three are where they were:
    a camera that moved is refused as ever."""
    scene = generate_scene(13, "simple")
    s0 = sim.initial_state(scene)
    rng = np.random.default_rng(4)
    before = perceive(rig.photo(scene, s0, rng), cfg)
    shifted = replace(before, tags=[q + 6.0 for q in before.tags])
    photo = rig.photo(scene, replace(s0, gripper=(1880.0, 60.0)), rng)
    with pytest.raises(WorkspaceError, match="tag 1"):
        perceive(photo, cfg, prior=shifted)


def _episode(scene):
    """The teacher-free path of seed 7's first clause: the gripper onto the blue ball, PICK, onto the
    green X, DROP, then away: the states and the GRIP that ran before each."""
    s = sim.initial_state(scene)
    ball = s.object_pos("blue")
    target = next(t for t in scene.targets if t.color == "green")
    out = [(s, None)]
    for action, grip in ((f"MOVE({round(ball[0] / 10)},{round(ball[1] / 10)})", None), ("GRIP(PICK)", "PICK"),
                         (f"MOVE({round(target.x / 10)},{round(target.y / 10)})", None), ("GRIP(DROP)", "DROP"),
                         (f"MOVE({round(s.gripper[0] // 10)},{round(s.gripper[1] // 10)})", None)):
        s, _ = sim.step(scene, s, action)
        out.append((s, grip))
    return out, ball, (target.x, target.y)


def test_objects_under_the_gripper_are_remembered_carried_and_put_down(rig, cfg):
    """Seed 7 simple ("Move the blue ball onto the green X"): the object under the gripper before the
    PICK is in the raster (it was `Objects: none` before), the carried object is drawn at the gripper,
    and the object released on the target is where it was dropped, under the gripper and after it left."""
    scene = generate_scene(7, "simple")
    states, ball, target = _episode(scene)
    rng = np.random.default_rng(7)
    prior, alone = None, []
    pers = []
    for st, grip in states:
        photo = rig.photo(scene, st, rng)
        alone.append(perceive(photo, cfg))
        prior = perceive(photo, cfg, prior=prior, grip=grip)
        pers.append(prior)
    on_ball, picked, carried_there, dropped, away = pers[1], pers[2], pers[3], pers[4], pers[5]
    assert states[2][0].held == "blue" and states[4][0].held is None
    assert _cells(on_ball.raster, "B", *ball, 25) >= 2, "the ball under the gripper is gone from the raster"
    assert _cells(on_ball.raster, "B", *ball, 25) > _cells(alone[1].raster, "B", *ball, 25)
    assert picked.held is not None and picked.held.color == "blue"
    assert _cells(carried_there.raster, "B", *target, 25) >= 2  # carried: drawn at the gripper
    assert _cells(carried_there.raster, "B", *ball, 25) == 0  # and no longer where it lay
    assert dropped.held is None and _cells(dropped.raster, "B", *target, 25) >= 2
    assert _cells(away.raster, "B", *target, 25) >= 2 and _char(away.raster, *ball) != "B"


def test_a_pick_on_a_target_lifts_nothing(rig, cfg):
    """A GRIP(PICK) over an X lifts no target off the remembered table (an X is no filled disk)."""
    scene = generate_scene(7, "simple")
    s0 = sim.initial_state(scene)
    target = next(t for t in scene.targets if t.color == "green")
    rng = np.random.default_rng(8)
    first = perceive(rig.photo(scene, s0, rng), cfg)
    s1, _ = sim.step(scene, s0, f"MOVE({round(target.x / 10)},{round(target.y / 10)})")
    there = perceive(rig.photo(scene, s1, rng), cfg, prior=first)
    s2, _ = sim.step(scene, s1, "GRIP(PICK)")
    after = perceive(rig.photo(scene, s2, rng), cfg, prior=there, grip="PICK")
    assert s2.held is None and after.held is None
    assert _cells(after.raster, "G", target.x, target.y, 40) >= 3


def test_eval_through_the_synthetic_camera_reports_the_camera_path(tmp_path, capsys):
    """`asciivla eval --camera synthetic`: the same metrics, named +camera, with perception's figures."""
    import json

    from asciivla.cli import eval_main
    from asciivla.evaluation.evaluate import cli_main

    out = tmp_path / "ev"
    with pytest.raises(InputError, match="no camera path"):
        cli_main(["--policy", "teacher", "--camera", "synthetic", "--out", str(out)])  # evaluation alone has none
    assert eval_main(["--policy", "teacher", "--split", "val", "--episodes-per-regime", "1", "--regimes", "simple",
                     "undefined", "--camera", "synthetic", "--shield", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["policy"] == "teacher+shield+camera" and m["camera"] == "synthetic"
    assert m["camera.frames"] >= 3 and m["camera.refused"] == 0
    assert m["camera.gripper_err_px.p95"] < 20.0 and m["camera.gripper_within_cell"] == 100.0
    assert m["per_regime.simple.success"] == 100.0
    rows = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert all("camera" in s for s in rows[0]["steps"])
    assert "camera path" in capsys.readouterr().out
