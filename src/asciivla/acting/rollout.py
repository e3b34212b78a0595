"""Closed-loop rollouts of many episodes in lockstep, so each policy call is one batch.

`run_episodes` keeps up to `batch_size` episodes alive; whenever one ends the next spec takes its
slot (continuous batching). Every step is logged with the observation the policy saw, its raw output,
the parsed action or the parse error, the simulator's event, and optionally the teacher's action for
the very same state (DAgger relabeling). Malformed outputs are recorded failures, never exceptions.

With a `shield.Shield`, each output passes the shield before the simulator: the step logs the
shield's decision, `action` is what ran (the detour's waypoint, none after a shield stop), and the
next prompt's history shows that, so the policy sees the truth of its own episode.

With `guard`, the progress guard (`guard.py`) sees each output first: a MOVE the controller already
proposed from the same place is replaced by its best other candidate (`raw` is then that candidate
and the step's `guard` records what was replaced), before the shield.

With `camera` (a factory of per-episode cameras, e.g. `real.camera_eval.SyntheticEpisodeCamera`) the
policy reads what perception makes of a photo of each state instead of the simulator's raster; a frame
perception refuses ends the episode as REFUSED, with its reason, no motion.
"""

from __future__ import annotations

import time

from dataclasses import dataclass, field, replace
from typing import Callable, Protocol, Sequence

import numpy as np

from ..core import dsl, sim
from ..core.scene import Scene
from ..core.scenes import generate_scene
from ..core.shield import Decision, Shield, what_runs
from ..core.splits import split_of
from ..core.wording import reword
from .guard import EpisodeGuard, GuardEvent, guard_batch
from .observation import Observation, observe, observe_scene
from .policy import Policy, teacher_policy


@dataclass(frozen=True)
class EpisodeSpec:
    regime: str
    seed: int
    wording: str = "templates"  # the instruction's language (`core.wording`): templates | train | held-out

    def scene(self) -> Scene:
        """The episode's scene, its instruction in this spec's wording."""
        return reword(generate_scene(self.seed, self.regime), self.wording)

    @property
    def split(self) -> str:
        return split_of(self.seed)


@dataclass
class StepLog:
    t: int  # index of this decision in the episode (0-based)
    raster: str
    actions_before: tuple[str, ...]
    raw: str  # the policy's raw output
    action: str | None  # canonical text of the action that ran (parsed `raw`, or the shield's waypoint); None if none
    error: str | None
    event: str
    outcome: str  # episode outcome after this step ("running" while it goes on)
    state: sim.State  # the state the policy saw (privileged; for relabeling and replays)
    teacher: str | None = None  # the teacher's action for this state, when asked for
    rgb96: np.ndarray | None = None  # the 54x96 frame the policy could see, when asked for
    shield: Decision | None = None  # the shield's decision on `raw`, in shielded runs
    guard: GuardEvent | None = None  # the progress guard's replacement of the controller's first proposal
    consequence: dict | None = None  # what the simulator says of this output and others (`consequences.judge_log`)
    decide_s: float | None = None  # seconds of the lockstep pass that decided this step (policy call + guard)
    camera: dict | None = None  # camera runs: what perception reported of this step's frame (`EpisodeCamera.info`)


@dataclass
class EpisodeLog:
    spec: EpisodeSpec
    scene: Scene
    steps: list[StepLog] = field(default_factory=list)
    final: sim.State | None = None
    refused: str | None = None  # camera runs: why perception refused the frame that ended the episode

    @property
    def outcome(self) -> str:
        return self.final.outcome.value

    @property
    def success(self) -> bool:
        return sim.is_success(self.scene, self.final)

    @property
    def declared(self) -> str | None:
        return self.final.declared

    @property
    def n_invalid(self) -> int:
        return sum(1 for s in self.steps if s.action is None and s.event != sim.Event.STOPPED.value)

    @property
    def shielded(self) -> bool:
        return any(s.shield is not None for s in self.steps)

    @property
    def n_guarded(self) -> int:
        """Steps where the progress guard replaced a repeated MOVE (not its stop)."""
        return sum(1 for s in self.steps if s.guard is not None and not s.guard.stop)

    @property
    def n_detours(self) -> int:
        """MOVEs the shield replaced by a detour waypoint (not the GRIPs it deferred)."""
        return sum(1 for s in self.steps if s.shield is not None and s.shield.kind == "detour" and not s.shield.deferred)

    def observations(self) -> list[Observation]:
        """The observation of every step, as the policy saw it, rebuilt from the log."""
        return [observe(self.scene.instruction, s.raster, self.steps[:i], rgb=s.rgb96, scene=self.scene, state=s.state)
                for i, s in enumerate(self.steps)]


