"""Configuration-space planning: distance field, connectivity certificates, A* and path shortcutting.

The obstacle distance field is computed once per scene on a 4-px grid (480x270): every radius of
inflation (the gripper plus a margin, the smaller "narrow" probe, a point) is then a threshold of it.
Connectivity certificates label components of the free space at a radius; the teacher plans with
A* (pyastar2d) on the 192x108 action grid and shortcuts the grid path into a few straight MOVEs,
each verified with the simulator's own exact swept-disk check.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .scene import CELL_PX, GRID_H, GRID_W, GRIPPER_RADIUS, Scene, grid_to_px
from .sim import swept_collides_many

FIELD_PX = 4  # resolution of the distance field, in workspace pixels
FIELD_PAD = 160.0  # obstacles this far outside the workspace still count (> gripper radius + margins)

# Margins (workspace pixels) that keep every label away from its decision boundary.
PLAN_MARGIN = 10.0  # the teacher plans with the gripper radius + this (and the clutter of complex scenes is placed by it)
VERIFY_MARGIN = 4.0  # every teacher MOVE clears obstacles by the gripper radius + this (exact check)
# Where the scene allows it, the teacher first plans with a wider berth, so that a learner that copies a
# waypoint a cell or two off (10-20 px) still clears: SAFE_PLAN_MARGIN for the A* grid, SAFE_VERIFY_MARGIN
# for its straight shortcut. A reachable scene stays connected for REACH_MARGIN, so this mostly exists.
SAFE_PLAN_MARGIN = 25.0
SAFE_VERIFY_MARGIN = 20.0
BERTH_DETOUR = 1.25  # ... unless its path is longer than this times the PLAN_MARGIN path (+ 2 cells)
REACH_MARGIN = 20.0  # a reachable scene stays connected for the gripper radius + this
NARROW_MARGIN = 15.0  # a narrow scene is disconnected even for the gripper radius - this
POINT_RADIUS = 8.0  # a narrow scene is connected for a disk of this radius (a "point" with slack)
BLOCK_RADIUS = 1.0  # a blocked scene is disconnected even for a disk of this radius
GOAL_TOL = 20.0  # a goal counts as reached from any free spot within this of its centre (< thresholds)


@dataclass
class CSpace:
    """Obstacle distance field of one scene and the derived free-space queries."""

    scene: Scene
    dist: np.ndarray  # (270, 480) float32, distance in workspace px from each 2-px cell centre to obstacles
    _labels: dict = field(default_factory=dict)
    _grids: dict = field(default_factory=dict)

    @classmethod
    def of(cls, scene: Scene) -> CSpace:
        # Obstacles may reach beyond the workspace edge while the gripper disk still overhangs it,
        # so the field is computed on a canvas padded by FIELD_PAD and then cropped.
        h, w = scene.height // FIELD_PX, scene.width // FIELD_PX
        pad = int(FIELD_PAD // FIELD_PX)
        free = np.full((h + 2 * pad, w + 2 * pad), 255, np.uint8)
        s = 1.0 / FIELD_PX
        for ob in scene.obstacles:
            geom = ob.polygon
            rings = [np.asarray(geom.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in geom.interiors]
            contours = [np.round((r * s - 0.5 + pad) * 16).astype(np.int32) for r in rings]
            cv2.fillPoly(free, contours, 0, cv2.LINE_8, 4)
        if scene.obstacles:
            dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * FIELD_PX
            dist = dist[pad : pad + h, pad : pad + w]
        else:
            dist = np.full((h, w), 1e6, np.float32)
        return cls(scene, np.ascontiguousarray(dist, dtype=np.float32))

    # ---- components ------------------------------------------------------------------------
    def labels(self, radius: float) -> np.ndarray:
        key = round(radius, 3)
        if key not in self._labels:
            free = (self.dist > radius).astype(np.uint8)
            self._labels[key] = cv2.connectedComponents(free, connectivity=8, ltype=cv2.CV_32S)[1]
        return self._labels[key]

    def _idx(self, x: float, y: float) -> tuple[int, int]:
        i = min(max(int(y // FIELD_PX), 0), self.dist.shape[0] - 1)
        j = min(max(int(x // FIELD_PX), 0), self.dist.shape[1] - 1)
        return i, j

    def clearance(self, x: float, y: float) -> float:
        return float(self.dist[self._idx(x, y)])

    def component_near(self, radius: float, x: float, y: float, tol: float) -> set[int]:
        """Labels of free components (at `radius`) that have a cell within `tol` of (x, y)."""
        lab = self.labels(radius)
        r = int(np.ceil(tol / FIELD_PX))
        ci, cj = self._idx(x, y)
        i0, i1 = max(ci - r, 0), min(ci + r + 1, lab.shape[0])
        j0, j1 = max(cj - r, 0), min(cj + r + 1, lab.shape[1])
        ii, jj = np.mgrid[i0:i1, j0:j1]
        near = ((ii + 0.5) * FIELD_PX - y) ** 2 + ((jj + 0.5) * FIELD_PX - x) ** 2 <= tol**2
        vals = lab[i0:i1, j0:j1][near]
        return set(int(v) for v in np.unique(vals) if v != 0)

    def connected(self, radius: float, start: tuple[float, float], goals: list[tuple[float, float]], tol: float = GOAL_TOL) -> list[bool]:
        """For each goal: can a disk of `radius` travel from `start` to within `tol` of it?"""
        start_labels = self.component_near(radius, start[0], start[1], 0.0) or self.component_near(radius, start[0], start[1], FIELD_PX)
        if not start_labels:
            return [False] * len(goals)
        return [bool(self.component_near(radius, gx, gy, tol) & start_labels) for gx, gy in goals]

    # ---- the action grid ---------------------------------------------------------------------
    @property
    def _centre_dist(self) -> np.ndarray:
        """(108, 192) distance field sampled at the action-grid cell centres."""
        if "centres" not in self._grids:
            rows = np.minimum(((np.arange(GRID_H) * CELL_PX + CELL_PX / 2) // FIELD_PX).astype(int), self.dist.shape[0] - 1)
            cols = np.minimum(((np.arange(GRID_W) * CELL_PX + CELL_PX / 2) // FIELD_PX).astype(int), self.dist.shape[1] - 1)
            self._grids["centres"] = self.dist[np.ix_(rows, cols)]
        return self._grids["centres"]

    def grid_free(self, radius: float) -> np.ndarray:
        """(108, 192) bool: action-grid cells whose centre clears obstacles by more than `radius`."""
        key = round(radius, 3)
        if key not in self._grids:
            self._grids[key] = self._centre_dist > radius
        return self._grids[key]


def astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> np.ndarray | None:
    """8-connected A* on a bool grid (row, col); returns the (N x 2) path or None."""
    import pyastar2d

    weights = np.where(free, 1.0, np.inf).astype(np.float32)
    weights[start] = 1.0
    path = pyastar2d.astar_path(weights, start, goal, allow_diagonal=True)
    return path


def shortcut_first(scene: Scene, start_px: tuple[float, float], path_rc: np.ndarray, radius: float) -> int | None:
    """Index of the farthest path cell reachable from `start_px` by one straight, exactly-clear move."""
    pts = np.stack([path_rc[:, 1] * CELL_PX + CELL_PX / 2, path_rc[:, 0] * CELL_PX + CELL_PX / 2], axis=1)
    hits = swept_collides_many(scene, start_px, pts, radius)
    ok = np.flatnonzero(~hits)
    if len(path_rc) > 1:
        ok = ok[ok > 0]  # staying on the start cell is no progress
    return int(ok.max()) if len(ok) else None


def nominal_path(scene: Scene, cs: CSpace, waypoints: list[tuple[float, float]], radius: float) -> np.ndarray | None:
    """Grid A* path (in workspace px, N x 2) through a sequence of points, or None if any leg fails."""
    free = cs.grid_free(radius)
    legs = []
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        s = nearest_free_cell(free, a)
        g = nearest_free_cell(free, b)
        if s is None or g is None:
            return None
        p = astar(free, s, g)
        if p is None:
            return None
        legs.append(p)
    if not legs:
        return np.empty((0, 2))
    rc = np.concatenate(legs)
    return np.stack([rc[:, 1] * CELL_PX + CELL_PX / 2, rc[:, 0] * CELL_PX + CELL_PX / 2], axis=1)


def nearest_free_cell(free: np.ndarray, p: tuple[float, float], max_px: float = GOAL_TOL) -> tuple[int, int] | None:
    """The free grid cell (row, col) nearest to point p, within `max_px`."""
    gx, gy = p[0] / CELL_PX - 0.5, p[1] / CELL_PX - 0.5
    r = int(np.ceil(max_px / CELL_PX)) + 1
    best, best_d = None, None
    for row in range(max(int(gy) - r, 0), min(int(gy) + r + 2, GRID_H)):
        for col in range(max(int(gx) - r, 0), min(int(gx) + r + 2, GRID_W)):
            if not free[row, col]:
                continue
            cx, cy = grid_to_px(col, row)
            d = (cx - p[0]) ** 2 + (cy - p[1]) ** 2
            if d <= max_px**2 and (best_d is None or d < best_d):
                best, best_d = (row, col), d
    return best


__all__ = [
    "CSpace",
    "astar",
    "shortcut_first",
    "nominal_path",
    "nearest_free_cell",
    "GRIPPER_RADIUS",
]
