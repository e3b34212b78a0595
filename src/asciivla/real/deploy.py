"""The closed loop on a real (or simulated) robot: camera -> perceive -> policy -> DSL -> robot.

One step: read a frame, turn it into the 96x54 raster (any perception failure stops the run before
any motion), ask the policy for one action, check it (DSL grammar, workspace bounds), optionally ask
the operator, then execute it: MOVE -> grid cell -> workspace metres -> robot base frame ->
`robot.move_to`; GRIP(PICK/DROP) -> `grip`/`release`; UNREACHABLE ends the run. With `--shield` a
MOVE is first checked against the perceived raster (`shield.py`): a touching move runs as the
detour's first waypoint, or the run ends in a shield stop with no motion. The run also ends at
the horizon (30 steps), on Ctrl-C, on a camera or robot error, or when a simulated episode is over;
Ctrl-C, a perception refusal and a camera or robot error also send the robot a stop.
Every frame, raster, raw model output and executed action is logged under the run folder.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import dsl
from ..cli_common import run_dir
from ..observation import Step, history, observe
from ..policies import load_policy
from ..render import downsample
from ..shield import Shield
from ..sim import HORIZON
from .camera import Camera, CameraConfig, CameraError, open_camera
from .pipeline import load_config, perceive
from .robot import Robot, RobotConfig, RobotError, RobotUnavailable, SimRobot
from .transform import Transform2D, grid_to_workspace, in_grid
from .workspace import PerceptionError


@dataclass
class DeployConfig:
    """Closed-loop deployment on a camera and a robot (sim, ROS 2 or Flexiv)."""

    camera: str = "synthetic"
    """camera: device index, stream URL, video file, image folder, "ros2:TOPIC" (sensor_msgs/Image), or "synthetic" (with --robot sim)"""
    camera_timeout_s: float = 10.0
    """--camera ros2:TOPIC: longest wait for the next image before the run stops with a camera error"""
    robot: str = "sim"
    """sim | ros2 | flexiv"""
    policy: str = "teacher"
    """teacher (sim only: it reads the simulator's ground truth) | random | hf:RUN_OR_PATH | openai:URL"""
    instruction: str = ""
    """the task in words (with --robot sim, empty means the generated scene's instruction)"""
    config: Path | None = None
    """perception YAML (default: the packaged configs/real.yaml)"""
    transform: Path | None = None
    """workspace -> robot base transform JSON (from `asciivla calibrate robot`); default identity"""
    dry_run: bool = False
    """perceive and query the policy, but never move the robot"""
    confirm: bool = False
    """ask before each motion (y executes, anything else stops)"""
    horizon: int = HORIZON
    """most actions per run"""
    margin_cells: int = 0
    """refuse a MOVE closer than this many grid cells to the workspace border"""
    shield: bool = False
    """check every MOVE against the perceived raster first: a touching move becomes a detour, or a stop"""
    log_dir: Path | None = None
    """run folder (default runs/deploy__{seed}__{time})"""
    save_frames: bool = True
    """write every camera frame (JPEG) and recomposed canvas into the run folder"""
    seed: int = 0
    """--robot sim: scene seed (and the synthetic camera's pose)"""
    regime: str = "simple"
    """--robot sim: simple | complex | blocked | narrow | undefined"""
    robot_cfg: RobotConfig = field(default_factory=RobotConfig)
    """robot adapter settings"""


@dataclass
class DeployResult:
    steps: int
    stop: str  # why the run ended
    outcome: str | None  # the simulated episode's outcome, if any
    log_dir: Path
    actions: list[str] = field(default_factory=list)


def make_robot(cfg: DeployConfig) -> Robot:
    if cfg.robot == "sim":
        from ..generate import generate_scene

        return SimRobot(generate_scene(cfg.seed, cfg.regime), cfg.robot_cfg)
    if cfg.robot == "ros2":
        from .robot import ROS2Robot

        return ROS2Robot(cfg.robot_cfg)
    if cfg.robot == "flexiv":
        from .robot import FlexivRobot

        return FlexivRobot(cfg.robot_cfg)
    raise ValueError(f"unknown robot {cfg.robot!r}: use sim, ros2 or flexiv")


def _write_image(path: Path, rgb: np.ndarray) -> None:
    import cv2

    cv2.imwrite(str(path), rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 85])


