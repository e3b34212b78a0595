"""The batched policy interface, and the built-in `teacher` and `random` policies (no model, no torch)."""

from __future__ import annotations

from collections import OrderedDict
from typing import Protocol, Sequence

import numpy as np

from ..core import dsl
from ..core.scene import GRID_H, GRID_W, Scene
from .observation import Observation


class Policy(Protocol):
    name: str

    def act(self, batch: Sequence[Observation]) -> list[str]:
        """One raw action text per observation (may be malformed: the env records that)."""
        ...


TEACHERS = ("astar", "ways", "via")  # the teachers that label data (`generate --teacher`, `dagger-collect --teacher`)


def teacher_policy(name: str = "astar") -> "TeacherPolicy":
    """The labelling teacher called `name` (one of `TEACHERS`)."""
    if name not in TEACHERS:
        raise ValueError(f"teacher must be one of {', '.join(TEACHERS)}, got {name!r}")
    return TeacherPolicy(ways=name == "ways", via=name == "via")


class TeacherPolicy:
    """The A* expert, reading the privileged scene and state (`ways`: detours through the way points
    of the "ways" prompt profile, `teacher.Teacher`; `via`: see `via_move`)."""

    name = "teacher"

    def __init__(self, cache: int = 256, ways: bool = False, via: bool = False):
        self._teachers: OrderedDict[int, tuple] = OrderedDict()
        self._cache = cache
        self.ways = ways
        self.via = via

    def teacher_for(self, scene: Scene):
        from ..core.teacher import Teacher

        key = id(scene)  # scenes are immutable; the entry keeps its scene alive, so ids stay unique
        hit = self._teachers.get(key)
        if hit is None or hit[0] is not scene:
            hit = self._teachers[key] = (scene, Teacher(scene, ways=self.ways))
            if len(self._teachers) > self._cache:
                self._teachers.popitem(last=False)
        return hit[1]

    def act(self, batch: Sequence[Observation]) -> list[str]:
        out = []
        for ob in batch:
            if ob.scene is None or ob.state is None:
                raise ValueError("the teacher needs the privileged scene and state in each observation")
            teacher = self.teacher_for(ob.scene)
            action = teacher.action(ob.state)
            if self.via and isinstance(action, dsl.Move):
                action = via_move(teacher, ob, action)
            out.append(dsl.format_action(action))
        return out


VIA_MATCH = 4  # grid cells between the teacher's goal and the raster-read entity that stands for it


def via_move(teacher, ob: Observation, move: dsl.Move) -> dsl.Move:
    """The "via" teacher's MOVE: where the teacher heads for an entity that the prompt's Ways line lists
    with a via point (`prompts.route_entries` of the raster the policy sees), the MOVE to that point when
    it is collision-free in the simulator; else the A* teacher's own `move`. The detours of its data are
    then the numbers the prompt shows."""
    import math

    from ..core.scene import grid_to_px, px_to_grid
    from ..core.sim import swept_collides
    from .prompts import route_entries

    point = teacher.goal_point(ob.state)
    if point is None:
        return move
    gx, gy = px_to_grid(*point)
    near = [(math.hypot(x - gx, y - gy), way, via) for _, _, x, y, way, via in route_entries(ob.ascii)]
    if not near:
        return move
    dist, way, via = min(near, key=lambda e: e[0])
    if dist > VIA_MATCH or way != "via":
        return move
    if swept_collides(ob.scene, ob.state.gripper, grid_to_px(*via), ob.scene.gripper.radius):
        return move
    return dsl.Move(*via)


class RandomPolicy:
    """Uniform over the DSL: MOVE anywhere (80%), a grip (10%), an UNREACHABLE subtype (10%)."""

    name = "random"

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def act(self, batch: Sequence[Observation]) -> list[str]:
        out = []
        for _ in batch:
            u = self.rng.random()
            if u < 0.8:
                a = dsl.Move(int(self.rng.integers(GRID_W)), int(self.rng.integers(GRID_H)))
            elif u < 0.9:
                a = dsl.Grip(str(self.rng.choice(dsl.GRIP_MODES)))
            else:
                a = dsl.Unreachable(str(self.rng.choice(dsl.REASONS)))
            out.append(dsl.format_action(a))
        return out
