"""What an action would do from a state: the simulator's verdict and the teacher's cost-to-go.

Imitation only ever shows the model the teacher's action. From any state the simulator can also say,
exactly and for free, what any other action would do; `Judge` turns that into a label per action:

- `reason`: "ok", or the first way it fails: `invalid` (does not parse), `collision`,
  `false_unreachable` (UNREACHABLE in a reachable scene), `wrong_subtype` (the wrong UNREACHABLE),
  `missed_unreachable` (anything but UNREACHABLE in an unreachable scene), `grip_miss` (PICK with
  nothing in reach, or while holding), `repick_placed` (PICK of an object an earlier clause already
  put on its marker), `wrong_pick` (PICK of an object no remaining clause asks for now), `bad_drop`
  (DROP with nothing held, or of the clause's object away from its marker), `repeat` (the MOVE the
  policy made last, which moves nothing), `no_progress` (a MOVE after which the teacher's cost-to-go
  is not lower).
- `score`: the drop in the teacher's cost-to-go minus the action's own cost, in grid cells
  (`cost_to_go`: the teacher's remaining path length plus `STEP_COST` per action). The teacher's
  own action scores 0 (it is memoryless: its way from the next state is the rest of its way from
  this one); every action that ends the episode in failure scores `-FAIL_COST`.

`proposals` lists alternative actions worth judging beside the policy's own: the failure modes a
small controller shows (the straight MOVE at the clause's entity through whatever lies between, the
last MOVE again, an early grip, a re-pick of a placed object, UNREACHABLE in a reachable scene and
the wrong subtype in an unreachable one, the teacher's waypoint off by a few cells).
Pure Python over the scene and state: no model, no torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from . import dsl, sim
from .scene import GRID_H, GRID_W, Scene, px_to_grid
from .teacher import Teacher

STEP_COST = 5.0  # grid cells an action costs beside its travel (a grip, a waypoint's settling)
FAIL_COST = 200.0  # the score of an action that ends the episode in failure (collision, false UNREACHABLE, ...)
JITTER = 4  # cells: the teacher's waypoint shifted by this much is one of the proposals
REASONS = ("ok", "invalid", "collision", "false_unreachable", "wrong_subtype", "missed_unreachable", "grip_miss",
           "repick_placed", "wrong_pick", "bad_drop", "repeat", "no_progress")


@dataclass(frozen=True)
class Verdict:
    action: str  # the judged text: canonical where it parses, else as given
    reason: str  # "ok" or one of REASONS
    score: float  # cells of teacher cost-to-go gained, minus the action's own cost (0 for the teacher's)

    @property
    def bad(self) -> bool:
        return self.reason != "ok"

    def record(self) -> dict:
        return {"action": self.action, "reason": self.reason, "score": round(self.score, 2)}


def _action_cost(state: sim.State, act: dsl.Action) -> float:
    if isinstance(act, dsl.Move):
        x, y = px_to_grid(*state.gripper)
        return math.hypot(act.x - x, act.y - y) + STEP_COST
    return STEP_COST


class Judge:
    """Judges actions in one scene (build once per episode; the teacher and its plans are shared).

    Args:
        scene: the episode's scene.
        teacher: its `Teacher` (built here when not given).
    """

    def __init__(self, scene: Scene, teacher: Teacher | None = None):
        self.scene = scene
        self.teacher = teacher or Teacher(scene)
        self._ctg: dict[sim.State, float] = {}

    def cost_to_go(self, state: sim.State) -> float:
        """Cells the teacher travels from `state` to the end of the instruction, plus `STEP_COST` per
        action; `FAIL_COST` more where the teacher itself cannot finish within the horizon."""
        if state.done:
            return 0.0 if sim.is_success(self.scene, state) else FAIL_COST
        key = _free_of_time(state)
        if key in self._ctg:
            return self._ctg[key]
        cost, s, seen = 0.0, state, []
        for _ in range(sim.HORIZON):
            if s.done:
                break
            k = _free_of_time(s)
            if k in self._ctg:
                cost += self._ctg[k]
                s = None
                break
            seen.append((k, cost))
            act = self.teacher.action(s)
            cost += _action_cost(s, act)
            s, _ = sim.step(self.scene, _free_of_time(s), act)
        if s is not None and not (s.done and sim.is_success(self.scene, s)):
            cost += FAIL_COST
        for k, c in seen:  # every state on the teacher's way has the rest of the way as its cost
            self._ctg[k] = cost - c
        return self._ctg[key]

    def judge(self, state: sim.State, text: str, previous: str | None = None) -> Verdict:
        """The verdict on running `text` from `state`; `previous` is the action that ran last (for `repeat`)."""
        act, _ = dsl.try_parse(text)
        if act is None:
            return Verdict(str(text), "invalid", -FAIL_COST)
        canon = dsl.format_action(act)
        scene = self.scene
        if scene.label != "REACHABLE":
            if isinstance(act, dsl.Unreachable):
                return Verdict(canon, "ok" if act.reason == scene.label else "wrong_subtype",
                               0.0 if act.reason == scene.label else -FAIL_COST)
            new, res = sim.step(scene, _free_of_time(state), act)
            if res.outcome is sim.Outcome.COLLISION:
                return Verdict(canon, "collision", -FAIL_COST)
            return Verdict(canon, "missed_unreachable", -_action_cost(state, act))
        if isinstance(act, dsl.Unreachable):
            return Verdict(canon, "false_unreachable", -FAIL_COST)
        new, res = sim.step(scene, _free_of_time(state), act)
        if res.outcome is sim.Outcome.COLLISION:
            return Verdict(canon, "collision", -FAIL_COST)
        score = self.cost_to_go(state) - _action_cost(state, act) - self.cost_to_go(new)
        if isinstance(act, dsl.Grip):
            return Verdict(canon, self._grip_reason(state, act, res), score)
        if previous == canon and new.gripper == state.gripper:
            return Verdict(canon, "repeat", score)
        if res.outcome is not sim.Outcome.SUCCESS and self.cost_to_go(new) >= self.cost_to_go(state):
            return Verdict(canon, "no_progress", score)
        return Verdict(canon, "ok", score)

    def _grip_reason(self, state: sim.State, act: dsl.Grip, res: sim.StepResult) -> str:
        plan = self.scene.plan
        goal = plan[state.progress] if state.progress < len(plan) else None
        if act.mode == "PICK":
            if res.event is sim.Event.PICK_MISSED:
                return "grip_miss"
            picked = _nearest_object(state)
            placed = {g.obj for g in plan[:state.progress] if g.kind == "place"}
            if picked in placed:
                return "repick_placed"
            if goal is None or goal.kind != "place" or goal.obj != picked:
                return "wrong_pick"
            return "ok"
        if res.event is sim.Event.DROP_EMPTY:
            return "bad_drop"
        if goal is not None and goal.kind == "place" and state.held == goal.obj and not res.subgoal_done:
            return "bad_drop"
        return "ok"

    def proposals(self, state: sim.State, previous: str | None = None) -> list[str]:
        """Alternative actions worth judging from `state` (module docstring), canonical and distinct."""
        # in the order `choose_rejected` prefers them: the mistakes a small controller makes most first
        scene, out = self.scene, []
        if scene.label != "REACHABLE":
            out += [f"UNREACHABLE({r})" for r in dsl.REASONS if r != scene.label]
        point = self._clause_point(state)
        if point is not None:
            gx, gy = px_to_grid(*point)
            out.append(f"MOVE({gx},{gy})")
        if previous is not None and previous.startswith("MOVE("):
            out.append(previous)
        placed = [g.obj for g in scene.plan[:state.progress] if g.kind == "place"]
        for color in placed[:1]:
            pos = state.object_pos(color)
            if pos is not None:
                out.append(f"MOVE({px_to_grid(*pos)[0]},{px_to_grid(*pos)[1]})")
        teacher = self.teacher.action(state) if scene.label == "REACHABLE" else None
        if isinstance(teacher, dsl.Move):
            x = min(max(teacher.x + JITTER, 0), GRID_W - 1)
            y = min(max(teacher.y - JITTER, 0), GRID_H - 1)
            out.append(f"MOVE({x},{y})")
            out.append("GRIP(PICK)" if state.held is None else "GRIP(DROP)")
        if scene.label == "REACHABLE":
            out.append("UNREACHABLE(BLOCKED)" if scene.regime == "complex" else "UNREACHABLE(NARROW)")
        mine = dsl.format_action(teacher) if teacher is not None else None
        return [a for a in dict.fromkeys(out) if a != mine]

    def _clause_point(self, state: sim.State) -> tuple[float, float] | None:
        """Where the current clause sends the gripper next: its object (to pick) or its marker."""
        plan = self.scene.plan
        if state.progress >= len(plan):
            return None
        goal = plan[state.progress]
        tgt = self.scene.target(goal.target)
        if goal.kind == "place" and state.held != goal.obj:
            return state.object_pos(goal.obj)
        return (tgt.x, tgt.y) if tgt is not None else None


def _free_of_time(state: sim.State) -> sim.State:
    """The state with its step counter at 0: cost-to-go and verdicts do not depend on the clock (the
    horizon is the rollout's business), so states that differ only in `t` share one entry."""
    return state if state.t == 0 else replace(state, t=0)


def _nearest_object(state: sim.State) -> str | None:
    near = sorted((math.dist(p, state.gripper), c) for c, p in state.objects)
    return near[0][1] if near else None


def choose_rejected(policy: Verdict | None, others: list[Verdict], teacher: str) -> Verdict | None:
    """The row's rejected action: the policy's own when it is bad (its own mistakes teach most), else
    the first bad proposal in `proposals` order; None when nothing judged is bad. Never the teacher's."""
    if policy is not None and policy.bad and policy.action != teacher:
        return policy
    return next((v for v in others if v.bad and v.action != teacher), None)


def judge_log(log, alternatives: bool = True, judge: Judge | None = None) -> None:
    """Judge every step of a finished rollout log (`acting.rollout.EpisodeLog`) in place: each step's
    `consequence` gets the verdict on the policy's raw output, the verdicts on `proposals` (with
    `alternatives`), and the rejected one of them (`choose_rejected`) against the step's teacher
    label. A step's previous action is what ran before it (a shield's waypoint where one ran)."""
    judge = judge or Judge(log.scene)
    previous = None
    for st in log.steps:
        teacher = st.teacher if st.teacher is not None else judge.teacher.act(st.state)
        own = judge.judge(st.state, st.raw, previous)
        others = [judge.judge(st.state, a, previous) for a in judge.proposals(st.state, previous)] if alternatives else []
        others = [v for v in others if v.action != own.action]
        rej = choose_rejected(own, others, teacher)
        st.consequence = {"policy": own.record(), "rejected": rej.record() if rej else None,
                          "candidates": [own.record()] + [v.record() for v in others]}
        previous = st.action


__all__ = ["judge_log", "Judge", "Verdict", "choose_rejected", "REASONS", "FAIL_COST", "STEP_COST"]
