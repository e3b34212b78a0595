"""The closed loop on a real (or simulated) robot: camera -> perceive -> policy -> DSL -> robot.

One step: read a frame, turn it into the 96x54 raster (any perception failure stops the run before
any motion), ask the policy for one action, check it (DSL grammar, workspace bounds), optionally ask
the operator, then execute it: MOVE -> grid cell -> workspace metres -> robot base frame ->
`robot.move_to`; GRIP(PICK/DROP) -> `grip`/`release`; UNREACHABLE ends the run. Unless `--no-shield`,
a MOVE is first checked against the perceived raster (`shield.py`): a touching move runs as the
detour's first waypoint, or the run ends in a shield stop with no motion (on by default for a robot:
the default controller's raw MOVEs collided in 53-55 % of reachable val scenes, in none with the
shield; docs/results.md). Before the shield, the progress guard (`acting/guard.py`) replaces a MOVE
the controller already proposed from the same perceived place by its next candidate, and the log says so
(on by default since increment 16; `--no-guard`: off). The run also ends at the horizon (30 steps), on Ctrl-C, on a camera or
robot error, or when a simulated episode is over; Ctrl-C, a perception refusal and a camera or robot
error also send the robot a stop.
Every frame, raster, raw model output and executed action is logged under the run folder.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..acting.guard import MAX_SEARCHES, EpisodeGuard, guard_batch
from ..acting.observation import Step, history, observe
from ..core import dsl
from ..core.cli_args import run_dir
from ..core.render import downsample
from ..core.shield import Shield, what_runs
from ..core.sim import HORIZON
from ..core.wording import check_instruction
from ..policies import load_policy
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
    shield: bool = True
    """check every MOVE against the perceived raster first: a touching move becomes a detour, or a stop
    (--no-shield: the policy's MOVEs run unchecked)"""
    guard: bool = True
    """the progress guard: a MOVE already proposed from the same perceived place is replaced by the
    controller's next candidate (hf: policies); on by default since increment 16 (on val it added 3 of
    100 shielded reachable episodes and lost none, docs/results.md; --no-guard: off)"""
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
        from ..core.scenes import generate_scene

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


class _Run:
    """One deployment's state and its step: the run folder and its steps.jsonl, the history so far,
    the previous perception, and the stop reason once the run ends."""

    def __init__(self, cfg: DeployConfig, pcfg, to_base: Transform2D, camera: Camera, robot: Robot, policy, input_fn, log):
        self.cfg, self.pcfg, self.to_base, self.camera, self.robot = cfg, pcfg, to_base, camera, robot
        self.policy, self.input_fn, self.log = policy, input_fn, log
        self.shield = Shield.perceived() if cfg.shield else None  # every raster here is a camera's
        self.last_decision = None  # the shield's decision at the step before (a GRIP after a detour may wait)
        self.guard = EpisodeGuard() if cfg.guard else None
        self.sim_robot = isinstance(robot, SimRobot)
        self.use_robot = not cfg.dry_run or self.sim_robot  # a dry run never moves: real robots are not even connected
        self.moves = self.use_robot and not cfg.dry_run
        self.log_dir = Path(cfg.log_dir or run_dir("deploy", cfg.seed))
        (self.log_dir / "frames").mkdir(parents=True, exist_ok=True)
        meta = {"format_version": 1, "config": json.loads(json.dumps(asdict(cfg), default=str)), "perception": self.pcfg.source,
                "to_base_rms": self.to_base.rms, "started": time.strftime("%Y%m%d-%H%M%S"),
                **({"capability": policy.capability.as_dict()} if getattr(policy, "capability", None) else {})}
        (self.log_dir / "meta.json").write_text(json.dumps(meta, indent=2))
        self.records = open(self.log_dir / "steps.jsonl", "w")
        self.earlier: list[Step] = []  # the steps so far: the next prompt's history
        self.prior = None  # previous perception: what the raised gripper hides, and the tags it may hide
        self.grip_since = None  # the GRIP mode ("PICK"/"DROP") run since the previous frame
        self.stop, self.t = "horizon", 0

    def record(self, **kw) -> None:
        self.records.write(json.dumps({"t": self.t, "time": time.time(), **kw}) + "\n")
        self.records.flush()

    def end(self, stop: str, message: str | None, halt: bool = False, **kw) -> bool:
        """End the run with `stop` (recorded as its event, logged with `message`); with `halt`, the
        robot is sent a stop (blind now: an exception does the same through `with robot`)."""
        self.stop = stop
        self.record(**kw)
        if message:
            self.log(f"[{self.t}] {message}")
        if halt and self.moves:
            self.robot.stop()
        return True

    def perceive(self):
        """The step's perception, or None after ending the run (a camera error or a perception refusal:
        no motion)."""
        try:
            frame = self.camera.read()
        except CameraError as e:
            self.end("camera", f"camera: {e}", halt=True, event="camera_error", error=str(e))
            return None
        try:
            per = perceive(frame, self.pcfg, prior=self.prior, grip=self.grip_since)
        except PerceptionError as e:
            self.end("perception_failure", f"perception failure, no motion: {e}", halt=True,
                     event="perception_failure", error=str(e))
            return None
        self.prior, self.grip_since = per, None
        if per.tags_from_prior:
            self.log(f"[{self.t}] tag at {', '.join(per.tags_from_prior)} unreadable this frame (the raised gripper beside "
                     "it): taken from the frame before, the other three being where they were")
        if self.cfg.save_frames:
            _write_image(self.log_dir / "frames" / f"{self.t:03d}_camera.jpg", frame)
            _write_image(self.log_dir / "frames" / f"{self.t:03d}_canvas.jpg", per.canvas)
        return per

    def decide(self, per, instruction: str):
        """(the action that runs, the step's log fields) for the policy's answer on `per`; the action
        is None after ending the run (an invalid output, a shield stop)."""
        robot, sim_robot = self.robot, self.sim_robot
        obs = observe(instruction, per.raster, self.earlier, rgb=downsample(per.canvas),
                      scene=robot.scene if sim_robot else None, state=robot.state if sim_robot else None)
        raw = self.policy.act([obs])[0]
        base = dict(raster=per.raster, raw=raw, perceive_s=round(per.seconds, 4),
                    gripper=None if per.gripper is None else [round(v, 1) for v in per.gripper.centre],
                    **({"held": per.held.color} if per.held else {}),
                    **({"tags_from_prior": list(per.tags_from_prior)} if per.tags_from_prior else {}))
        if self.guard is not None:
            raws = [raw if isinstance(raw, str) else ""]
            event = guard_batch(self.policy, [self.guard], [obs], raws)[0]
            if event is not None and event.stop:
                base["guard"] = event.record()
                self.earlier.append(Step(per.raster, raw))
                self.end("guard_stop", f"guard stop, no motion: {event.proposed} proposed again from this place, after "
                         f"{MAX_SEARCHES} searches for another MOVE this run", halt=True, event="guard_stop", action=None, **base)
                return None, base
            if event is not None:
                raw = base["raw"] = raws[0]
                base["guard"] = event.record()
                self.log(f"[{self.t}] guard: {event.proposed} again from this place; its next candidate {event.chosen}")
        try:
            act = dsl.parse(raw)
        except dsl.DSLError as e:
            self.earlier.append(Step(per.raster, raw))
            self.end("invalid_action", f"invalid action {raw!r}: {e}", event="invalid_action",
                     error=f"{type(e).__name__}: {e}", **base)
            return None, base
        if self.shield is not None:
            dec = self.shield.decide(per.raster, raw, self.last_decision)
            self.last_decision = dec
            base["shield"] = dec.record()
            run = what_runs(raw, dec.kind, dec.executed)
            if run is None:
                self.earlier.append(Step(per.raster, raw))
                self.end("shield_stop", f"shield stop, no motion: {dsl.format_action(act)}: {dec.reason}",
                         event="shield_stop", action=None, **base)
                return None, base
            if dec.kind == "detour":
                self.log(f"[{self.t}] shield: {dec.proposed} -> {dec.executed} ({dec.reason})")
            act = dsl.parse(run)
        self.earlier.append(Step(per.raster, raw, dsl.format_action(act)))  # the history shows what runs
        return act, base

    def execute(self, act, base: dict) -> bool:
        """Check and run one parsed action; True when the run ends with it."""
        cfg, robot, text, target = self.cfg, self.robot, dsl.format_action(act), None
        if isinstance(act, dsl.Move):
            if not in_grid(act.x, act.y, cfg.margin_cells):
                return self.end("out_of_bounds", f"{text} is outside the workspace bounds; stopping",
                                event="out_of_bounds", action=text, **base)
            target = [float(v) for v in self.to_base.apply(grid_to_workspace(act.x, act.y))]
        self.log(f"[{self.t}] {text}" + (f" -> base ({target[0]:.3f}, {target[1]:.3f}) m" if target else ""))
        if isinstance(act, dsl.Unreachable):
            if self.use_robot:
                robot.declare(act.reason)
            return self.end("unreachable", None, event="declared", action=text, **base)
        if cfg.confirm and not cfg.dry_run:
            if self.input_fn(f"execute {text}? [y/N] ").strip().lower() not in ("y", "yes"):
                return self.end("declined", None, event="declined", action=text, **base)
        if not cfg.dry_run:
            if isinstance(act, dsl.Move):
                robot.move_to(*target)
            elif act.mode == "PICK":
                robot.grip()
            else:
                robot.release()
            if isinstance(act, dsl.Grip):
                self.grip_since = act.mode
        self.record(event="executed" if not cfg.dry_run else "dry_run", action=text, target_base_m=target, **base)
        if self.use_robot and robot.outcome() is not None:
            self.stop = "episode_over"
            return True
        return False

    def loop(self) -> None:
        cfg, robot = self.cfg, self.robot
        with robot if self.use_robot else _Null(), self.camera:
            if self.moves:
                robot.home()
            instruction = cfg.instruction or (robot.scene.instruction if self.sim_robot else "")
            if not instruction:
                raise ValueError("--instruction is required with a real robot")
            instruction = check_instruction(instruction)
            for self.t in range(cfg.horizon):
                per = self.perceive()
                if per is None:
                    break
                act, base = self.decide(per, instruction)
                if act is None or self.execute(act, base):
                    break


PARALLAX_WARNING = (
    "warning: no parallax model in {source}: the raised gripper is seen displaced towards the image edges "
    "(on the synthetic rig 30-100 px, 1.5-5 raster cells), so its MOVEs land off and the shield checks the wrong "
    "place; log seen vs true gripper centres and fit one with `asciivla calibrate parallax PAIRS.csv --out "
    "parallax.json`, then set `parallax: parallax.json` in the perception config")


def with_parallax(pcfg, camera: Camera, robot: Robot, log=print):
    """`pcfg` with a parallax model: its own; on the synthetic rig, one fitted as a user fits a real
    rig's (`synthetic.fit_parallax`: seen vs true gripper centres at a grid of positions, the
    correspondences `asciivla calibrate parallax` takes); else unchanged, with a warning."""
    from dataclasses import replace

    if pcfg.parallax is not None:
        return pcfg
    rig, scene = getattr(camera, "rig", None), getattr(robot, "scene", None)
    if rig is None or scene is None:
        log(PARALLAX_WARNING.format(source=pcfg.source))
        return pcfg
    from .synthetic import fit_parallax

    fit = fit_parallax(rig, scene, pcfg)
    log(f"parallax: none in {pcfg.source}; fitted on the synthetic rig from {fit.n_points} gripper positions, as "
        f"`asciivla calibrate parallax` fits a real rig's (residual RMS {fit.rms:.1f} canvas px)")
    return replace(pcfg, parallax=fit)


def run_deploy(cfg: DeployConfig, camera: Camera | None = None, robot: Robot | None = None, policy=None, input_fn=input, log=print) -> DeployResult:
    """Run one closed-loop episode; `camera`/`robot`/`policy` override the ones `cfg` names. A
    perception config without a parallax model gets one fitted on the synthetic rig, or a warning
    (`with_parallax`)."""
    if cfg.instruction:  # before a camera opens or a model loads
        check_instruction(cfg.instruction)
    pcfg = load_config(cfg.config)
    to_base = Transform2D.load(cfg.transform) if cfg.transform else Transform2D.identity()
    robot = robot or make_robot(cfg)
    camera = camera or open_camera(CameraConfig(cfg.camera, timeout_s=cfg.camera_timeout_s), world=robot, seed=cfg.seed)
    pcfg = with_parallax(pcfg, camera, robot, log)
    run = _Run(cfg, pcfg, to_base, camera, robot, policy or load_policy(cfg.policy), input_fn, log)
    try:
        run.loop()
    except KeyboardInterrupt:
        run.end("interrupted", None, event="interrupted")
        log("interrupted: robot stopped")
    except RobotUnavailable:
        raise  # an adapter whose library is missing: a setup error, not a run
    except RobotError as e:
        run.end("robot_error", None, event="robot_error", error=str(e))
        log(f"robot error: {e}")
    finally:
        run.records.close()
    outcome = robot.outcome() if run.use_robot else None
    summary = {"steps": len(run.earlier), "stop": run.stop, "outcome": outcome}
    (run.log_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return DeployResult(len(run.earlier), run.stop, outcome, run.log_dir, list(history(run.earlier)))


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass
