"""Colour masks, denoising, gripper parallax correction and recomposition (canvas resolution).

All masks are HxW bool arrays over the warped 1920x1080 workspace image. HSV thresholds are OpenCV
units (H 0..179, S and V 0..255) and come from the config file (`configs/real.yaml`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .transform import Transform2D

ENTITY_MASKS = ("red", "green", "blue")


@dataclass
class Gripper:
    """The detected gripper disk in canvas pixels: as seen, and remapped onto the tabletop."""

    seen: tuple[float, float]
    radius_seen: float
    centre: tuple[float, float]
    radius: float


def _hue_in(h: np.ndarray, bands) -> np.ndarray:
    m = np.zeros(h.shape, bool)
    for lo, hi in bands:
        m |= (h >= lo) & (h < hi)
    return m


def flatten_light(v: np.ndarray, target: float = 128.0) -> np.ndarray:
    """Flat-field the V channel: divide by the local background level (a wide median), times `target`.

    The background covers most of the table, so a 15-cell median over a 1/16-scale image tracks the
    lighting gradient and vignetting while ignoring objects and obstacles.
    """
    h, w = v.shape
    small = cv2.resize(v, (max(1, w // 16), max(1, h // 16)), interpolation=cv2.INTER_AREA)
    bg = cv2.resize(cv2.medianBlur(small, 15), (w, h), interpolation=cv2.INTER_LINEAR).astype(np.float32)
    return np.clip(v.astype(np.float32) * (target / np.maximum(bg, 1.0)), 0, 255).astype(np.uint8)


def color_masks(rgb: np.ndarray, cfg: dict) -> dict[str, np.ndarray]:
    """Raw (noisy) masks: red, green, blue, white and obstacle (dark or any other saturated hue)."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    if cfg.get("flatten_light"):
        v = flatten_light(v, cfg.get("background_v", 128))
    out = {}
    # a dark pixel is an obstacle's whatever its hue: a black obstacle tinted towards cyan or blue reaches
    # the blue band's hue and saturation at a V no object or target has (they are bright, V >= ~150)
    dark = v <= cfg["dark"]["v_max"]
    taken = np.zeros(h.shape, bool)
    for name in ENTITY_MASKS:
        c = cfg[name]
        out[name] = _hue_in(h, c["h"]) & (s >= c["s_min"]) & (v >= c["v_min"]) & ~dark
        taken |= out[name]
    w = cfg["white"]
    out["white"] = (s <= w["s_max"]) & (v >= w["v_min"])
    o = cfg["other"]
    out["obstacle"] = dark | ((s >= o["s_min"]) & (v >= o["v_min"]) & ~taken)
    return out


def _kernel(px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (px, px))


def remove_small(mask: np.ndarray, min_area: int) -> np.ndarray:
    """Drop 8-connected components smaller than `min_area` pixels."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    return keep[labels]


def denoise(mask: np.ndarray, cfg: dict) -> np.ndarray:
    """Opening (speckle), closing (pinholes), then the minimum component area."""
    m = mask.astype(np.uint8)
    if cfg["open_px"] > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _kernel(cfg["open_px"]))
    if cfg["close_px"] > 1:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _kernel(cfg["close_px"]))
    return remove_small(m > 0, cfg["min_area_px"])


def detect_gripper(white: np.ndarray, cfg: dict, parallax: Transform2D | None = None, scale_radius: bool = True, offset=(0, 0)) -> Gripper | None:
    """The largest white component -> centre and radius; the centre remapped by the parallax model.

    The white mask is closed first so that a target stroke or an object crossing the gripper does not
    split it. The radius is that of a disk with the component's hole-filled area. `offset` is added
    to the centre (a padded mask's origin).
    """
    m = cv2.morphologyEx(white.astype(np.uint8), cv2.MORPH_CLOSE, _kernel(cfg["gripper_close_px"]))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[k, cv2.CC_STAT_AREA] < cfg["gripper_min_area_px"]:
        return None
    x, y, w, h = stats[k, :4]
    comp = (labels[y : y + h, x : x + w] == k).astype(np.uint8)
    contours, _ = cv2.findContours(comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(contours, key=cv2.contourArea)
    mom = cv2.moments(c)
    area = mom["m00"]
    if area <= 0:
        return None
    seen = (x + offset[0] + mom["m10"] / area, y + offset[1] + mom["m01"] / area)
    r_seen = float(np.sqrt(area / np.pi))
    if parallax is None:
        return Gripper(seen, r_seen, seen, r_seen)
    centre = tuple(float(v) for v in parallax.apply(seen))
    r = r_seen * parallax.local_scale(seen) if scale_radius else r_seen
    return Gripper(seen, r_seen, centre, r)


def recompose(masks: dict[str, np.ndarray], gripper: Gripper | None, colors: dict, shape: tuple[int, int],
              held: tuple[str, tuple[float, float], float] | None = None) -> np.ndarray:
    """Clean canvas in the nominal palette, drawn in the simulator's order.

    Background, obstacles, the redrawn gripper disk, then red/green/blue on top (the simulator draws
    targets and objects over the gripper), then `held` (colour, centre, radius: a carried object, drawn
    last, as the simulator draws it).
    """
    img = np.empty((*shape, 3), np.uint8)
    img[:] = colors["background"]
    img[masks["obstacle"]] = colors["obstacle"]
    if gripper is not None:
        cv2.circle(img, (int(round(gripper.centre[0] * 16)), int(round(gripper.centre[1] * 16))), int(round(gripper.radius * 16)), tuple(int(v) for v in colors["gripper"]), -1, cv2.LINE_8, 4)
    for name in ENTITY_MASKS:
        img[masks[name]] = colors[name]
    if held is not None:
        name, (x, y), r = held
        cv2.circle(img, (int(round(x * 16)), int(round(y * 16))), int(round(r * 16)), tuple(int(v) for v in colors[name]), -1, cv2.LINE_8, 4)
    return img


def mask_image(masks: dict[str, np.ndarray], colors: dict, names=ENTITY_MASKS) -> np.ndarray:
    """Several masks painted in their colours on black, for the debug figure."""
    img = np.zeros((*next(iter(masks.values())).shape, 3), np.uint8)
    for name in names:
        img[masks[name]] = colors["gripper" if name == "white" else name]
    return img
