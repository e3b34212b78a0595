"""The one observation builder: what a policy sees at a decision step, and the prompt made of it.

Every path builds its observation here and turns it into a prompt here, so a state gets the same
prompt wherever it is met: rollouts (eval, demo, DAgger, data generation), the Gymnasium env, play,
deploy (from the camera's raster), the dataset records, both training engines, and the `hf:` and
`openai:` policies. The history rule is `prompts.history_entry`; the text format is `prompts.py`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np

from ..core import render
from ..core.ascii import DEFAULT_COLS, DEFAULT_ROWS
from ..core.scene import Scene
from ..core.sim import State
from . import prompts


@dataclass
class Observation:
    """What a policy gets at one step. `scene`/`state` are privileged: only the teacher reads them."""

    instruction: str
    ascii: str
    actions: tuple[str, ...] = ()  # this episode's previous actions (canonical text), oldest first
    frames: tuple[str, ...] = ()  # this episode's previous rasters, oldest first
    rgb: np.ndarray | None = None  # 54 x 96 x 3 downsampled frame, for VLM policies
    scene: Scene | None = field(default=None, repr=False)
    state: State | None = field(default=None, repr=False)


class Earlier(Protocol):
    """An earlier step of the episode, as the history needs it (`rollout.StepLog` is one)."""

    raster: str
    raw: str  # the policy's raw output
    action: str | None  # canonical text of what ran: the parsed output, or a shield's detour waypoint; else None


@dataclass(frozen=True)
class Step:
    """An earlier step kept by a loop that has no `StepLog` (deploy)."""

    raster: str
    raw: str
    action: str | None = None


def history(earlier: Sequence[Earlier]) -> tuple[str, ...]:
    """The "Previous actions" of the next step: what ran at each earlier step (after a shield's detour,
    its waypoint), else `prompts.history_entry` of the raw output."""
    return tuple(s.action if s.action is not None else prompts.history_entry(s.raw) for s in earlier)


def observe(instruction: str, raster: str, earlier: Sequence[Earlier] = (), *, rgb: np.ndarray | None = None,
            scene: Scene | None = None, state: State | None = None) -> Observation:
    """The observation of a step from its raster (simulated or perceived) and the episode's earlier steps."""
    return Observation(instruction, raster, history(earlier), tuple(s.raster for s in earlier), rgb, scene, state)


def observe_scene(scene: Scene, state: State, earlier: Sequence[Earlier] = (), *, rgb: bool = False,
                  cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS) -> Observation:
    """The observation of a simulated state: its raster, and with `rgb` the frame area-downsampled to it."""
    raster = render.encode_scene(scene, state, cols, rows)
    frame = render.downsample(render.render(scene, state, scale=0.25), cols, rows) if rgb else None
    return observe(scene.instruction, raster, earlier, rgb=frame, scene=scene, state=state)


def prompt(ob: Observation, history: str | prompts.HistorySpec = prompts.DEFAULT_HISTORY,
           profile: str = prompts.DEFAULT_PROFILE, vision: bool = False) -> list[dict]:
    """The prompt messages of an observation (`prompts.messages`); with `vision`, the VLM form whose
    user turn ends in an image part (the frame itself, `ob.rgb`, travels beside it)."""
    msgs = prompts.messages(ob.instruction, ob.ascii, history, tuple(ob.actions), tuple(ob.frames), profile)
    return prompts.vision_messages(msgs) if vision else msgs
