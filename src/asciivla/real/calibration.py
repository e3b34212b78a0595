"""Checkerboard camera calibration: a folder of photos -> intrinsics + distortion (JSON); undistort.

The pattern size counts INNER corners (a board of 10 x 7 squares has 9 x 6 inner corners).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class CalibrationError(RuntimeError):
    """Too few usable checkerboard views, or a malformed calibration file."""


@dataclass
class CameraCalibration:
    """Pinhole intrinsics `K` (3x3), OpenCV distortion `dist` (k1 k2 p1 p2 k3) and the image size."""

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]  # (width, height)
    rms: float = 0.0  # reprojection RMS of the calibration, pixels
    n_views: int = 0

    def to_dict(self) -> dict:
        return {
            "format_version": 1,
            "K": self.K.tolist(),
            "dist": self.dist.ravel().tolist(),
            "image_size": list(self.image_size),
            "rms": self.rms,
            "n_views": self.n_views,
        }

    @classmethod
    def from_dict(cls, d: dict) -> CameraCalibration:
        if d.get("format_version") != 1:
            raise CalibrationError(f"calibration format_version {d.get('format_version')!r} is not supported (expected 1)")
        return cls(np.asarray(d["K"], float), np.asarray(d["dist"], float), tuple(d["image_size"]), d.get("rms", 0.0), d.get("n_views", 0))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path: str | Path) -> CameraCalibration:
        return cls.from_dict(json.loads(Path(path).read_text()))


def find_corners(gray: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N x 1 x 2 float32) of a checkerboard, or None if not found."""
    ok, corners = cv2.findChessboardCorners(gray, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
    return cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), crit)


def calibrate_images(images: list[np.ndarray], pattern: tuple[int, int] = (9, 6), square_m: float = 0.025, min_views: int = 5) -> CameraCalibration:
    """Calibrate from RGB (or grey) images of a checkerboard.

    Args:
        images: photos of the board in varied poses, all the same size.
        pattern: inner corners (columns, rows).
        square_m: side of one square, metres (sets the scale of the extrinsics only).
        min_views: fewer usable views than this is an error.
    Returns:
        the calibration, with its reprojection RMS in pixels.
    """
    obj = np.zeros((pattern[0] * pattern[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0 : pattern[0], 0 : pattern[1]].T.reshape(-1, 2) * square_m
    obj_pts, img_pts, size = [], [], None
    for img in images:
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        if size is None:
            size = gray.shape[::-1]
        elif gray.shape[::-1] != size:
            raise CalibrationError(f"image size {gray.shape[::-1]} differs from the first image's {size}")
        corners = find_corners(gray, pattern)
        if corners is not None:
            obj_pts.append(obj)
            img_pts.append(corners)
    if len(img_pts) < min_views:
        raise CalibrationError(f"checkerboard {pattern[0]}x{pattern[1]} found in {len(img_pts)} of {len(images)} images; need {min_views}")
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    return CameraCalibration(K, dist.ravel(), tuple(size), float(rms), len(img_pts))


def calibrate_folder(folder: str | Path, pattern: tuple[int, int] = (9, 6), square_m: float = 0.025) -> CameraCalibration:
    """`calibrate_images` over every image file in `folder` (sorted by name)."""
    paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_EXTS)
    if not paths:
        raise CalibrationError(f"no images in {folder}")
    images = []
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"cannot read {p}")
        images.append(img)
    return calibrate_images(images, pattern, square_m)


def undistort(img: np.ndarray, calib: CameraCalibration | None) -> np.ndarray:
    """Remove lens distortion (same K, same size); identity when `calib` is None."""
    if calib is None:
        return img
    h, w = img.shape[:2]
    if (w, h) != tuple(calib.image_size):
        raise CalibrationError(f"image is {w}x{h} but the calibration is for {calib.image_size[0]}x{calib.image_size[1]}")
    return cv2.undistort(img, calib.K, calib.dist)
