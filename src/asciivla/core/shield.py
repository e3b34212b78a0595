"""ASCII-space safety shield: checks a MOVE against the raster the policy saw, before it runs.

The shield reads only the raster (simulated or perceived), never the simulator's geometry, so it
works the same in simulation and on the robot. For a MOVE(x,y) it

1. finds the gripper's centre in the raster: the disk of `GRIPPER_RADIUS` whose 96x54 cell pattern
   best matches the `@` cells (colour and obstacle cells may hide it, cells off the raster are unknown);
2. treats every `#` cell as a solid 20x20 px square and sweeps the gripper disk, inflated by
   `PASS_MARGIN`, straight from that centre to the centre of grid cell (x, y);
3. if the sweep is clear, passes the move; else plans with A* (`planner.astar`) on the 192x108
   action grid over the squares inflated by `QUANT_MARGIN` and replaces the move by the path's first waypoint:
   the farthest path cell that one straight, clear sweep reaches (like the teacher's shortcut);
   When the target cell itself is too close to the squares, the path ends at the nearest cell
   within `GOAL_TOL` that clears them (the squares can over-cover a safe cell, see below);
4. if there is no such cell, or no path, the move becomes a shield stop: no motion, the episode
   ends (`sim.stop`).

GRIP, UNREACHABLE and text that does not parse pass unchanged (the simulator judges them), with one
exception: a GRIP right after a detour that has not reached its MOVE's target is deferred. A detour
runs only the path's first waypoint, and a policy that grips next believes its MOVE arrived (the
default controller did so in 6 of the 25 reachable test episodes it lost to the step limit under the
shield, picking or dropping at the waypoint and looping). The shield then runs the next step towards
that target instead (the straight move when it is clear, else the next waypoint; `Decision.heading`
carries the target from step to step), and the policy, seeing in its history what ran, grips again
once there. Where no move towards it can run, the GRIP passes as it came.

The quantisation margin. A raster cell shows `#` only when obstacles cover at least
`ascii.MIN_SHARE` (25 %) of its 20x20 px, so a straight obstacle edge lies anywhere from 15 px
inside to 5 px outside the `#` squares' border (5 px inside on average). Every sweep is measured
exactly against the squares (shapely). Two margins use that band:
- `QUANT_MARGIN` = 5 px, the worst straight edge, for what the shield chooses itself: its A* grid
  and its waypoint. A waypoint is the farthest clear path cell, so it always grazes the threshold;
  with 0 px there the random policy collided in 3.5 % of reachable test episodes, against 0.5 %
  with 5 px (100 per reachable regime).
- `PASS_MARGIN`, for the policy's own MOVE, is the same 5 px. At 0 px (override only when the
  squares touch the disk) the teacher was detoured less, but a random MOVE that the squares cleared
  by a few px still collided (complex seed 2000000007). The price of 5 px: the squares over-cover
  obstacles by 5 px on average, so a third of the teacher's moves (which clear the true obstacles by
  4-10 px) become detours, and in 1 of 100 complex test scenes the teacher loops between two
  detours round a gap the squares close but the teacher plans through (docs/results.md).

Perceived rasters (a camera's frame through `perceive`: `eval --camera`, `deploy`) get `PERCEIVED_MARGIN`
for both margins (`Shield.perceived`). A photo moves obstacle edges by blur, lighting and the tag fit, so a
cell at the threshold turns either way: with 5 px, 4 of 100 reachable test episodes of increment 22
collided through the synthetic camera, each a MOVE that grazed an obstacle by 0.6-3.3 px, against 2
from ideal rasters; at the three of them the simulator did not also hit from its own raster, 10 px turns
the MOVE into a detour whose waypoint clears the true obstacle (docs/real_world.md).

A gripper already closer than a margin (the gripper estimate is off by a few px; mean 3, p95 10 on
teacher states) may move on as long as its clearance shrinks by no more than `SLACK`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import shapely

from . import dsl
from . import planner as pl
from .ascii import BACKGROUND, BLUE, GREEN, GRIPPER, MIN_SHARE, OBSTACLE, RED, cells_from_raster
from .scene import CELL_PX, GRID_H, GRID_W, GRIPPER_RADIUS, HEIGHT, WIDTH, grid_to_px, px_to_grid

QUANT_MARGIN = 5.0  # px: how far a straight obstacle edge can reach past the '#' squares (25 % of 20 px)
PASS_MARGIN = QUANT_MARGIN  # px: the same margin for the policy's own MOVE (0 px let random collide)
PERCEIVED_MARGIN = 10.0  # px: both margins on a camera's perceived raster (see the module doc)
SLACK = 2.0  # px: how much closer than it already is a gripper inside the margin may move
GOAL_TOL = 20.0  # px: a detour may end this far from a target cell that the squares do not clear
_WIN = 7  # gripper template window, in raster cells (the 90 px disk spans at most 6)


@dataclass(frozen=True)
class Decision:
    """What the shield did with one policy output.

    kind: "pass" (run as proposed), "detour" (run `executed` instead) or "stop" (no motion, episode ends).
    proposed: the policy's output, canonical when it parsed.
    executed: canonical text of what runs ("pass": the proposal, "detour": the waypoint, "stop": None).
    reason: one line for logs and replays; empty for "pass".
    gripper: the gripper centre the shield read from the raster (px), None if it did not look.
    heading: for a detour that stops short of its MOVE's target, that MOVE (canonical text): what a
        GRIP at the next step is deferred for (see the module doc); None otherwise.
    """

    kind: str
    proposed: str
    executed: str | None
    reason: str = ""
    gripper: tuple[float, float] | None = None
    heading: str | None = None

    @property
    def intervened(self) -> bool:
        return self.kind != "pass"

    @property
    def deferred(self) -> bool:
        """A GRIP the shield deferred (a detour on a proposal that is not a MOVE, see the module doc)."""
        return self.kind == "detour" and not self.proposed.startswith("MOVE(")

    def record(self) -> dict:
        """The JSON form logged in episodes.jsonl."""
        g = None if self.gripper is None else [round(self.gripper[0], 1), round(self.gripper[1], 1)]
        return {"kind": self.kind, "proposed": self.proposed, "executed": self.executed, "reason": self.reason,
                "gripper": g, **({"heading": self.heading} if self.heading is not None else {})}


def what_runs(raw: str, kind: str | None, executed: str | None) -> str | None:
    """The one rule for what a shield decision lets run, in simulation and on the robot: the policy's
    `raw` output when the shield passed it (or no shield ran: `kind` None), the detour's waypoint
    `executed` for "detour", nothing (None: no motion, the episode ends) for "stop"."""
    if kind == "stop":
        return None
    if kind == "detour":
        if executed is None:
            raise ValueError("a shield detour without the waypoint it executes")
        return executed
    return raw


@lru_cache(maxsize=4)
def _disk_patterns(radius: float, cell: int) -> np.ndarray:
    """(cell, cell, _WIN, _WIN) bool: the `@` cells of a disk whose centre lies at pixel offset (oy, ox)
    inside the window's middle cell, under the encoder's rule (cell coverage >= MIN_SHARE). The disk is
    filled the way the renderer fills the gripper (OpenCV, 1/16 px), so the patterns match its raster."""
    side = _WIN * cell
    mid = (_WIN // 2) * cell
    out = np.empty((cell, cell, _WIN, _WIN), bool)
    canvas = np.zeros((side, side), np.uint8)
    for oy in range(cell):
        for ox in range(cell):
            canvas[:] = 0
            cv2.circle(canvas, ((mid + ox) * 16, (mid + oy) * 16), int(round(radius * 16)), 1, -1, cv2.LINE_8, 4)
            out[oy, ox] = canvas.reshape(_WIN, cell, _WIN, cell).mean(axis=(1, 3)) >= MIN_SHARE
    return out


def find_gripper(cells: np.ndarray, radius: float = GRIPPER_RADIUS) -> tuple[float, float] | None:
    """Centre (px) of the gripper disk that best explains the raster's `@` cells, None without any.

    Candidates on a 2 px lattice inside the box of the largest `@` blob are scored by the cells they get wrong
    (`@` predicted on background, or background predicted on `@`); colour, obstacle and off-raster
    cells count as unknown. Ties go to the disk under more colour cells, then are averaged."""
    rows, cols = cells.shape
    cell = WIDTH // cols
    grip = (cells == GRIPPER).astype(np.uint8)
    if not grip.any():
        return None
    n, lab, stats, _ = cv2.connectedComponentsWithStats(grip, connectivity=8)
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x0, y0 = stats[big, cv2.CC_STAT_LEFT], stats[big, cv2.CC_STAT_TOP]
    x1, y1 = x0 + stats[big, cv2.CC_STAT_WIDTH], y0 + stats[big, cv2.CC_STAT_HEIGHT]
    # observed: 1 gripper, 0 background (an edge character is background), -2 a colour, -1 unknown
    obs = np.where(lab == big, 1, np.where(cells == BACKGROUND, 0, -1)).astype(np.int8)
    obs[(cells == RED) | (cells == GREEN) | (cells == BLUE)] = -2
    obs[(cells == GRIPPER) & (lab != big)] = 0  # a stray '@' elsewhere is not this gripper
    pad = _WIN
    obs = np.pad(obs, pad, constant_values=-1)
    # The centre lies in the workspace, so inside the blob's box (a carried object hides the middle
    # but leaves a ring of '@' around it); a 2 px lattice, ties averaged.
    cx = np.arange(x0 * cell + 1, x1 * cell, 2)
    cy = np.arange(y0 * cell + 1, y1 * cell, 2)
    gx, gy = np.meshgrid(cx, cy)
    gx, gy = gx.ravel(), gy.ravel()
    pats = _disk_patterns(float(radius), cell)[gy % cell, gx % cell]  # (N, W, W)
    by, bx = gy // cell - _WIN // 2 + pad, gx // cell - _WIN // 2 + pad
    k = np.arange(_WIN)
    win = obs[(by[:, None] + k)[:, :, None], (bx[:, None] + k)[:, None, :]]  # (N, W, W)
    wrong = ((win == 0) & pats) | ((win == 1) & ~pats)
    # '@' cells of the blob outside the window are misses too (a window too far from the blob)
    inside = ((win == 1).sum(axis=(1, 2)))
    misses = wrong.sum(axis=(1, 2)) + (int((lab == big).sum()) - inside)
    # Ties: prefer the disk under more colour cells (targets and objects are drawn over the gripper).
    score = misses * (_WIN * _WIN + 1) - ((win == -2) & pats).sum(axis=(1, 2))
    best = score == score.min()
    return float(gx[best].mean()), float(gy[best].mean())


@lru_cache(maxsize=64)
def _obstacle_geometry(mask_bytes: bytes, rows: int, cols: int) -> tuple[object, np.ndarray]:
    """(union of the `#` squares as one shapely geometry or None, (GRID_H, GRID_W) clearance of the
    action-grid cell centres), for one obstacle mask. Cached: within an episode the obstacles' cells
    change only where the gripper or an object covers them."""
    solid = np.frombuffer(mask_bytes, np.uint8).reshape(rows, cols)
    cell = WIDTH // cols
    if not solid.any():
        return None, np.full((GRID_H, GRID_W), 1e6, np.float32)
    r, c = np.nonzero(solid)
    union = shapely.union_all(shapely.box(c * cell, r * cell, (c + 1) * cell, (r + 1) * cell))
    shapely.prepare(union)
    # Grid clearance from a distance transform at the action grid's 10 px: centre-to-centre distance
    # less half a sub-cell's diagonal, so it never exceeds the exact distance to the squares.
    up = cell // CELL_PX
    fine = np.kron(solid, np.ones((up, up), np.uint8))[:GRID_H, :GRID_W]
    dist = cv2.distanceTransform(1 - fine, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * CELL_PX - CELL_PX / np.sqrt(2)
    return union, np.maximum(dist, 0.0).astype(np.float32)


@dataclass
class RasterMap:
    """The raster's occupancy: `#` cells as solid squares (exact shapely geometry) and the gripper."""

    cells: np.ndarray  # (rows, cols) class ids
    union: object  # shapely geometry of the `#` squares in workspace px, None without any
    grid: np.ndarray  # (GRID_H, GRID_W) px from each action-grid cell centre to the squares
    gripper: tuple[float, float] | None

    @classmethod
    def of(cls, raster: str) -> RasterMap:
        cells = cells_from_raster(raster)
        rows, cols = cells.shape
        if WIDTH % cols or HEIGHT % rows or WIDTH // cols != HEIGHT // rows or (WIDTH // cols) % CELL_PX:
            raise ValueError(f"the shield needs square raster cells, a multiple of the {CELL_PX} px action grid, "
                             f"over {WIDTH}x{HEIGHT}; got a {cols}x{rows} raster")
        mask = np.ascontiguousarray(cells == OBSTACLE, dtype=np.uint8)
        union, grid = _obstacle_geometry(mask.tobytes(), rows, cols)
        return cls(cells, union, grid, find_gripper(cells))

    def clearance(self, p0: tuple[float, float], ends) -> np.ndarray:
        """Exact least distance (px) from the straight segments p0 -> each end (N x 2) to the `#` squares."""
        ends = np.asarray(ends, float).reshape(-1, 2)
        if self.union is None:
            return np.full(len(ends), 1e6)
        coords = np.empty((len(ends), 2, 2))
        coords[:, 0] = p0
        coords[:, 1] = ends
        return shapely.distance(self.union, shapely.linestrings(coords))


