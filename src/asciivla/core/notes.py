"""The note a model writes before its action: which clause of the instruction it is working on.

A chain-of-thought step in the manner of embodied chain-of-thought: the model first writes the clause it
is on, in the words of the prompt's `Events:` line ("Now: put blue on green target", "Now: visit red
target"), then the action. Which clause that is, is the model's reading of the instruction (its order,
its colour words, which clauses the Events line shows done); code never computes it at inference.

In training data the note comes from the teacher's plan: the scene's plan (fixed by its seed, whatever
the wording) and the simulator's progress through it at that step (`episode_notes` replays what ran).
No torch here: the data tools use it.
"""

from __future__ import annotations

from typing import Sequence

from . import dsl, sim
from .scene import Scene, Subgoal


NOTE_TOKENS = 12  # decoding budget a note adds (the longest note and its newline are 9 SmolLM2 tokens)


def clause_note(goal: Subgoal) -> str:
    """The note for working on `goal` (one of `dsl.NOTES`)."""
    if goal.kind == "visit":
        return f"{dsl.NOTE_PREFIX}visit {goal.target} target"
    return f"{dsl.NOTE_PREFIX}put {goal.obj} on {goal.target} target"


def state_note(scene: Scene, state: sim.State) -> str:
    """The note at `state`: the clause of the plan the simulator has not yet seen done (the last one
    once all are done, which only a finished episode reaches)."""
    plan = scene.plan
    if not plan:
        raise ValueError(f"scene {scene.seed} has no plan")
    return clause_note(plan[min(state.progress, len(plan) - 1)])


def with_note(note: str, action: str) -> str:
    """The completion a noting model is trained on: the note line, then the action."""
    return f"{note}\n{action}"


def episode_notes(scene: Scene, executed: Sequence[str | None]) -> list[str]:
    """The note at each step of an episode whose steps ran `executed` (the dataset's `policy_action`:
    the raw output or what a shield ran in its place), replayed in the simulator from the start. A step
    whose action does not parse keeps the state (the episode ended there)."""
    state = sim.initial_state(scene)
    notes = []
    for text in executed:
        notes.append(state_note(scene, state))
        act, _ = dsl.try_parse(text)
        if act is not None:
            state, _ = sim.step(scene, state, act)
    return notes
