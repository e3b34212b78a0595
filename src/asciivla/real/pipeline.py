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
    tag_mask,
    warp_workspace,
    workspace_from_tags,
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


@dataclass(frozen=True)
class Held:
    """What the gripper carries, as perception saw it picked up: its colour and radius (canvas px)."""

    color: str
    radius: float


@dataclass
class Perception:
    raster: str
    canvas: np.ndarray  # the recomposed 1920x1080 image that was encoded
    gripper: mk.Gripper | None
    homography: np.ndarray  # image (undistorted) pixels -> canvas pixels
    stages: dict[str, np.ndarray] = field(default_factory=dict)  # only with debug=True
    seconds: float = 0.0
    # the table as far as it is known: red/green/blue/obstacle masks (canvas), what the gripper hides
    # taken from earlier frames; the next frame's memory
    table: dict[str, np.ndarray] | None = field(default=None, repr=False)
    held: Held | None = None  # the object carried (drawn at the gripper, as the simulator draws it)
    tags: list[np.ndarray] | None = field(default=None, repr=False)  # the four tag quads used (image px)
    tags_from_prior: tuple[str, ...] = ()  # corners whose tag, hidden this frame, came from the frame before


TABLE_MASKS = (*mk.ENTITY_MASKS, "obstacle")
HIDDEN_MARGIN_PX = 8  # the hidden disk: the seen gripper's radius plus this
_STROKE_KERNEL_PX = 17  # an opening this wide removes a target's bars (8-11 px) and keeps an object (30-42 px)
MIN_SOLIDITY = 0.65  # an object is a filled disk: its area over its enclosing circle's
MIN_OBJECT_AREA = 450  # px, a disk of radius 12 (the simulator's objects: 15-21); an X's crossing leaves less


def _disk(shape, centre, radius: float) -> np.ndarray:
    import cv2

    m = np.zeros(shape, np.uint8)
    cv2.circle(m, (int(round(centre[0])), int(round(centre[1]))), max(int(round(radius)), 1), 1, -1)
    return m.astype(bool)


def picked_object(table: dict[str, np.ndarray], grip: mk.Gripper) -> tuple[Held, np.ndarray] | None:
    """The object a GRIP(PICK) at `grip` lifts from `table`: (what is held, its pixels), or None when
    no filled disk of one colour lies under the gripper (a pick that misses, or one on a target)."""
    import cv2

    under = _disk(next(iter(table.values())).shape, grip.centre, grip.radius)
    best = None
    for color in mk.ENTITY_MASKS:
        m = (table[color] & under).astype(np.uint8)
        core = cv2.morphologyEx(m, cv2.MORPH_OPEN, mk._kernel(_STROKE_KERNEL_PX))  # bars of a target go
        n, labels, stats, cents = cv2.connectedComponentsWithStats(core, connectivity=8)
        for k in range(1, n):
            comp = labels == k
            (_, _), r = cv2.minEnclosingCircle(np.argwhere(comp)[:, ::-1].astype(np.float32))
            area = float(stats[k, cv2.CC_STAT_AREA])
            if area < MIN_OBJECT_AREA or area / (np.pi * max(r, 1.0) ** 2) < MIN_SOLIDITY:
                continue
            if best is None or area > best[0]:
                best = (area, color, tuple(cents[k]), float(np.sqrt(area / np.pi)))
    if best is None:
        return None
    _, color, centre, radius = best
    pixels = table[color] & _disk(under.shape, centre, radius + 4)
    return Held(color, radius), pixels


def _remember(clean: dict[str, np.ndarray], grip: mk.Gripper | None, prior: Perception | None, event: str | None,
              shape) -> tuple[dict[str, np.ndarray], Held | None]:
    """The frame's table masks with what the gripper hides taken from `prior`'s table, and what is held
    after `event` (the GRIP that ran since `prior`: "PICK", "DROP" or None)."""
    if prior is None or prior.table is None or grip is None:
        return clean, None if prior is None else prior.held
    memory = {k: v.copy() for k, v in prior.table.items()}
    held = prior.held
    if event == "PICK" and held is None and prior.gripper is not None:
        got = picked_object(memory, prior.gripper)
        if got is not None:
            held, pixels = got
            memory[held.color] &= ~pixels  # lifted off the table
    elif event == "DROP" and held is not None:
        memory[held.color] |= _disk(shape, grip.centre, held.radius)  # put down where the gripper is
        held = None
    if held is not None and prior.gripper is not None:  # where it was carried last frame is no table
        memory[held.color] &= ~_disk(shape, prior.gripper.centre, held.radius + 6)
    hidden = _disk(shape, grip.seen, grip.radius_seen + HIDDEN_MARGIN_PX)
    return {k: (clean[k] & ~hidden) | (memory[k] & hidden) for k in TABLE_MASKS}, held


def perceive(rgb: np.ndarray, cfg: PerceptionConfig, debug: bool = False, prior: Perception | None = None,
             grip: str | None = None) -> Perception:
    """One raw RGB camera photo -> raster (and, with `debug`, each stage's image).

    The raised gripper hides the table under where it is SEEN, which after the parallax correction
    is no longer where it is drawn; the simulator draws objects and targets over its gripper, so its
    rasters always show what lies under it. With `prior` (the previous frame's result in the same run)
    everything inside that hidden disk (objects, targets, obstacles) is taken from the table as the
    earlier frames showed it, until the gripper moves away; `grip` is the GRIP that ran since `prior`
    ("PICK" or "DROP"): a PICK lifts the object under the gripper off the remembered table (it is then
    drawn at the gripper, as the simulator draws a carried object), a DROP puts it down where the
    gripper is. A tag the gripper hides is taken from `prior` too (`workspace_from_tags`).

    Raises:
        PerceptionError: tags missing, duplicated or off the configured geometry (`WorkspaceError`), or
            no gripper found.
    """
    t0 = time.perf_counter()
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.dtype != np.uint8:
        raise PerceptionError(f"expected an HxWx3 uint8 RGB photo, got {getattr(rgb, 'shape', type(rgb))}")
    stages: dict[str, np.ndarray] = {}
    und = undistort(rgb, cfg.calibration)
    corners, tags, H, kept = workspace_from_tags(und, cfg.workspace, prior.tags if prior is not None else None)
    big = warp_workspace(und, H, PAD)
    ws = big[PAD:-PAD, PAD:-PAD]
    raw_big = mk.color_masks(big, cfg.masks)
    raw = {k: m[PAD:-PAD, PAD:-PAD] for k, m in raw_big.items()}
    clean = {k: mk.denoise(m, cfg.denoise) for k, m in raw.items() if k != "white"}
    clean["white"] = raw["white"]
    # the gripper is searched in a wider window, so that one hanging over the edge keeps its shape
    white = raw_big["white"] & ~tag_mask(tags, H, big.shape[:2], PAD)
    g = mk.detect_gripper(white, cfg.denoise, cfg.parallax, cfg.scale_radius_by_model, offset=(-PAD, -PAD))
    if g is None and cfg.require_gripper:
        raise PerceptionError("no gripper: no white component large enough in the workspace")
    table, held = _remember({k: clean[k] for k in TABLE_MASKS}, g, prior, grip, ws.shape[:2])
    clean.update(table)
    canvas = mk.recompose(clean, g, cfg.colors, ws.shape[:2],
                          held=None if held is None or g is None else (held.color, g.centre, held.radius))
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
    return Perception(raster, canvas, g, H, stages, time.perf_counter() - t0, table, held, tags, kept)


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
