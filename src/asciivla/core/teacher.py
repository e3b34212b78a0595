"""The expert: ground-truth access, configuration-space A*, deterministic grip rules.

From any non-terminal state it returns one DSL action:
- infeasible scene (label from the geometry): `UNREACHABLE(<subtype>)`, from the very first step;
- place subgoal: holding the wrong object -> `GRIP(DROP)`; holding the right one -> move to the
  target, then `GRIP(DROP)` there; holding nothing -> move to the object (wherever it lies now),
  then `GRIP(PICK)`;
- visit subgoal: move to the target (a zero-length MOVE if already there, since only a MOVE visits).
A move is planned with A* on the action grid over obstacles inflated by the gripper radius plus
`SAFE_PLAN_MARGIN`, and shortcut to the farthest path cell that one straight MOVE reaches with clearance
`SAFE_VERIFY_MARGIN`, checked by the simulator's own swept-disk test: a berth of two grid cells, so a
learner that copies the waypoint a cell or two off still clears (with the old 4 px clearance, the
teacher's own moves jittered by one cell collided in 16 % of reachable test episodes, now 1 %). Where that
berth does not exist (a goal close to an obstacle, a gap), or costs a way round more than
`BERTH_DETOUR` times as long (the horizon is 30 actions), the plan falls back to `PLAN_MARGIN` /
`VERIFY_MARGIN`; states a learner reaches that sit closer to obstacles than the margins are handled
by relaxing the inflation step by step.

With `ways=True` (the data of the "ways" prompt profile) a detour goes through the way points that
profile lists (`ways.way_points` of the scene's raster: obstacle box corners moved out by the berth):
when the A* move is not the last leg, the teacher moves instead to the listed point that one straight,
clear move reaches and from which A* finishes shortest, if that way is at most `WAY_DETOUR` times the
A* way (+ 2 cells); else it keeps the A* waypoint. The label of a detour is then a point in the prompt.
"""

from __future__ import annotations

import math

import numpy as np

from . import dsl
from . import planner as pl
from .scene import CELL_PX, GRASP_THRESHOLD, PLACE_THRESHOLD, VISIT_THRESHOLD, Scene, grid_to_px, px_to_grid
from .scenes import label_scene
from .sim import State, swept_collides, swept_collides_many

WAY_DETOUR = 1.15  # a way-point detour may be this much longer than the A* way (+ 2 cells)


