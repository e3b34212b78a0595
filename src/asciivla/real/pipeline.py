"""Raw camera photo -> 96x54 ASCII raster, the paper's real-robot pre-processing.

    raw -> undistort (checkerboard calibration) -> AprilTag crop, warped to 1920x1080
        -> HSV masks (red/green/blue, white gripper, obstacles) -> denoise
        -> gripper: largest white component, centre remapped by the parallax model, disk redrawn
        -> recomposed clean canvas -> asciivla.core.ascii.encode (the simulator's encoder)

`perceive` raises `PerceptionError` (e.g. `WorkspaceError`) on a frame it cannot trust.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from ..core import ascii as ascii_mod
from . import masks as mk
from .calibration import CameraCalibration, undistort
from .transform import Transform2D
from .workspace import (
    PerceptionError,
    WorkspaceConfig,
    check_tags,
    locate_tags,
    tag_mask,
    warp_workspace,
    workspace_homography,
)

PAD = 120  # canvas px around the workspace searched for the gripper (it may hang over the edge)

FORMAT_VERSION = 1


@dataclass
class PerceptionConfig:
    """Everything `perceive` needs; read from a YAML file laid out like `configs/real.yaml`."""

    workspace: WorkspaceConfig
    masks: dict
    denoise: dict
    colors: dict
    scale_radius_by_model: bool = True
    calibration: CameraCalibration | None = None
    parallax: Transform2D | None = None
    require_gripper: bool = True
    source: str = field(default="<default>", compare=False)


def default_config_text() -> str:
    return resources.files("asciivla").joinpath("configs/real.yaml").read_text()


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(path: str | Path | None = None, **overrides) -> PerceptionConfig:
    """The packaged defaults, updated by the YAML at `path` (keys it leaves out keep their defaults).

    `calibration` and `parallax` paths in the file are relative to the file's folder.
    """
    d = yaml.safe_load(default_config_text())
    where = Path(".")
    if path is not None:
        user = yaml.safe_load(Path(path).read_text()) or {}
        if user.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
            raise ValueError(f"{path}: format_version {user.get('format_version')!r} is not supported (expected {FORMAT_VERSION})")
        d = _merge(d, user)
        where = Path(path).parent
    d = _merge(d, overrides)
    calib = d.get("calibration")
    par = d.get("parallax")
    return PerceptionConfig(
        workspace=WorkspaceConfig(**d["workspace"]),
        masks=d["masks"],
        denoise=d["denoise"],
        colors={k: tuple(v) for k, v in d["colors"].items()},
        scale_radius_by_model=bool(d["gripper"]["scale_radius_by_model"]),
        calibration=CameraCalibration.load(where / calib) if isinstance(calib, (str, Path)) else calib,
        parallax=Transform2D.load(where / par) if isinstance(par, (str, Path)) else par,
        source=str(path or "<default>"),
    )


@dataclass
class Perception:
    raster: str
    canvas: np.ndarray  # the recomposed 1920x1080 image that was encoded
    gripper: mk.Gripper | None
    homography: np.ndarray  # image (undistorted) pixels -> canvas pixels
    stages: dict[str, np.ndarray] = field(default_factory=dict)  # only with debug=True
    seconds: float = 0.0
    obstacles: np.ndarray | None = field(default=None, repr=False)  # denoised obstacle mask (canvas)


def perceive(rgb: np.ndarray, cfg: PerceptionConfig, debug: bool = False, prior: Perception | None = None) -> Perception:
    """One raw RGB camera photo -> raster (and, with `debug`, each stage's image).

    The raised gripper hides the table under where it is SEEN, which after the parallax correction
    is no longer where it is drawn. Obstacles are static, so with `prior` (the previous frame's
    result) the obstacle mask inside that hidden disk is taken from the previous frame.

    Raises:
        PerceptionError: tags missing, duplicated or off the configured geometry (`WorkspaceError`), or
            no gripper found.
    """
    t0 = time.perf_counter()
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.dtype != np.uint8:
        raise PerceptionError(f"expected an HxWx3 uint8 RGB photo, got {getattr(rgb, 'shape', type(rgb))}")
    stages: dict[str, np.ndarray] = {}
    und = undistort(rgb, cfg.calibration)
    corners, tags = locate_tags(und, cfg.workspace)
    H = workspace_homography(corners, tags, cfg.workspace)
    check_tags(corners, tags, H, cfg.workspace)
    big = warp_workspace(und, H, PAD)
    ws = big[PAD:-PAD, PAD:-PAD]
    raw_big = mk.color_masks(big, cfg.masks)
    raw = {k: m[PAD:-PAD, PAD:-PAD] for k, m in raw_big.items()}
    clean = {k: mk.denoise(m, cfg.denoise) for k, m in raw.items() if k != "white"}
    clean["white"] = raw["white"]
    # the gripper is searched in a wider window, so that one hanging over the edge keeps its shape
    white = raw_big["white"] & ~tag_mask(tags, H, big.shape[:2], PAD)
    grip = mk.detect_gripper(white, cfg.denoise, cfg.parallax, cfg.scale_radius_by_model, offset=(-PAD, -PAD))
    if grip is None and cfg.require_gripper:
        raise PerceptionError("no gripper: no white component large enough in the workspace")
    if prior is not None and prior.obstacles is not None and grip is not None:
        import cv2

        hidden = np.zeros(ws.shape[:2], np.uint8)
        cv2.circle(hidden, (int(round(grip.seen[0])), int(round(grip.seen[1]))), int(round(grip.radius_seen + 8)), 1, -1)
        clean["obstacle"] = clean["obstacle"] | (prior.obstacles & hidden.astype(bool))
    canvas = mk.recompose(clean, grip, cfg.colors, ws.shape[:2])
    raster = ascii_mod.encode(canvas)
    if debug:
        stages = {
            "1_raw": rgb,
            "2_undistorted": und,
            "3_workspace": ws,
            "4_rgb_masks_raw": mk.mask_image(raw, cfg.colors),
            "5_rgb_masks_denoised": mk.mask_image(clean, cfg.colors),
            "6_white_mask": mk.mask_image(raw, cfg.colors, ("white",)),
            "7_obstacle_mask": (np.repeat(clean["obstacle"][..., None], 3, axis=2) * 200).astype(np.uint8),
            "8_recomposed": canvas,
        }
    return Perception(raster, canvas, grip, H, stages, time.perf_counter() - t0, clean["obstacle"])


def figure(stages: dict[str, np.ndarray], width: int = 640) -> np.ndarray:
    """The stages tiled 3 per row (like the paper's figure), each resized to `width` px wide."""
    import cv2

    tiles = []
    for img in stages.values():
        h = int(round(img.shape[0] * width / img.shape[1]))
        tiles.append(cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA))
    th = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, th - t.shape[0], 0, 0, cv2.BORDER_CONSTANT) for t in tiles]
    while len(tiles) % 3:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack(tiles[i : i + 3]) for i in range(0, len(tiles), 3)]
    return np.vstack(rows)