@lru_cache(maxsize=64)
def _raster_map(raster: str) -> RasterMap:
    """`RasterMap.of`, kept for the few rasters in use: a prompt routes to every entity of one raster."""
    return RasterMap.of(raster)


class Shield:
    """Replaces a MOVE whose swept gripper disk would touch the raster's obstacles (see the module doc).

    Args:
        radius: the gripper radius in px.
        margin: added to the radius for the shield's own choices: the detour's grid and waypoint.
        pass_margin: added to the radius for the policy's own MOVE (see the module doc).
    """

    def __init__(self, radius: float = GRIPPER_RADIUS, margin: float = QUANT_MARGIN, pass_margin: float = PASS_MARGIN):
        self.radius, self.margin, self.pass_margin = radius, margin, pass_margin

    @classmethod
    def perceived(cls) -> "Shield":
        """The shield for rasters perceived from a camera: `PERCEIVED_MARGIN` for both margins."""
        return cls(margin=PERCEIVED_MARGIN, pass_margin=PERCEIVED_MARGIN)

    def decide(self, raster: str, raw: object, previous: Decision | None = None) -> Decision:
        """The shield's decision for one policy output `raw` at the state shown by `raster`; `previous`:
        its decision at the episode's step before (None at the first step or unknown), which a GRIP
        after a detour is deferred by (see the module doc)."""
        action, _ = dsl.try_parse(raw)
        if not isinstance(action, dsl.Move):
            proposed = dsl.format_action(action) if action is not None else (raw if isinstance(raw, str) else "")
            heading = previous.heading if previous is not None else None  # set on detours only
            if isinstance(action, dsl.Grip) and heading is not None:
                on = self._move(raster, dsl.parse(heading))
                if on.kind != "stop":
                    return Decision("detour", proposed, on.executed, f"{proposed} deferred: the detour to {heading} "
                                    f"has not arrived; {'on to it' if on.kind == 'pass' else on.reason}",
                                    on.gripper, on.heading)
            return Decision("pass", proposed, proposed)
        return self._move(raster, action)

    def route(self, raster: str, x: int, y: int, reach: float = GOAL_TOL) -> Decision:
        """How the gripper shown in `raster` gets to grid cell (x, y): "pass" when the straight MOVE is
        clear or the gripper is within `reach` px of the cell already, "detour" with the first waypoint
        (`executed`) of the raster path, "stop" when the raster holds no way. The decision the shield would
        take on MOVE(x,y), with the goal allowed `reach` px from the cell (the "slots-facts" prompt's `Ways:`)."""
        rm = _raster_map(raster)
        move = dsl.Move(int(x), int(y))
        if rm.gripper is not None and math.dist(rm.gripper, grid_to_px(x, y)) <= reach:
            proposed = dsl.format_action(move)
            return Decision("pass", proposed, proposed, gripper=rm.gripper)
        return self._move(raster, move, reach, rm)

    def _move(self, raster: str, action: dsl.Move, goal_tol: float = GOAL_TOL, rm: RasterMap | None = None) -> Decision:
        """The decision for a MOVE (steps 1-4 of the module doc)."""
        proposed = dsl.format_action(action)
        rm = rm if rm is not None else RasterMap.of(raster)
        start = rm.gripper
        if start is None:
            return Decision("stop", proposed, None, "no gripper in the raster")
        dest = grid_to_px(action.x, action.y)
        here = float(rm.clearance(start, [start])[0])
        # A gripper already inside the margin (its estimate is off by a few px) may move on as long as
        # it gets no more than SLACK closer.
        if rm.clearance(start, [dest])[0] >= min(self.radius + self.pass_margin, here - SLACK):
            return Decision("pass", proposed, proposed, gripper=start)
        need = min(self.radius + self.margin, here - SLACK)
        free = rm.grid >= need
        goal = (action.y, action.x)
        if not free[goal]:
            # The squares may over-cover a safe cell by up to 15 px: aim for the nearest cell they clear.
            goal = pl.nearest_free_cell(free, dest, goal_tol)
            if goal is None:
                return Decision("stop", proposed, None, f"target cell ({action.x},{action.y}) lies within "
                                f"{self.radius + self.margin:.0f} px of the raster's obstacles", start)
        s_rc = px_to_grid(*start)[::-1]
        path = pl.astar(free, s_rc, goal)
        if path is None:
            return Decision("stop", proposed, None, "no collision-free path on the raster", start)
        pts = np.stack([path[:, 1] * CELL_PX + CELL_PX / 2, path[:, 0] * CELL_PX + CELL_PX / 2], axis=1)
        ok = np.flatnonzero(rm.clearance(start, pts) >= need)
        ok = ok[ok > 0]  # staying on the start cell is no progress
        if not len(ok):
            return Decision("stop", proposed, None, "no clear first step on the raster path", start)
        last = int(ok.max())
        row, col = path[last]
        waypoint = dsl.format_action(dsl.Move(int(col), int(row)))
        return Decision("detour", proposed, waypoint, f"straight sweep touches the raster's obstacles; "
                        f"first waypoint of a {len(path)}-cell path", start,
                        heading=proposed if last < len(path) - 1 else None)