def run_deploy(cfg: DeployConfig, camera: Camera | None = None, robot: Robot | None = None, policy=None, input_fn=input, log=print) -> DeployResult:
    """Run one closed-loop episode; `camera`/`robot`/`policy` override the ones `cfg` names."""
    pcfg = load_config(cfg.config)
    to_base = Transform2D.load(cfg.transform) if cfg.transform else Transform2D.identity()
    robot = robot or make_robot(cfg)
    camera = camera or open_camera(CameraConfig(cfg.camera, timeout_s=cfg.camera_timeout_s), world=robot)
    policy = policy or load_policy(cfg.policy)
    shield = Shield() if cfg.shield else None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    log_dir = Path(cfg.log_dir or run_dir("deploy", cfg.seed))
    (log_dir / "frames").mkdir(parents=True, exist_ok=True)
    meta = {"format_version": 1, "config": json.loads(json.dumps(asdict(cfg), default=str)), "perception": pcfg.source, "to_base_rms": to_base.rms, "started": stamp,
            **({"capability": policy.capability.as_dict()} if getattr(policy, "capability", None) else {})}
    (log_dir / "meta.json").write_text(json.dumps(meta, indent=2))
    records = open(log_dir / "steps.jsonl", "w")
    earlier: list[Step] = []  # the steps so far: the next prompt's history
    stop, t = "horizon", 0
    prior = None  # previous perception: static obstacles hidden by the raised gripper
    sim_robot = isinstance(robot, SimRobot)
    # a dry run never moves: real robots are not even connected
    use_robot = not cfg.dry_run or sim_robot

    def record(**kw) -> None:
        records.write(json.dumps({"t": t, "time": time.time(), **kw}) + "\n")
        records.flush()

    def halt() -> None:
        """Blind now: stop the robot (an exception does the same through `with robot`)."""
        if use_robot and not cfg.dry_run:
            robot.stop()

    try:
        with robot if use_robot else _Null(), camera:
            if use_robot and not cfg.dry_run:
                robot.home()
            instruction = cfg.instruction or (robot.scene.instruction if sim_robot else "")
            if not instruction:
                raise ValueError("--instruction is required with a real robot")
            for t in range(cfg.horizon):
                try:
                    frame = camera.read()
                except CameraError as e:
                    stop = "camera"
                    record(event="camera_error", error=str(e))
                    log(f"[{t}] camera: {e}")
                    halt()
                    break
                try:
                    per = perceive(frame, pcfg, prior=prior)
                except PerceptionError as e:
                    stop = "perception_failure"
                    record(event="perception_failure", error=str(e))
                    log(f"[{t}] perception failure, no motion: {e}")
                    halt()
                    break
                prior = per
                if cfg.save_frames:
                    _write_image(log_dir / "frames" / f"{t:03d}_camera.jpg", frame)
                    _write_image(log_dir / "frames" / f"{t:03d}_canvas.jpg", per.canvas)
                obs = observe(instruction, per.raster, earlier, rgb=downsample(per.canvas),
                              scene=robot.scene if sim_robot else None, state=robot.state if sim_robot else None)
                raw = policy.act([obs])[0]
                base = dict(raster=per.raster, raw=raw, perceive_s=round(per.seconds, 4),
                            gripper=None if per.gripper is None else [round(v, 1) for v in per.gripper.centre])
                try:
                    act = dsl.parse(raw)
                except dsl.DSLError as e:
                    earlier.append(Step(per.raster, raw))
                    stop = "invalid_action"
                    record(event="invalid_action", error=f"{type(e).__name__}: {e}", **base)
                    log(f"[{t}] invalid action {raw!r}: {e}")
                    break
                if shield is not None:
                    dec = shield.decide(per.raster, raw)
                    base["shield"] = dec.record()
                    if dec.kind == "stop":
                        earlier.append(Step(per.raster, raw))
                        stop = "shield_stop"
                        record(event="shield_stop", action=None, **base)
                        log(f"[{t}] shield stop, no motion: {dsl.format_action(act)}: {dec.reason}")
                        break
                    if dec.kind == "detour":
                        log(f"[{t}] shield: {dec.proposed} -> {dec.executed} ({dec.reason})")
                        act = dsl.parse(dec.executed)
                # the history shows what runs (the shield's waypoint after a detour)
                earlier.append(Step(per.raster, raw, dsl.format_action(act)))
                target = None
                if isinstance(act, dsl.Move):
                    if not in_grid(act.x, act.y, cfg.margin_cells):
                        stop = "out_of_bounds"
                        record(event="out_of_bounds", action=dsl.format_action(act), **base)
                        log(f"[{t}] {dsl.format_action(act)} is outside the workspace bounds; stopping")
                        break
                    ws = grid_to_workspace(act.x, act.y)
                    target = [float(v) for v in to_base.apply(ws)]
                text = dsl.format_action(act)
                log(f"[{t}] {text}" + (f" -> base ({target[0]:.3f}, {target[1]:.3f}) m" if target else ""))
                if isinstance(act, dsl.Unreachable):
                    if use_robot:
                        robot.declare(act.reason)
                    stop = "unreachable"
                    record(event="declared", action=text, **base)
                    break
                if cfg.confirm and not cfg.dry_run:
                    answer = input_fn(f"execute {text}? [y/N] ").strip().lower()
                    if answer not in ("y", "yes"):
                        stop = "declined"
                        record(event="declined", action=text, **base)
                        break
                if not cfg.dry_run:
                    if isinstance(act, dsl.Move):
                        robot.move_to(*target)
                    elif act.mode == "PICK":
                        robot.grip()
                    else:
                        robot.release()
                record(event="executed" if not cfg.dry_run else "dry_run", action=text, target_base_m=target, **base)
                if use_robot and robot.outcome() is not None:
                    stop = "episode_over"
                    break
    except KeyboardInterrupt:
        stop = "interrupted"
        record(event="interrupted")
        log("interrupted: robot stopped")
    except RobotUnavailable:
        raise  # an adapter whose library is missing: a setup error, not a run
    except RobotError as e:
        stop = "robot_error"
        record(event="robot_error", error=str(e))
        log(f"robot error: {e}")
    finally:
        records.close()
    outcome = robot.outcome() if use_robot else None
    summary = {"steps": len(earlier), "stop": stop, "outcome": outcome}
    (log_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return DeployResult(len(earlier), stop, outcome, log_dir, list(history(earlier)))


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass
