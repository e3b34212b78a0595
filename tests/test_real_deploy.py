"""The closed loop: synthetic camera -> perception -> policy -> sim robot, and its safety stops."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
import yaml

from asciivla.core.scenes import generate_scene
from asciivla.core.sim import initial_state
from asciivla.real.camera import CameraConfig, CameraError, FolderCamera, SyntheticCamera, VideoCamera, open_camera
from asciivla.real.deploy import DeployConfig, run_deploy
from asciivla.real.robot import FlexivRobot, RobotConfig, RobotUnavailable, ROS2Robot, SimRobot
from asciivla.real.synthetic import SyntheticConfig, SyntheticRig


def _config(tmp_path, seed: int):
    """A perception YAML whose parallax model is the synthetic rig's (what a user fits once)."""
    SyntheticRig(seed=seed).true_parallax().save(tmp_path / "parallax.json")
    (tmp_path / "real.yaml").write_text(yaml.safe_dump({"format_version": 1, "parallax": "parallax.json"}))
    return tmp_path / "real.yaml"


def _cfg(tmp_path, seed=8, regime="simple", **kw):
    return DeployConfig(camera="synthetic", robot="sim", policy="teacher", config=_config(tmp_path, seed), log_dir=tmp_path / "run", seed=seed, regime=regime, **kw)


def _robot_and_camera(cfg):
    robot = SimRobot(generate_scene(cfg.seed, cfg.regime))
    return robot, SyntheticCamera(robot, seed=cfg.seed)


def test_teacher_completes_a_pick_and_place_episode(tmp_path):
    cfg = _cfg(tmp_path)  # seed 8: put the red object on the red target
    robot, cam = _robot_and_camera(cfg)
    res = run_deploy(cfg, camera=cam, robot=robot, log=lambda *_: None)
    assert res.stop == "episode_over" and res.outcome == "success"
    assert "GRIP(PICK)" in res.actions and "GRIP(DROP)" in res.actions
    steps = [json.loads(line) for line in (tmp_path / "run" / "steps.jsonl").read_text().splitlines()]
    assert len(steps) == res.steps
    assert all(s["event"] == "executed" and len(s["raster"].split("\n")) == 54 and s["raw"] for s in steps)
    assert len(list((tmp_path / "run" / "frames").glob("*_camera.jpg"))) == res.steps
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["outcome"] == "success"


def test_unreachable_scene_is_declared(tmp_path):
    cfg = _cfg(tmp_path, seed=7, regime="blocked")
    robot, cam = _robot_and_camera(cfg)
    res = run_deploy(cfg, camera=cam, robot=robot, log=lambda *_: None)
    assert (res.stop, res.outcome, res.steps, res.actions) == ("unreachable", "success", 1, ["UNREACHABLE(BLOCKED)"])
    assert robot.state.gripper == initial_state(robot.scene).gripper  # declared at the first step, no motion


class _BlankCamera:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        pass

    def read(self):
        return np.full((480, 640, 3), 128, np.uint8)


def test_perception_failure_stops_before_any_motion(tmp_path):
    cfg = _cfg(tmp_path)
    robot = SimRobot(generate_scene(8))
    res = run_deploy(cfg, camera=_BlankCamera(), robot=robot, log=lambda *_: None)
    assert res.stop == "perception_failure" and robot.results == [] and res.steps == 0
    assert "perception_failure" in (tmp_path / "run" / "steps.jsonl").read_text()


def test_misplaced_tags_stop_before_any_motion(tmp_path):
    """Tags set off their corners by the white margin: the frame is refused, the robot never moves."""
    cfg = _cfg(tmp_path)
    robot = SimRobot(generate_scene(cfg.seed, cfg.regime))
    cam = SyntheticCamera(robot, rig=SyntheticRig(SyntheticConfig(tag_gap_m=(0.02,) * 4), seed=cfg.seed))
    res = run_deploy(cfg, camera=cam, robot=robot, log=lambda *_: None)
    assert res.stop == "perception_failure" and res.steps == 0 and res.actions == []
    assert robot.results == [] and robot.state.gripper == initial_state(robot.scene).gripper
    assert "do not fit the configured layout" in (tmp_path / "run" / "steps.jsonl").read_text()


class _Scripted:
    def __init__(self, actions):
        self.actions = list(actions)

    def act(self, batch):
        return [self.actions.pop(0)]


@pytest.mark.parametrize(
    "actions, kw, stop, moved",
    [
        (["MOVE(5,5)"], dict(confirm=True), "declined", 0),  # the operator says no
        (["MOVE(100,50)", "hello"], {}, "invalid_action", 1),
        (["MOVE(1,50)"], dict(margin_cells=3), "out_of_bounds", 0),
        (["MOVE(100,50)"] * 3, dict(horizon=3), "horizon", 3),
        (["MOVE(100,50)"] * 2, dict(dry_run=True, horizon=2), "horizon", 0),
    ],
)
def test_safety_stops(tmp_path, actions, kw, stop, moved):
    cfg = _cfg(tmp_path, seed=6, **kw)
    robot, cam = _robot_and_camera(cfg)
    res = run_deploy(cfg, camera=cam, robot=robot, policy=_Scripted(actions), input_fn=lambda _: "n", log=lambda *_: None)
    assert res.stop == stop
    assert len(robot.results) == moved


def test_ctrl_c_stops_the_robot(tmp_path):
    cfg = _cfg(tmp_path, seed=6)
    robot, cam = _robot_and_camera(cfg)

    class Interrupt:
        def act(self, batch):
            raise KeyboardInterrupt

    res = run_deploy(cfg, camera=cam, robot=robot, policy=Interrupt(), log=lambda *_: None)
    assert res.stop == "interrupted" and robot.results == []


def test_folder_and_video_cameras_replay(tmp_path):
    frames = [np.full((60, 80, 3), v, np.uint8) for v in (10, 120, 240)]
    for i, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"{i:03d}.png"), f)
    with open_camera(CameraConfig(str(tmp_path))) as cam:
        assert isinstance(cam, FolderCamera)
        assert [int(cam.read()[0, 0, 0]) for _ in range(3)] == [10, 120, 240]
        with pytest.raises(CameraError, match="end of image folder"):
            cam.read()
    video = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5, (80, 60))
    for f in frames:
        w.write(f)
    w.release()
    with open_camera(CameraConfig(str(video), loop=True)) as cam:
        assert isinstance(cam, VideoCamera)
        got = [cam.read() for _ in range(4)]  # the fourth frame loops back to the first
        assert got[0].shape == (60, 80, 3) and abs(int(got[3].mean()) - int(got[0].mean())) < 5
    with pytest.raises(CameraError, match="not a device index"):
        open_camera(CameraConfig(str(tmp_path / "nothing.xyz")))
    with pytest.raises(CameraError, match="needs the simulated robot"):
        open_camera(CameraConfig("synthetic"))


def test_hardware_adapters_fail_clearly_without_their_libraries():
    try:
        import rclpy  # noqa: F401
    except ImportError:
        with pytest.raises(RobotUnavailable, match="rclpy"):
            ROS2Robot(RobotConfig()).connect()
    try:
        import flexivrdk  # noqa: F401
    except ImportError:
        with pytest.raises(RobotUnavailable, match="flexivrdk"):
            with FlexivRobot(RobotConfig(flexiv_serial="Rizon4-000000")):
                pass


def test_deploy_cli_smoke(tmp_path, capsys):
    from asciivla.real.cli import deploy_main

    cfg = _config(tmp_path, 3)
    rc = deploy_main(["--robot", "sim", "--camera", "synthetic", "--policy", "teacher", "--seed", "3", "--config", str(cfg), "--log-dir", str(tmp_path / "cli"), "--no-save-frames"])
    assert rc == 0
    assert "outcome: success" in capsys.readouterr().out
    assert deploy_main(["--robot", "flexiv", "--camera", str(tmp_path), "--instruction", "go", "--log-dir", str(tmp_path / "fx")]) == 2
    assert "flexivrdk" in capsys.readouterr().err
    for bad, why in (("   ", "the instruction is empty"), ("go " * 300, "past the prompt's room")):
        assert deploy_main(["--robot", "sim", "--camera", "synthetic", "--policy", "teacher", "--instruction", bad,
                            "--log-dir", str(tmp_path / "i")]) == 2
        assert why in capsys.readouterr().err
    assert not (tmp_path / "i").exists()
    for bad in ("0", "-1", "nan"):
        assert deploy_main(["--camera-timeout-s", bad, "--log-dir", str(tmp_path / "t")]) == 2
        assert "--camera-timeout-s must be > 0" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


