"""Way-round geometry read off an ASCII raster, for the "ways" prompt profile and the teacher that labels its data.

Everything here is computed from the raster's class map alone (a camera frame has one too): the blobs
of a class, the way points beside each obstacle blob (its box's corners moved `WAY_CELLS` out, where the
gripper fits on free floor), and whether the gripper's straight way between two grid cells crosses
obstacle cells. `prompts` shows them; `teacher` (with `ways=True`) picks its detours among the same points.
"""

from __future__ import annotations

from .ascii import DEFAULT_COLS, DEFAULT_ROWS
from .scene import CELL_PX, GRID_H, GRID_W

CELLS_X = GRID_W // DEFAULT_COLS  # action-grid cells per raster column (2)
CELLS_Y = GRID_H // DEFAULT_ROWS


def blobs(mask, join: bool):
    """Blobs of a boolean class mask: (cells, cols, rows) per blob, 8-connected; with `join`, cells
    at most two blank cells apart belong to one blob (a target's X broken by a cell it shares)."""
    import cv2
    import numpy as np

    m = mask.astype(np.uint8)
    grow = cv2.dilate(m, np.ones((3, 3), np.uint8)) if join else m
    n, lab = cv2.connectedComponents(grow, connectivity=8)
    out = []
    for i in range(1, n):
        rr, cc = np.nonzero((lab == i) & mask)
        if len(rr):
            out.append((len(rr), cc, rr))
    out.sort(key=lambda b: (int(b[2].min()), int(b[1].min())))
    return out


# A way point sits this many action-grid cells beyond its obstacle box's corner on each axis: the
# gripper's radius (4.5 cells) plus the teacher's two-cell berth, rounded up.
WAY_CELLS = 7
# The gripper fits at a way point when no obstacle cell lies within this many raster cells of it
# (3 cells = 60 px > the 45 px radius), and the point keeps this many grid cells from the border.
_WAY_FIT, _WAY_BORDER = 3, 5
# A straight way is "blocked" when an obstacle cell's centre lies within this of the swept segment,
# in px: the gripper radius plus half a raster cell's diagonal (45 + 14).
_BLOCK_PX = 59.0


def way_points_of(obstacles, cells) -> list[list[tuple[int, int]]]:
    """`way_points` of obstacle blobs (from `blobs`) already read off the class map `cells`."""
    import numpy as np

    from .ascii import OBSTACLE

    wall = cells == OBSTACLE
    out = []
    for _, cc, rr in obstacles:
        x0, x1 = int(cc.min()) * CELLS_X - WAY_CELLS, int(cc.max()) * CELLS_X + CELLS_X - 1 + WAY_CELLS
        y0, y1 = int(rr.min()) * CELLS_Y - WAY_CELLS, int(rr.max()) * CELLS_Y + CELLS_Y - 1 + WAY_CELLS
        pts = []
        for x, y in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
            if not (_WAY_BORDER <= x < GRID_W - _WAY_BORDER and _WAY_BORDER <= y < GRID_H - _WAY_BORDER):
                continue
            c, r = x // CELLS_X, y // CELLS_Y
            near = wall[max(r - _WAY_FIT, 0):r + _WAY_FIT + 1, max(c - _WAY_FIT, 0):c + _WAY_FIT + 1]
            if not np.any(near):
                pts.append((x, y))
        out.append(pts)
    return out


def way_points(raster: str) -> list[list[tuple[int, int]]]:
    """Per obstacle blob of the raster (the order of the slot view), its way-round points in action-grid
    cells: the corners of its box moved `WAY_CELLS` out on both axes, kept when they lie inside the
    workspace and the gripper fits there on free floor (`_WAY_FIT`). Computed from the raster alone."""
    from .ascii import OBSTACLE, cells_from_raster

    cells = cells_from_raster(raster)
    return way_points_of(blobs(cells == OBSTACLE, join=False), cells)


def straight_way_blocked(cells, start: tuple[int, int], end: tuple[int, int]) -> bool:
    """Does the gripper's straight way from grid cell `start` to `end` pass within `_BLOCK_PX` of an
    obstacle cell's centre of the raster's class map `cells`?"""
    import numpy as np

    from .ascii import OBSTACLE

    rr, cc = np.nonzero(cells == OBSTACLE)
    if not len(rr):
        return False
    cell_w, cell_h = CELLS_X * CELL_PX, CELLS_Y * CELL_PX  # a raster cell in px
    p = np.stack([cc * cell_w + cell_w / 2, rr * cell_h + cell_h / 2], axis=1)
    a = (np.asarray(start, float) + 0.5) * CELL_PX  # grid cell centres in px
    b = (np.asarray(end, float) + 0.5) * CELL_PX
    d = b - a
    t = np.clip(((p - a) @ d) / max(float(d @ d), 1e-9), 0.0, 1.0)
    gap = np.hypot(*(p - (a + t[:, None] * d)).T)
    return bool(gap.min() < _BLOCK_PX)