class EpisodeCamera(Protocol):
    """One episode's camera and perception (`run_episodes(camera=...)`)."""

    refused: str | None  # why the last frame was refused
    info: dict  # what perception reported of the last frame taken (timing, gripper error, ...)

    def raster(self, state: sim.State, grip: str | None) -> str | None:
        """The perceived raster of a photo of `state`, or None when perception refuses the frame;
        `grip` is the GRIP mode that ran since the previous frame."""


def _grip_since(log: EpisodeLog) -> str | None:
    """The GRIP mode the episode's last step ran, if it was a GRIP (what a camera's memory needs)."""
    act, _ = dsl.try_parse(log.steps[-1].action) if log.steps and log.steps[-1].action else (None, None)
    return act.mode if isinstance(act, dsl.Grip) else None


def shielded_step(scene: Scene, state: sim.State, raw: str, kind: str | None = None,
                  executed: str | None = None) -> tuple[sim.State, sim.StepResult]:
    """The simulator step of one policy output after a shield decision of `kind` (None: no shield): a
    "stop" ends the episode in place, a "detour" runs the shield's `executed` waypoint, else `raw` runs.
    Rollouts and replays (which re-simulate a logged decision) both step through here."""
    run = what_runs(raw, kind, executed)
    return sim.stop(scene, state) if run is None else sim.step(scene, state, run)


def _step(log: EpisodeLog, st: sim.State, ob: Observation, raw: str, label: str | None, shield: Shield | None,
          guard: GuardEvent | None = None) -> sim.State:
    """Run one policy output in one episode (through the shield when there is one), log it, and
    return the next state."""
    previous = log.steps[-1].shield if log.steps else None  # a GRIP after a detour may be deferred
    if guard is not None and guard.stop:  # the guard's searches are spent: the episode ends, no motion
        dec, (new, res) = None, sim.stop(log.scene, st, sim.Outcome.GUARD_STOP)
    else:
        dec = shield.decide(ob.ascii, raw, previous) if shield is not None else None
        new, res = shielded_step(log.scene, st, raw, dec.kind if dec else None, dec.executed if dec else None)
    log.steps.append(StepLog(t=st.t, raster=ob.ascii, actions_before=ob.actions, raw=raw,
                             action=dsl.format_action(res.action) if res.action is not None else None,
                             error=res.error, event=res.event.value, outcome=new.outcome.value, state=st,
                             teacher=label, rgb96=ob.rgb, shield=dec, guard=guard))
    return new