def test_shielded_teacher_still_completes_on_the_perceived_raster(tmp_path):
    cfg = _cfg(tmp_path, shield=True)
    robot, cam = _robot_and_camera(cfg)
    res = run_deploy(cfg, camera=cam, robot=robot, log=lambda *_: None)
    assert res.stop == "episode_over" and res.outcome == "success"
    steps = [json.loads(line) for line in (res.log_dir / "steps.jsonl").read_text().splitlines()]
    assert all("shield" in s for s in steps if "raw" in s)


@pytest.mark.parametrize("shield", [None, True, False])  # None: DeployConfig's default (the shield on)
def test_shield_stops_a_move_into_an_obstacle_before_any_motion(tmp_path, shield):
    from asciivla.core.scene import px_to_grid

    cfg = _cfg(tmp_path, seed=6, regime="complex", **({} if shield is None else {"shield": shield}))
    robot, cam = _robot_and_camera(cfg)
    solid = next(o for o in robot.scene.obstacles if o.kind in ("rect", "circle", "ellipse") and min(o.w, o.h) >= 40)
    gx, gy = px_to_grid(solid.x, solid.y)
    res = run_deploy(cfg, camera=cam, robot=robot, policy=_Scripted([f"MOVE({gx},{gy})"]), log=lambda *_: None)
    last = json.loads((res.log_dir / "steps.jsonl").read_text().splitlines()[-1])
    if shield is False:  # --no-shield: the move runs, into the obstacle
        assert len(robot.results) == 1 and res.stop != "shield_stop" and "shield" not in last
        return
    assert res.stop == "shield_stop" and robot.results == []
    assert last["event"] == "shield_stop" and last["shield"]["kind"] == "stop"


def test_deploy_cli_has_the_shield_on_unless_told_otherwise():
    from asciivla.core.cli_args import parse_args
    from asciivla.real.deploy import DeployConfig

    assert parse_args(DeployConfig, [], "deploy").shield is True
    assert parse_args(DeployConfig, ["--no-shield"], "deploy").shield is False


class _RepeatsWithCandidates(_Scripted):
    """Says the same MOVE every step; offers a MOVE far away as its next candidate."""

    def alternatives(self, batch, avoid, accept):
        return [next((c for c in ("GRIP(PICK)", "MOVE(60,60)") if ok(c)), None) for ok in accept]


@pytest.mark.parametrize("guard", [False, True])
def test_deploy_guard_replaces_a_move_repeated_from_the_same_place(tmp_path, guard):
    cfg = _cfg(tmp_path, seed=6, horizon=3, shield=False, guard=guard)
    robot, cam = _robot_and_camera(cfg)
    said = []
    res = run_deploy(cfg, camera=cam, robot=robot, policy=_RepeatsWithCandidates(["MOVE(100,50)"] * 3),
                     log=said.append)
    steps = [json.loads(line) for line in (res.log_dir / "steps.jsonl").read_text().splitlines()]
    guarded = [s for s in steps if "guard" in s]
    if not guard:  # the default: the same MOVE runs three times
        assert guarded == [] and [s["action"] for s in steps] == ["MOVE(100,50)"] * 3
        return
    # step 0 from the start, step 1 from (100,50): both new places; step 2 repeats MOVE(100,50) from there
    assert [s["action"] for s in steps] == ["MOVE(100,50)", "MOVE(100,50)", "MOVE(60,60)"]
    assert guarded[0]["t"] == 2 and guarded[0]["guard"]["proposed"] == "MOVE(100,50)"
    assert any("guard: MOVE(100,50) again" in line for line in said)


def test_deploy_without_a_parallax_model_warns_first_or_fits_one_on_the_synthetic_rig(tmp_path):
    """A perception config with no parallax model: a real camera's run says so on its first line and
    names the command that fits one; the synthetic rig's run fits one first, as a user would."""
    cfg = DeployConfig(camera="synthetic", robot="sim", policy="teacher", log_dir=tmp_path / "run", seed=8)
    lines: list[str] = []
    res = run_deploy(cfg, camera=_BlankCamera(), robot=SimRobot(generate_scene(8)), log=lines.append)
    assert lines[0].startswith("warning: no parallax model") and "asciivla calibrate parallax" in lines[0]
    assert res.stop == "perception_failure"
    lines.clear()
    robot, cam = _robot_and_camera(cfg)
    res = run_deploy(replace(cfg, log_dir=tmp_path / "fit"), camera=cam, robot=robot, log=lines.append)
    assert lines[0].startswith("parallax: none in <default>; fitted on the synthetic rig from 15 gripper positions")
    rms = float(lines[0].split("residual RMS ")[1].split()[0])
    assert rms < 3.0, lines[0]
    assert res.outcome == "success"