class Teacher:
    """Expert policy for one scene (build once per episode; `act` is cheap)."""

    def __init__(self, scene: Scene, ways: bool = False):
        self.scene = scene
        self.ways = _scene_ways(scene) if ways else None
        # their centres in px, for the swept test from each state (computed once per scene)
        self._ways_px = np.array([grid_to_px(x, y) for x, y in self.ways]) if self.ways else None
        self.cs = pl.CSpace.of(scene)
        self.label = label_scene(scene, self.cs)
        r = scene.gripper.radius
        # (inflation of the A* grid, clearances its straight shortcut may have), widest first
        self._tiers = ((r + pl.SAFE_PLAN_MARGIN, (r + pl.SAFE_VERIFY_MARGIN,)),
                       (r + pl.PLAN_MARGIN, (r + pl.VERIFY_MARGIN, r + 0.5)),
                       (r + pl.VERIFY_MARGIN, (r + pl.VERIFY_MARGIN, r + 0.5)),
                       (r + 1.0, (r + pl.VERIFY_MARGIN, r + 0.5)))

    def _plan(self, s_rc: tuple[int, int], radius: float, point: tuple[float, float]):
        """A* path (row, col cells) from `s_rc` to the free cell nearest `point` (within reach of it) on the
        grid inflated by `radius`; a single cell when already there; None without a goal cell or a path."""
        free = self.cs.grid_free(radius)
        goal = pl.nearest_free_cell(free, point, min(VISIT_THRESHOLD, GRASP_THRESHOLD, PLACE_THRESHOLD) - 8)
        if goal is None:
            return None
        if s_rc == goal:
            return np.array([goal])
        return pl.astar(free, s_rc, goal)

    def act(self, state: State) -> str:
        return dsl.format_action(self.action(state))

    def action(self, state: State) -> dsl.Action:
        got = self._decide(state)
        return self.move_toward(state.gripper, got) if isinstance(got, tuple) else got

    def goal_point(self, state: State) -> tuple[float, float] | None:
        """The point (px) the teacher's MOVE at `state` heads for (an object to pick, a target to visit or
        place on); None when its action is not a MOVE."""
        got = self._decide(state)
        return got if isinstance(got, tuple) else None

    def _decide(self, state: State) -> dsl.Action | tuple[float, float]:
        """The action at `state`, or the point to move toward when it is a MOVE."""
        if state.done:
            raise ValueError("the episode is over")
        if self.label != "REACHABLE":
            return dsl.Unreachable(self.label)
        scene = self.scene
        goal = scene.plan[state.progress]
        tgt = scene.target(goal.target)
        if goal.kind == "visit":
            return (tgt.x, tgt.y)
        if state.held is not None and state.held != goal.obj:
            return dsl.Grip("DROP")
        if state.held == goal.obj:
            if math.dist(state.gripper, (tgt.x, tgt.y)) <= PLACE_THRESHOLD - 2:
                return dsl.Grip("DROP")
            return (tgt.x, tgt.y)
        pos = state.object_pos(goal.obj)
        near = sorted((math.dist(p, state.gripper), c) for c, p in state.objects)
        if math.dist(pos, state.gripper) <= GRASP_THRESHOLD - 2 and near[0][1] == goal.obj:
            return dsl.Grip("PICK")
        return tuple(pos)

    def move_toward(self, start: tuple[float, float], point: tuple[float, float]) -> dsl.Move:
        """The next MOVE on a collision-free way from `start` to (within reach of) `point`."""
        scene = self.scene
        s_rc = px_to_grid(*start)[::-1]
        plans: dict[int, object] = {}

        def plan(i: int):  # tier i's path, planned once and only when asked for
            if i not in plans:
                plans[i] = self._plan(s_rc, self._tiers[i][0], point)
            return plans[i]

        berth, usual = plan(0), plan(1)
        if berth is not None and usual is not None and len(berth) > 1 and len(usual) > 1 \
                and _length(berth) > pl.BERTH_DETOUR * _length(usual) + 2 * CELL_PX:
            plans[0] = None  # the berth costs a long way round (another side of an obstacle): take the usual plan
        for i, (_, checks) in enumerate(self._tiers):
            path = plan(i)
            if path is None:
                continue
            if len(path) == 1:  # already at the goal cell: a zero-length MOVE
                return dsl.Move(int(path[0][1]), int(path[0][0]))
            for check in checks:
                k = pl.shortcut_first(scene, start, path, check)
                if k is not None:
                    row, col = path[k]
                    if self.ways is not None and k < len(path) - 1 and i <= 1:
                        way = self._way(start, path, k, i, check, point)
                        if way is not None:
                            return way
                    return dsl.Move(int(col), int(row))
        # Last resort (a pocket only the exact radius fits): head straight for the point's cell.
        gx, gy = px_to_grid(*point)
        if not swept_collides(scene, start, grid_to_px(gx, gy), scene.gripper.radius):
            return dsl.Move(gx, gy)
        cx, cy = px_to_grid(*start)
        return dsl.Move(cx, cy)

    def _way(self, start, path, k: int, tier: int, check: float, point) -> dsl.Move | None:
        """The listed way point to detour through instead of A*'s waypoint `path[k]` (see the module
        docstring), or None when none is clear, finishes, and is short enough."""
        if not self.ways:
            return None
        pts = self._ways_px
        far = np.hypot(pts[:, 0] - start[0], pts[:, 1] - start[1]) > 2 * CELL_PX
        clear = far & ~swept_collides_many(self.scene, start, pts, check)
        if not clear.any():
            return None
        row, col = path[k]
        own = math.dist(start, grid_to_px(int(col), int(row))) + _length(path[k:])
        left = _length(path)  # A*'s way to the goal from here: a way point must bring the goal closer
        best, best_cost = None, WAY_DETOUR * own + 2 * CELL_PX
        for j in np.flatnonzero(clear):
            x, y = self.ways[j]
            rest = self._plan((y, x), self._tiers[tier][0], point)
            if rest is None:
                continue
            after = _length(rest) if len(rest) > 1 else 0.0
            cost = math.dist(start, pts[j]) + after
            if after < left - 2 * CELL_PX and cost < best_cost:  # progress on A*'s distance: no cycles
                best, best_cost = (x, y), cost
        return None if best is None else dsl.Move(int(best[0]), int(best[1]))


def _scene_ways(scene: Scene) -> list[tuple[int, int]]:
    """The way points the "ways" prompt lists for this scene's obstacles (from its raster at the start)."""
    from .render import encode_scene
    from .ways import way_points

    return [p for pts in way_points(encode_scene(scene)) for p in pts]


def _length(path) -> float:
    """Length in px of a grid path (row, col cells)."""
    return float(np.hypot(*np.diff(np.asarray(path, float), axis=0).T).sum()) * CELL_PX
