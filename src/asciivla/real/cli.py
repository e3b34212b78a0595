"""`asciivla calibrate | perceive | deploy`: thin entry points over `asciivla.real`."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Union

import tyro

from ..core.cli_args import parse_args


@dataclass
class CameraCalibArgs:
    """Checkerboard calibration from a folder of photos -> intrinsics/distortion JSON."""

    images: tyro.conf.Positional[Path]
    """folder of checkerboard photos (10-20, varied poses, whole board visible)"""
    out: Path = Path("camera.json")
    """output JSON"""
    cols: int = 9
    """inner corners per row"""
    rows: int = 6
    """inner corners per column"""
    square_mm: float = 25.0
    """side of one square"""


@dataclass
class PairsCalibArgs:
    """Fit a 2-D transform from logged correspondences (CSV header: src_x,src_y,dst_x,dst_y).

    parallax: src = gripper centre as seen on the canvas (`perceive` prints it), dst = where it truly
    is (canvas px). robot: src = workspace metres, dst = robot base metres.
    """

    pairs: tyro.conf.Positional[Path]
    """CSV of correspondences"""
    out: Path = Path("transform.json")
    """output JSON"""
    kind: str = "homography"
    """affine | homography"""


def calibrate_main(argv: list[str]) -> int:
    from .calibration import CalibrationError, calibrate_folder
    from .transform import Transform2D, TransformError, load_pairs_csv

    args = parse_args(
        Union[
            Annotated[CameraCalibArgs, tyro.conf.subcommand("camera")],
            Annotated[PairsCalibArgs, tyro.conf.subcommand("parallax")],
            Annotated[PairsCalibArgs, tyro.conf.subcommand("robot")],
        ],
        argv,
        "calibrate",
    )
    try:
        if isinstance(args, CameraCalibArgs):
            cal = calibrate_folder(args.images, (args.cols, args.rows), args.square_mm / 1000)
            cal.save(args.out)
            print(f"{args.out}: {cal.n_views} views, reprojection RMS {cal.rms:.3f} px")
        else:
            src, dst = load_pairs_csv(args.pairs)
            tr = Transform2D.fit(src, dst, args.kind)
            tr.save(args.out)
            print(f"{args.out}: {args.kind} from {tr.n_points} pairs, RMS residual {tr.rms:.4g}")
    except (CalibrationError, TransformError, OSError, ValueError) as e:
        print(f"asciivla calibrate: {e}", file=sys.stderr)
        return 2
    return 0


@dataclass
class PerceiveArgs:
    """Print the 96x54 raster of one raw camera photo (and, with --debug, each stage's image)."""

    image: tyro.conf.Positional[Path]
    """raw camera photo"""
    config: Path | None = None
    """perception YAML (default: the packaged configs/real.yaml)"""
    debug: Path | None = None
    """write each stage's PNG and figure.png into this folder"""
    color: bool = False
    """colour the raster with ANSI codes"""


def perceive_main(argv: list[str]) -> int:
    from ..apps.scene_commands import read_rgb
    from ..core import ascii as ascii_mod
    from .pipeline import load_config, perceive, write_debug
    from .workspace import PerceptionError

    a = parse_args(PerceiveArgs, argv, "perceive")
    rgb = read_rgb(a.image)  # a missing or undecodable file: one line naming it, exit 2
    cfg = load_config(a.config)
    cfg.require_gripper = False
    try:
        p = perceive(rgb, cfg, debug=a.debug is not None)
    except PerceptionError as e:
        print(f"asciivla perceive: {e}", file=sys.stderr)
        return 1
    print(ascii_mod.colorize_ansi(p.raster) if a.color else p.raster)
    g = p.gripper
    msg = "no gripper" if g is None else f"gripper seen ({g.seen[0]:.1f}, {g.seen[1]:.1f}) r {g.radius_seen:.1f} -> ({g.centre[0]:.1f}, {g.centre[1]:.1f}) r {g.radius:.1f} canvas px"
    print(f"# {msg}; {p.seconds * 1000:.0f} ms", file=sys.stderr)
    if a.debug is not None:
        write_debug(p.stages, a.debug)
        print(f"# stages written to {a.debug}", file=sys.stderr)
    return 0


def deploy_main(argv: list[str]) -> int:
    from ..core.errors import InputError
    from .camera import CameraError
    from .deploy import DeployConfig, run_deploy
    from .robot import RobotUnavailable

    cfg = parse_args(DeployConfig, argv, "deploy")
    if not cfg.camera_timeout_s > 0:
        print(f"asciivla deploy: --camera-timeout-s must be > 0 seconds, got {cfg.camera_timeout_s}", file=sys.stderr)
        return 2
    try:
        res = run_deploy(cfg)
    except (RobotUnavailable, CameraError, ValueError, InputError) as e:  # a setup error: one line, exit 2
        print(f"asciivla deploy: {e}", file=sys.stderr)
        return 2
    print(f"# {res.steps} steps, stopped: {res.stop}" + (f", outcome: {res.outcome}" if res.outcome else "") + f"; log in {res.log_dir}")
    if res.stop == "interrupted":
        return 130  # Ctrl-C, as a shell reports it (128 + SIGINT): the robot was stopped, the run did not finish
    return 0 if res.stop not in ("perception_failure", "robot_error", "camera") else 1
