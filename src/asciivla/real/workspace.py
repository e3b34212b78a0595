"""Workspace from four AprilTags (tag36h11): detect, check, and warp to the 1920x1080 canvas.

Placement (see docs/real_world.md): tag 0 at the top-left workspace corner, 1 top-right,
2 bottom-right, 3 bottom-left, "top-left" meaning canvas pixel (0, 0) (x right, y down). Each tag lies
outside the 144 cm x 81 cm region, diagonally off its corner, with one of its own corners touching
the workspace corner. That touching corner is found as the tag corner nearest the centre of the four
tags, so a tag may be printed in any rotation. A missing or duplicated tag, or four tags that disagree
with the configured geometry (`check_tags`), is a `WorkspaceError`: the caller must not move the robot
on such a frame. Within a run, one tag hidden by the raised gripper may be taken from the frame before
(`workspace_from_tags`), when the other three show the camera has not moved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..core.scene import HEIGHT, WIDTH

CORNERS = ("top_left", "top_right", "bottom_right", "bottom_left")
# pixel centres are integers, so the workspace corners are the outer edges of the corner pixels
CANVAS_CORNERS = np.array([[-0.5, -0.5], [WIDTH - 0.5, -0.5], [WIDTH - 0.5, HEIGHT - 0.5], [-0.5, HEIGHT - 0.5]], np.float32)


class PerceptionError(RuntimeError):
    """A frame the pipeline cannot turn into a trustworthy raster (no motion may follow)."""


class WorkspaceError(PerceptionError):
    """The four workspace AprilTags are not each seen exactly once, or not where the config says."""


# `check_tags` tolerances, between the synthetic rig's legitimate worst case and its misplaced or
# mis-sized tags (measurements: docs/real_world.md)
MAX_SIDE_RATIO = 1.10  # longest / shortest side of a tag
MAX_ANGLE_DEG = 5.0  # a tag's corner angles off 90 degrees, and its sides off the workspace axes
MAX_SIZE_ERR = 0.08  # a tag's mean side against tag_size_cm, relative
MAX_FIT_PX = 1.2  # a tag corner's distance (image px) from where the fitted layout puts it
# A tag's corners between two frames of a still camera: the detector's own scatter on the synthetic rig
# is up to ~1 px a corner, so two frames differ by up to ~2 px (measurements: docs/real_world.md)
MAX_TRACK_PX = 2.0


@dataclass
class WorkspaceConfig:
    width_cm: float = 144.0
    height_cm: float = 81.0
    tag_family: str = "tag36h11"
    tag_ids: dict = field(default_factory=lambda: {"top_left": 0, "top_right": 1, "bottom_right": 2, "bottom_left": 3})
    tag_size_cm: float = 8.0

    def ids(self) -> list[int]:
        return [int(self.tag_ids[c]) for c in CORNERS]


_detectors: dict[str, object] = {}


def _detector(family: str):
    if family != "tag36h11":
        raise WorkspaceError(f"tag family {family!r} is not supported (use tag36h11)")
    if family not in _detectors:
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 4
        # the window is min(WinSize, relative x module px): the default 0.3 leaves ~2 px for a 45 px
        # tag, and corners next to busy workspace content then land up to 4 px off
        params.relativeCornerRefinmentWinSize = 1.0
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        _detectors[family] = cv2.aruco.ArucoDetector(dictionary, params)
    return _detectors[family]


def detect_tags(rgb: np.ndarray, family: str = "tag36h11") -> list[tuple[int, np.ndarray]]:
    """All AprilTags in an image: (id, 4 x 2 corner pixels) each, in detection order."""
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    corners, ids, _ = _detector(family).detectMarkers(gray)
    if ids is None:
        return []
    return [(int(i), c.reshape(4, 2).astype(np.float64)) for i, c in zip(ids.ravel(), corners)]


def find_tags(rgb: np.ndarray, cfg: WorkspaceConfig) -> list[np.ndarray | None]:
    """The four corner tags' quads (TL, TR, BR, BL order; None for one not found).

    Raises:
        WorkspaceError: a corner tag seen more than once.
    """
    found = detect_tags(rgb, cfg.tag_family)
    by_id: dict[int, list[np.ndarray]] = {}
    for i, c in found:
        by_id.setdefault(i, []).append(c)
    twice = [f"tag {i} ({name}) seen {len(by_id[i])} times" for name, i in zip(CORNERS, cfg.ids()) if len(by_id.get(i, [])) > 1]
    if twice:
        raise WorkspaceError("workspace tags: " + "; ".join(twice) + f" (detected ids: {sorted(i for i, _ in found)})")
    return [by_id[i][0] if i in by_id else None for i in cfg.ids()]


def _missing_error(quads: list[np.ndarray | None], cfg: WorkspaceConfig) -> WorkspaceError:
    missing = [f"tag {i} ({name}) not found" for name, i, q in zip(CORNERS, cfg.ids(), quads) if q is None]
    seen = [i for i, q in zip(cfg.ids(), quads) if q is not None]
    return WorkspaceError("workspace tags: " + "; ".join(missing) + f" (detected ids: {sorted(seen) or 'none'})")


def touching_corners(tags: list[np.ndarray]) -> np.ndarray:
    """Image pixels of the four workspace corners (TL, TR, BR, BL), 4 x 2: of each tag, the corner
    nearest the centre of the four tags (the one that touches the workspace)."""
    centre = np.mean([t.mean(axis=0) for t in tags], axis=0)
    return np.array([t[np.argmin(np.linalg.norm(t - centre, axis=1))] for t in tags])


def locate_tags(rgb: np.ndarray, cfg: WorkspaceConfig) -> tuple[np.ndarray, list[np.ndarray]]:
    """Image pixels of the four workspace corners (TL, TR, BR, BL), 4 x 2, and the four tag quads.

    Raises:
        WorkspaceError: a corner tag is missing or seen more than once.
    """
    quads = find_tags(rgb, cfg)
    if any(q is None for q in quads):
        raise _missing_error(quads, cfg)
    return touching_corners(quads), quads


def _fitted(tags: list[np.ndarray], cfg: WorkspaceConfig) -> tuple[np.ndarray, np.ndarray]:
    corners = touching_corners(tags)
    H = workspace_homography(corners, tags, cfg)
    check_tags(corners, tags, H, cfg)
    return corners, H


def workspace_from_tags(rgb: np.ndarray, cfg: WorkspaceConfig, prior: list[np.ndarray] | None = None
                        ) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, tuple[str, ...]]:
    """(workspace corners, the four tag quads used, image -> canvas homography, the corners whose tag
    was taken from `prior`) for one frame.

    The camera does not move between the frames of a run, but what stands between it and a tag does:
    the raised gripper, seen beside a tag, hides part of the tag's black square (or all of it), and the
    detector puts that corner a pixel or two off, or finds no tag. With `prior` (the quads the previous
    frame of the same run used), a frame whose tags fail the check is tried again with a tag that is
    missing or off taken from `prior`, one tag at a time, provided at least three fresh tags are where
    they were (within `MAX_TRACK_PX`): the camera has not moved. Anything else is refused as before.

    Raises:
        WorkspaceError: a tag missing, duplicated or off the configured geometry, and no tag of the
            previous frame that mends it.
    """
    quads = find_tags(rgb, cfg)
    try:
        if any(q is None for q in quads):
            raise _missing_error(quads, cfg)
        corners, H = _fitted(quads, cfg)
        return corners, quads, H, ()
    except WorkspaceError as first:
        if prior is None:
            raise
        moved = [q is None or float(np.linalg.norm(q - p, axis=1).max()) > MAX_TRACK_PX for q, p in zip(quads, prior)]
        if len(quads) - sum(moved) < 3:
            raise first from None
        # the tag to take from the previous frame: one not found or not where it was, else each in turn
        order = [k for k in range(4) if moved[k]] or list(range(4))
        for k in order:
            tags = [prior[k] if j == k else q for j, q in enumerate(quads)]
            try:
                corners, H = _fitted(tags, cfg)
            except WorkspaceError:
                continue
            return corners, tags, H, (CORNERS[k],)
        raise first from None


def workspace_homography(corners: np.ndarray, tags: list[np.ndarray] | None = None, cfg: WorkspaceConfig | None = None) -> np.ndarray:
    """3x3 homography from image pixels to the 1920x1080 canvas.

    From the four workspace corners; with `tags` and `cfg` (the printed tag size), refined by a
    least-squares fit over all 16 tag corners, whose canvas positions follow from the placement rule.
    """
    H = cv2.getPerspectiveTransform(np.asarray(corners, np.float32), CANVAS_CORNERS)
    if tags is None or cfg is None:
        return H
    H2, _ = cv2.findHomography(np.concatenate(tags), _layout(tags, H, cfg), 0)
    return H if H2 is None else H2


def _layout(tags: list[np.ndarray], H: np.ndarray, cfg: WorkspaceConfig) -> np.ndarray:
    """Canvas pixels the placement rule gives each tag corner (16 x 2, in `tags` order), each matched
    to the ideal corner nearest where `H` maps it."""
    sx, sy = WIDTH / cfg.width_cm, HEIGHT / cfg.height_cm
    s = cfg.tag_size_cm
    # each tag square lies diagonally outside its workspace corner
    outward = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
    dst = []
    for quad, corner, (ox, oy) in zip(tags, CANVAS_CORNERS, outward):
        ideal = np.array([corner + (dx * ox * s * sx, dy * oy * s * sy) for dx in (0, 1) for dy in (0, 1)])
        for p in cv2.perspectiveTransform(quad.reshape(1, 4, 2), H)[0]:
            dst.append(ideal[np.argmin(np.linalg.norm(ideal - p, axis=1))])
    return np.array(dst)


def check_tags(corners: np.ndarray, tags: list[np.ndarray], H: np.ndarray, cfg: WorkspaceConfig) -> None:
    """Refuse tags that disagree with the configured geometry (tolerances: the MAX_* constants).

    In the frame where the four touching corners are the workspace corners (centimetres), each tag
    must be square (side ratio, corner angles), square to the workspace edges and `tag_size_cm` big;
    then every tag corner must lie where `H` (`workspace_homography` with `tags` and `cfg`) puts the
    placement rule's corner, which catches tags set off their corners (e.g. by their white margin).

    Raises:
        WorkspaceError: naming each tag that is off, and by how much.
    """
    H0 = workspace_homography(corners)
    cm = np.array([cfg.width_cm / WIDTH, cfg.height_cm / HEIGHT])
    names = [f"tag {i} ({name})" for name, i in zip(CORNERS, cfg.ids())]
    ws = f"the {cfg.width_cm:g} x {cfg.height_cm:g} cm workspace"
    problems, means = [], []
    for name, quad in zip(names, tags):
        q = cv2.perspectiveTransform(quad.reshape(1, 4, 2), H0)[0] * cm
        edges = np.roll(q, -1, axis=0) - q
        sides = np.linalg.norm(edges, axis=1)
        cos = np.einsum("ij,ij->i", -np.roll(edges, 1, axis=0), edges) / (np.roll(sides, 1) * sides)
        angle = float(np.max(np.abs(np.degrees(np.arccos(np.clip(cos, -1, 1))) - 90)))
        turn = max(math.degrees(math.atan2(min(abs(x), abs(y)), max(abs(x), abs(y)))) for x, y in edges)
        means.append(float(sides.mean()))
        if sides.max() / sides.min() > MAX_SIDE_RATIO or angle > MAX_ANGLE_DEG:
            problems.append(f"{name} is not square: sides {sides.min():.1f}-{sides.max():.1f} cm, corners up to {angle:.1f} deg off 90 "
                            f"(tolerance: side ratio {MAX_SIDE_RATIO:g}, {MAX_ANGLE_DEG:g} deg)")
        elif turn > MAX_ANGLE_DEG:
            problems.append(f"{name} is turned {turn:.1f} deg against the workspace edges (tolerance {MAX_ANGLE_DEG:g} deg)")
    if problems:
        raise WorkspaceError("workspace tags: " + "; ".join(problems))
    for sign, word in ((1, "larger"), (-1, "smaller")):
        off = [(n, m) for n, m in zip(names, means) if sign * (m / cfg.tag_size_cm - 1) > MAX_SIZE_ERR]
        if off:
            who = "all four tags are" if len(off) == 4 else ", ".join(n for n, _ in off) + (" is" if len(off) == 1 else " are")
            errs = sorted(round(abs(m / cfg.tag_size_cm - 1) * 100) for _, m in off)
            pct = f"{errs[0]}%" if errs[0] == errs[-1] else f"{errs[0]}-{errs[-1]}%"
            problems.append(f"{who} {pct} {word} than the configured {cfg.tag_size_cm:g} cm relative to {ws} "
                            f"(measured {', '.join(f'{m:.1f}' for _, m in off)} cm; tolerance {MAX_SIZE_ERR:.0%})")
    if problems:
        raise WorkspaceError("workspace tags: " + "; ".join(problems) + ". Check tag_size_cm (the printed black square's side)")
    ideal = cv2.perspectiveTransform(_layout(tags, H, cfg).reshape(1, -1, 2), np.linalg.inv(H))[0]
    miss = np.linalg.norm(np.concatenate(tags) - ideal, axis=1).reshape(4, 4).max(axis=1)
    worst = int(np.argmax(miss))
    if miss[worst] > MAX_FIT_PX:
        raise WorkspaceError(
            f"workspace tags do not fit the configured layout: {names[worst]} has a corner {miss[worst]:.1f} px from where it belongs "
            f"(tolerance {MAX_FIT_PX:g} px); against {ws} the tags measure {min(means):.1f}-{max(means):.1f} cm "
            f"(configured {cfg.tag_size_cm:g} cm). Check tag_size_cm, that each tag's black square (not its white margin) "
            "touches its workspace corner, and the camera calibration"
        )


def warp_workspace(rgb: np.ndarray, H: np.ndarray, pad: int = 0) -> np.ndarray:
    """The AprilTag-bounded region resampled to 1920x1080 (the simulator's canvas), `pad` px wider
    on every side (canvas pixel (0, 0) then sits at (pad, pad))."""
    T = np.array([[1, 0, pad], [0, 1, pad], [0, 0, 1]], float)
    return cv2.warpPerspective(rgb, T @ H, (WIDTH + 2 * pad, HEIGHT + 2 * pad), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def tag_mask(tags: list[np.ndarray], H: np.ndarray, shape: tuple[int, int], pad: int = 0, grow: float = 1.8) -> np.ndarray:
    """Canvas-space mask (with `pad`) of the tags and their white quiet zones, each quad grown by `grow`."""
    m = np.zeros(shape, np.uint8)
    T = np.array([[1, 0, pad], [0, 1, pad], [0, 0, 1]], float)
    for quad in tags:
        c = quad.mean(axis=0)
        q = cv2.perspectiveTransform((c + grow * (quad - c)).reshape(1, 4, 2), T @ H)[0]
        cv2.fillConvexPoly(m, np.round(q).astype(np.int32), 1)
    return m.astype(bool)
