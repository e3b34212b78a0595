"""Planar coordinate maps: action grid <-> workspace metres, and fitted 2-D transforms.

Workspace frame: origin at the top-left workspace corner (the inner corner of AprilTag 0), x to the
right and y down as in the 1920x1080 canvas, in metres; the 192x108 action grid tiles the
144 cm x 81 cm region, so one grid cell is 7.5 mm and one canvas pixel is 0.75 mm.

`Transform2D` is a least-squares affine or homography fitted from point correspondences, with its RMS
residual. It serves twice: workspace -> robot base frame (from tool-tip touches of known workspace
points), and the gripper parallax model (observed canvas pixel -> tabletop canvas pixel).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.scene import CELL_PX, GRID_H, GRID_W, HEIGHT, WIDTH, grid_to_px

WORKSPACE_W_M, WORKSPACE_H_M = 1.44, 0.81
M_PER_PX = WORKSPACE_W_M / WIDTH  # 0.00075


def px_to_workspace(x_px: float, y_px: float) -> tuple[float, float]:
    """Canvas pixel -> workspace metres."""
    return x_px * WORKSPACE_W_M / WIDTH, y_px * WORKSPACE_H_M / HEIGHT


def workspace_to_px(x_m: float, y_m: float) -> tuple[float, float]:
    """Workspace metres -> canvas pixel."""
    return x_m * WIDTH / WORKSPACE_W_M, y_m * HEIGHT / WORKSPACE_H_M


def grid_to_workspace(gx: int, gy: int) -> tuple[float, float]:
    """Centre of action-grid cell (gx, gy) in workspace metres."""
    return px_to_workspace(*grid_to_px(gx, gy))


def workspace_to_grid(x_m: float, y_m: float) -> tuple[int, int]:
    """Nearest action-grid cell to a workspace point (not clipped: callers check the bounds)."""
    x, y = workspace_to_px(x_m, y_m)
    return int(np.floor(x / CELL_PX)), int(np.floor(y / CELL_PX))


def in_grid(gx: int, gy: int, margin: int = 0) -> bool:
    """Is (gx, gy) on the action grid, at least `margin` cells from its border?"""
    return margin <= gx < GRID_W - margin and margin <= gy < GRID_H - margin


class TransformError(ValueError):
    """Too few or degenerate correspondences, or a malformed transform file."""


@dataclass
class Transform2D:
    """A planar map p -> H p (3x3, homogeneous); `kind` is "affine" or "homography"."""

    matrix: np.ndarray
    kind: str = "affine"
    rms: float = 0.0  # residual of the fit, in the destination's units
    n_points: int = 0

    @classmethod
    def identity(cls) -> Transform2D:
        return cls(np.eye(3), "affine")

    @classmethod
    def fit(cls, src: np.ndarray, dst: np.ndarray, kind: str = "affine") -> Transform2D:
        """Least-squares fit of dst ~ T(src) from N x 2 correspondences (affine >= 3, homography >= 4)."""
        src, dst = np.asarray(src, float).reshape(-1, 2), np.asarray(dst, float).reshape(-1, 2)
        if len(src) != len(dst):
            raise TransformError(f"{len(src)} source points but {len(dst)} destination points")
        need = {"affine": 3, "homography": 4}.get(kind)
        if need is None:
            raise TransformError(f"unknown transform kind {kind!r} (affine or homography)")
        if len(src) < need:
            raise TransformError(f"a {kind} needs at least {need} correspondences, got {len(src)}")
        if kind == "affine":
            a = np.hstack([src, np.ones((len(src), 1))])
            sol, _, rank, _ = np.linalg.lstsq(a, dst, rcond=None)
            if rank < 3:
                raise TransformError("degenerate correspondences (collinear points)")
            m = np.vstack([sol.T, [0, 0, 1]])
        else:
            import cv2

            m, _ = cv2.findHomography(src, dst, 0)
            if m is None:
                raise TransformError("degenerate correspondences for a homography")
        t = cls(m, kind, 0.0, len(src))
        t.rms = float(np.sqrt(np.mean(np.sum((t.apply(src) - dst) ** 2, axis=1))))
        return t

    def apply(self, pts) -> np.ndarray:
        """Map N x 2 points (or one point) through the transform."""
        p = np.asarray(pts, float)
        flat = p.reshape(-1, 2)
        h = np.hstack([flat, np.ones((len(flat), 1))]) @ self.matrix.T
        out = h[:, :2] / h[:, 2:3]
        return out.reshape(p.shape)

    def local_scale(self, pt) -> float:
        """sqrt of the Jacobian determinant at `pt`: how the map scales lengths there."""
        x, y = np.asarray(pt, float)
        e = 1.0
        c = self.apply([[x, y], [x + e, y], [x, y + e]])
        det = (c[1, 0] - c[0, 0]) * (c[2, 1] - c[0, 1]) - (c[1, 1] - c[0, 1]) * (c[2, 0] - c[0, 0])
        return float(np.sqrt(abs(det)))

    def to_dict(self) -> dict:
        return {"format_version": 1, "kind": self.kind, "matrix": self.matrix.tolist(), "rms": self.rms, "n_points": self.n_points}

    @classmethod
    def from_dict(cls, d: dict) -> Transform2D:
        if d.get("format_version") != 1:
            raise TransformError(f"transform format_version {d.get('format_version')!r} is not supported (expected 1)")
        m = np.asarray(d["matrix"], float)
        if m.shape != (3, 3):
            raise TransformError(f"transform matrix must be 3x3, got {m.shape}")
        return cls(m, d.get("kind", "affine"), float(d.get("rms", 0.0)), int(d.get("n_points", 0)))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path: str | Path) -> Transform2D:
        return cls.from_dict(json.loads(Path(path).read_text()))


def load_pairs_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Correspondences from a CSV with header `src_x,src_y,dst_x,dst_y` (one pair a line)."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[1] != 4:
        raise TransformError(f"{path}: expected 4 columns src_x,src_y,dst_x,dst_y, got {data.shape[1]}")
    return data[:, :2], data[:, 2:]