def write_debug(stages: dict[str, np.ndarray], folder: str | Path) -> list[Path]:
    """Each stage as PNG under `folder`, plus figure.png with all of them tiled."""
    import cv2

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, img in {**stages, "figure": figure(stages)}.items():
        p = folder / f"{name}.png"
        cv2.imwrite(str(p), img[..., ::-1] if img.ndim == 3 else img)
        paths.append(p)
    return paths


def raster_agreement(perceived: str, truth: str) -> float:
    """Share of cells, among those non-background in either raster, whose class agrees."""
    a, b = ascii_mod.cells_from_raster(perceived), ascii_mod.cells_from_raster(truth)
    if a.shape != b.shape:
        raise ValueError(f"raster shapes differ: {a.shape} vs {b.shape}")
    union = (a != ascii_mod.BACKGROUND) | (b != ascii_mod.BACKGROUND)
    return float((a[union] == b[union]).mean()) if union.any() else 1.0


def gripper_cell(raster: str) -> tuple[float, float] | None:
    """Mean (col, row) of the gripper cells of a raster, or None."""
    cells = ascii_mod.cells_from_raster(raster)
    ys, xs = np.nonzero(cells == ascii_mod.GRIPPER)
    return (float(xs.mean()), float(ys.mean())) if len(xs) else None
