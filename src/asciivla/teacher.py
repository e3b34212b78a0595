"""The expert: ground-truth access, configuration-space A*, deterministic grip rules.

From any non-terminal state it returns one DSL action:
- infeasible scene (label from the geometry): `UNREACHABLE(<subtype>)`, from the very first step;
- place subgoal: holding the wrong object -> `GRIP(DROP)`; holding the right one -> move to the
  target, then `GRIP(DROP)` there; holding nothing -> move to the object (wherever it lies now),
  then `GRIP(PICK)`;
- visit subgoal: move to the target (a zero-length MOVE if already there, since only a MOVE visits).
A move is planned with A* on the action grid over obstacles inflated by the gripper radius plus
`PLAN_MARGIN`, and shortcut to the farthest path cell that one straight MOVE reaches with clearance
`VERIFY_MARGIN`, checked by the simulator's own swept-disk test. States a learner reaches that sit
closer to obstacles than the margins are handled by relaxing the inflation step by step.
"""

from __future__ import annotations

import math

from . import dsl
from . import planner as pl
from .generate import label_scene
from .scene import GRASP_THRESHOLD, PLACE_THRESHOLD, VISIT_THRESHOLD, Scene, grid_to_px, px_to_grid
from .sim import State, swept_collides


class Teacher:
    """Expert policy for one scene (build once per episode; `act` is cheap)."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.cs = pl.CSpace.of(scene)
        self.label = label_scene(scene, self.cs)
        r = scene.gripper.radius
        self._radii = (r + pl.PLAN_MARGIN, r + pl.VERIFY_MARGIN, r + 1.0)

    def act(self, state: State) -> str:
        return dsl.format_action(self.action(state))

    def action(self, state: State) -> dsl.Action:
        if state.done:
            raise ValueError("the episode is over")
        if self.label != "REACHABLE":
            return dsl.Unreachable(self.label)
        scene = self.scene
        goal = scene.plan[state.progress]
        tgt = scene.target(goal.target)
        if goal.kind == "visit":
            return self.move_toward(state.gripper, (tgt.x, tgt.y))
        if state.held is not None and state.held != goal.obj:
            return dsl.Grip("DROP")
        if state.held == goal.obj:
            if math.dist(state.gripper, (tgt.x, tgt.y)) <= PLACE_THRESHOLD - 2:
                return dsl.Grip("DROP")
            return self.move_toward(state.gripper, (tgt.x, tgt.y))
        pos = state.object_pos(goal.obj)
        near = sorted((math.dist(p, state.gripper), c) for c, p in state.objects)
        if math.dist(pos, state.gripper) <= GRASP_THRESHOLD - 2 and near[0][1] == goal.obj:
            return dsl.Grip("PICK")
        return self.move_toward(state.gripper, pos)

    def move_toward(self, start: tuple[float, float], point: tuple[float, float]) -> dsl.Move:
        """The next MOVE on a collision-free way from `start` to (within reach of) `point`."""
        scene = self.scene
        tol = min(VISIT_THRESHOLD, GRASP_THRESHOLD, PLACE_THRESHOLD) - 8
        s_rc = px_to_grid(*start)[::-1]
        for radius in self._radii:
            free = self.cs.grid_free(radius)
            goal = pl.nearest_free_cell(free, point, tol)
            if goal is None:
                continue
            if s_rc == goal:
                return dsl.Move(goal[1], goal[0])
            path = pl.astar(free, s_rc, goal)
            if path is None:
                continue
            for check in (self._radii[1], scene.gripper.radius + 0.5):
                k = pl.shortcut_first(scene, start, path, check)
                if k is not None:
                    row, col = path[k]
                    return dsl.Move(int(col), int(row))
        # Last resort (a pocket only the exact radius fits): head straight for the point's cell.
        gx, gy = px_to_grid(*point)
        if not swept_collides(scene, start, grid_to_px(gx, gy), scene.gripper.radius):
            return dsl.Move(gx, gy)
        cx, cy = px_to_grid(*start)
        return dsl.Move(cx, cy)