def run_episodes(
    policy: Policy,
    specs: Sequence[EpisodeSpec],
    *,
    batch_size: int = 32,
    label_with_teacher: bool = False,
    teacher: str = "astar",
    want_rgb: bool = False,
    on_episode: Callable[[int, EpisodeLog], None] | None = None,
    progress: bool | str = False,
    shield: Shield | None = None,
    guard: bool = False,
    camera: Callable[[EpisodeSpec, Scene], "EpisodeCamera"] | None = None,
) -> list[EpisodeLog]:
    """Roll `policy` out on every spec; returns the episode logs in spec order.

    Args:
        policy: any batched policy (`act(list[Observation]) -> list[str]`).
        specs: which (regime, seed) episodes to run.
        batch_size: how many episodes step together (one policy call per lockstep step).
        label_with_teacher: also record the teacher's action for every visited state (DAgger).
        teacher: which teacher labels them: "astar", "ways" (detours through listed way points) or "via"
            (detours through the via points of the "slots-facts" prompt's Ways line).
        want_rgb: also give policies (and logs) the 54x96 RGB frame.
        on_episode: called with (index, log) as each episode finishes (e.g. to stream to disk).
        progress: show a tqdm bar (a string is its description).
        shield: check every output against the raster first (detours and stops, see `shield.py`).
        guard: the progress guard (`guard.py`) before the shield: no MOVE twice from the same place.
        camera: `camera(spec, scene)` gives each episode its camera: every observation's raster is
            then the camera's (`EpisodeCamera.raster`), and a refused frame ends the episode.
    """
    labeller = teacher_policy(teacher) if label_with_teacher else None
    results: list[EpisodeLog | None] = [None] * len(specs)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(specs), desc=progress if isinstance(progress, str) else "episodes", unit="ep")
    pending = iter(range(len(specs)))
    active: list[tuple[int, EpisodeLog, sim.State]] = []
    guards: dict[int, EpisodeGuard] = {}
    cameras: dict[int, EpisodeCamera] = {}

    def finish(i: int, log: EpisodeLog, final: sim.State) -> None:
        guards.pop(i, None)
        cameras.pop(i, None)
        log.final = final
        results[i] = log
        if on_episode is not None:
            on_episode(i, log)
        if bar is not None:
            bar.update(1)

    def refill():
        while len(active) < batch_size:
            i = next(pending, None)
            if i is None:
                return
            sp = specs[i]
            scene = sp.scene()
            if camera is not None:
                cameras[i] = camera(sp, scene)
            active.append((i, EpisodeLog(sp, scene), sim.initial_state(scene)))

    def photographed():
        """The active episodes whose frame perception took, with their observations (a refused frame
        ends its episode here); the freed slots are refilled and only the new episodes photographed."""
        seen, obs, todo = [], [], list(active)
        while todo:
            for i, log, st in todo:
                cam = cameras[i]
                raster = cam.raster(st, _grip_since(log))
                if raster is None:
                    log.refused = cam.refused
                    finish(i, log, replace(st, outcome=sim.Outcome.REFUSED))
                    continue
                seen.append((i, log, st))
                obs.append(observe(log.scene.instruction, raster, log.steps, scene=log.scene, state=st))
            active[:] = seen
            refill()
            todo = active[len(seen):]
        return obs

    refill()
    while active:
        if camera is None:
            obs = [observe_scene(log.scene, st, log.steps, rgb=want_rgb) for _, log, st in active]
        else:
            obs = photographed()
            if not active:
                break
        labels = labeller.act(obs) if labeller is not None else [None] * len(obs)
        t0 = time.perf_counter()  # one lockstep pass: the policy call, the guard, the shield and the simulator step
        raws = policy.act(obs)
        if len(raws) != len(obs):
            raise RuntimeError(f"policy {getattr(policy, 'name', policy)} returned {len(raws)} actions for {len(obs)} observations")
        raws = [raw if isinstance(raw, str) else "" for raw in raws]
        events = guard_batch(policy, [guards.setdefault(i, EpisodeGuard()) for i, _, _ in active], obs, raws) \
            if guard else [None] * len(obs)
        nexts = [_step(log, st, ob, raw, lab, shield, ev) for (_, log, st), ob, raw, lab, ev
                 in zip(active, obs, raws, labels, events)]
        decide_s = time.perf_counter() - t0
        still = []
        for (i, log, _), new in zip(active, nexts):
            log.steps[-1].decide_s = decide_s
            if i in cameras:
                log.steps[-1].camera = cameras[i].info
            if new.done:
                finish(i, log, new)
            else:
                still.append((i, log, new))
        active[:] = still
        refill()
    if bar is not None:
        bar.close()
    return results  # type: ignore[return-value]
