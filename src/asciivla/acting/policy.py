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


class TeacherPolicy:
    """The A* expert, reading the privileged scene and state (`ways`: detours through the way points
    of the "ways" prompt profile, `teacher.Teacher`)."""

    name = "teacher"

    def __init__(self, cache: int = 256, ways: bool = False):
        self._teachers: OrderedDict[int, tuple] = OrderedDict()
        self._cache = cache
        self.ways = ways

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
            out.append(self.teacher_for(ob.scene).act(ob.state))
        return out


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
