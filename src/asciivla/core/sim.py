"""Pure dynamics of the benchmark: `step(scene, state, action) -> (state, StepResult)`.

MOVE(x,y) moves the gripper in a straight line to the centre of grid cell (x, y); if the swept disk
(a capsule of the gripper's radius) touches any obstacle, the episode ends with a collision and the
gripper stays where it was. A carried object moves with the gripper. GRIP(PICK) takes the nearest
object whose centre lies within `GRASP_THRESHOLD` of the gripper centre (a miss is a recorded no-op);
GRIP(DROP) puts the carried object down at the gripper centre.

The instruction's plan is checked in order and needs no DONE action: a "visit" subgoal is met when a
MOVE ends with the gripper centre within `VISIT_THRESHOLD` of the target; a "place" subgoal is met
when the named object is dropped with its centre within `PLACE_THRESHOLD` of the target.

An episode ends on success, collision, an UNREACHABLE declaration, an invalid (malformed or
out-of-range) action, a shield stop (`stop`: a safety layer refused the step, nothing moved), or
after `HORIZON` steps (timeout). Success in an unreachable scene means
declaring UNREACHABLE with the right subtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np
import shapely

from . import dsl
from .scene import GRASP_THRESHOLD, PLACE_THRESHOLD, VISIT_THRESHOLD, Scene, grid_to_px

HORIZON = 30


class Outcome(str, Enum):
    RUNNING = "running"
    SUCCESS = "success"
    COLLISION = "collision"
    UNREACHABLE = "unreachable"  # the policy declared UNREACHABLE (see StepResult.declared)
    INVALID = "invalid"
    TIMEOUT = "timeout"
    SHIELD_STOP = "shield_stop"  # a safety shield outside the simulator refused a MOVE (see `stop`)
    GUARD_STOP = "guard_stop"  # the progress guard ended an episode that kept repeating MOVEs (acting/guard.py)
    REFUSED = "refused"  # a camera run's perception refused the frame: no motion, no decision (not the controller's failure)


class Event(str, Enum):
    MOVED = "moved"
    PICKED = "picked"
    PICK_MISSED = "pick_missed"  # nothing within the grasp threshold, or already holding
    DROPPED = "dropped"
    DROP_EMPTY = "drop_empty"  # nothing held
    DECLARED = "declared"
    COLLIDED = "collided"
    REJECTED = "rejected"  # the action text did not parse
    STOPPED = "stopped"  # the shield stopped the episode in place of a MOVE


@dataclass(frozen=True)
class State:
    gripper: tuple[float, float]
    objects: tuple[tuple[str, tuple[float, float]], ...]  # (colour, centre), in scene order
    held: str | None = None
    progress: int = 0  # number of plan subgoals completed
    t: int = 0  # actions taken
    outcome: Outcome = Outcome.RUNNING
    declared: str | None = None  # subtype of an UNREACHABLE declaration

    @property
    def done(self) -> bool:
        return self.outcome is not Outcome.RUNNING

    def object_pos(self, color: str) -> tuple[float, float] | None:
        return next((p for c, p in self.objects if c == color), None)


@dataclass(frozen=True)
class StepResult:
    action: dsl.Action | None
    event: Event
    outcome: Outcome
    success: bool
    error: str | None = None
    subgoal_done: bool = False


def initial_state(scene: Scene) -> State:
    return State(gripper=(scene.gripper.x, scene.gripper.y), objects=tuple((o.color, (o.x, o.y)) for o in scene.objects))


def swept_collides(scene: Scene, p0: tuple[float, float], p1: tuple[float, float], radius: float) -> bool:
    """Does a disk of `radius` moving straight from p0 to p1 touch any obstacle? (exact, shapely)"""
    if not scene.obstacles:
        return False
    path = shapely.Point(p0) if p0 == p1 else shapely.LineString([p0, p1])
    return bool(shapely.dwithin(scene.obstacle_union, path, radius))


def swept_collides_many(scene: Scene, p0: tuple[float, float], ends: np.ndarray, radius: float) -> np.ndarray:
    """Vectorised `swept_collides` from one start to many end points (N x 2): bool array of N."""
    ends = np.asarray(ends, dtype=float).reshape(-1, 2)
    if not scene.obstacles:
        return np.zeros(len(ends), bool)
    coords = np.empty((len(ends), 2, 2))
    coords[:, 0] = p0
    coords[:, 1] = ends
    lines = shapely.linestrings(coords)
    return shapely.dwithin(scene.obstacle_union, lines, radius)


def _dist(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def is_success(scene: Scene, state: State) -> bool:
    if scene.label == "REACHABLE":
        return state.progress >= len(scene.plan)
    return state.outcome is Outcome.UNREACHABLE and state.declared == scene.label


def _finish(scene: Scene, state: State, result_kw: dict) -> tuple[State, StepResult]:
    if state.outcome is Outcome.RUNNING and scene.label == "REACHABLE" and state.progress >= len(scene.plan):
        state = replace(state, outcome=Outcome.SUCCESS)
    if state.outcome is Outcome.RUNNING and state.t >= HORIZON:
        state = replace(state, outcome=Outcome.TIMEOUT)
    return state, StepResult(outcome=state.outcome, success=is_success(scene, state), **result_kw)


def step(scene: Scene, state: State, action: str | dsl.Action) -> tuple[State, StepResult]:
    """Apply one action (DSL text or a parsed action) to a running state. Anything else (malformed
    text, None, a number, bytes, a list) is an invalid action: the episode ends with outcome INVALID."""
    if state.done:
        raise ValueError("step() on a finished episode")
    t = state.t + 1
    if not isinstance(action, (dsl.Move, dsl.Grip, dsl.Unreachable)):
        try:
            act = dsl.parse(action)
        except dsl.DSLError as e:
            s = replace(state, t=t, outcome=Outcome.INVALID)
            return _finish(scene, s, dict(action=None, event=Event.REJECTED, error=f"{type(e).__name__}: {e}"))
    else:
        act = action

    if isinstance(act, dsl.Unreachable):
        s = replace(state, t=t, outcome=Outcome.UNREACHABLE, declared=act.reason)
        return _finish(scene, s, dict(action=act, event=Event.DECLARED))

    goal = scene.plan[state.progress] if state.progress < len(scene.plan) else None
    objects = dict(state.objects)

    if isinstance(act, dsl.Move):
        dest = grid_to_px(act.x, act.y)
        if swept_collides(scene, state.gripper, dest, scene.gripper.radius):
            s = replace(state, t=t, outcome=Outcome.COLLISION)
            return _finish(scene, s, dict(action=act, event=Event.COLLIDED))
        if state.held is not None:
            objects[state.held] = dest
        progress = state.progress
        if goal is not None and goal.kind == "visit":
            tgt = scene.target(goal.target)
            if tgt is not None and _dist(dest, (tgt.x, tgt.y)) <= VISIT_THRESHOLD:
                progress += 1
        s = replace(state, gripper=dest, objects=tuple(objects.items()), progress=progress, t=t)
        return _finish(scene, s, dict(action=act, event=Event.MOVED, subgoal_done=progress > state.progress))

    assert isinstance(act, dsl.Grip)
    if act.mode == "PICK":
        if state.held is not None:
            return _finish(scene, replace(state, t=t), dict(action=act, event=Event.PICK_MISSED))
        near = [(c, _dist(p, state.gripper)) for c, p in state.objects]
        near = [(d, c) for c, d in near if d <= GRASP_THRESHOLD]
        if not near:
            return _finish(scene, replace(state, t=t), dict(action=act, event=Event.PICK_MISSED))
        color = min(near)[1]
        objects[color] = state.gripper  # the object snaps to the gripper centre
        s = replace(state, held=color, objects=tuple(objects.items()), t=t)
        return _finish(scene, s, dict(action=act, event=Event.PICKED))

    # DROP
    if state.held is None:
        return _finish(scene, replace(state, t=t), dict(action=act, event=Event.DROP_EMPTY))
    progress = state.progress
    if goal is not None and goal.kind == "place" and goal.obj == state.held:
        tgt = scene.target(goal.target)
        if tgt is not None and _dist(state.gripper, (tgt.x, tgt.y)) <= PLACE_THRESHOLD:
            progress += 1
    s = replace(state, held=None, progress=progress, t=t)
    return _finish(scene, s, dict(action=act, event=Event.DROPPED, subgoal_done=progress > state.progress))


def stop(scene: Scene, state: State, outcome: Outcome = Outcome.SHIELD_STOP) -> tuple[State, StepResult]:
    """End a running episode in place, with no motion: what a safety shield does instead of a MOVE
    it cannot make safe (`shield.py`), or the progress guard (`outcome` GUARD_STOP) instead of a MOVE
    repeated once too often. The step counts; the outcome is not a success."""
    if state.done:
        raise ValueError("stop() on a finished episode")
    s = replace(state, t=state.t + 1, outcome=outcome)
    return s, StepResult(action=None, event=Event.STOPPED, outcome=s.outcome, success=is_success(scene, s))
