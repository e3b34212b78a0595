"""The one prompt format, shared by data generation, training, inference and serving.

A chat of three messages: a system message that defines the action DSL and the raster legend, a user
message with the instruction, the optional history and the ASCII raster, and the assistant's single
action. Records are written in TRL's conversational prompt-completion form, so `SFTTrainer` trains
on the assistant action only without custom collation.

History modes (a single frame cannot tell a visited target from an unvisited one, nor whether the
gripper holds the object under it):
- "none": the paper's single-step formulation;
- "actions" (default): the episode's previous actions, oldest first;
- "frames:K": the previous actions plus the last K earlier rasters.
"""

from __future__ import annotations

from dataclasses import dataclass

from .ascii import DEFAULT_COLS, DEFAULT_ROWS
from .scene import GRID_H, GRID_W

PROMPT_VERSION = 1
DEFAULT_HISTORY = "actions"

_SEEN_ASCII = (
    f"You control a robot gripper seen from above. Each turn you get an instruction and an ASCII image of the "
    f"{DEFAULT_COLS}x{DEFAULT_ROWS} workspace: '@' is the white gripper, 'R' 'G' 'B' are red, green and blue entities "
    "(small filled blobs are objects, larger X shapes are targets), '#' are obstacles, '-' '|' '/' '\\' outline "
    "entities, spaces are free floor."
)
# The VLM variant sees the 96x54 frame instead (paper: "standardize the effective visual resolution").
_SEEN_IMAGE = (
    f"You control a robot gripper seen from above. Each turn you get an instruction and a {DEFAULT_COLS}x{DEFAULT_ROWS} "
    "colour image of the workspace: the large white disk is the gripper, small red, green and blue disks are objects, "
    "red, green and blue X shapes are targets, other colours are obstacles, grey is free floor."
)


def _rules(scale: str) -> str:
    return (
        "Answer with exactly one action:\n"
        f"MOVE(x,y) moves the gripper in a straight line to grid cell x,y (0<=x<{GRID_W}, 0<=y<{GRID_H}; {scale});\n"
        "GRIP(PICK) grasps the object under the gripper; GRIP(DROP) releases it;\n"
        "UNREACHABLE(BLOCKED) if obstacles cut off a needed entity, UNREACHABLE(NARROW) if the only way is a gap "
        "narrower than the gripper, UNREACHABLE(UNDEFINED) if the instruction names an entity that is not there.\n"
        "Touching an obstacle ends the episode."
    )


SYSTEM_PROMPT = _SEEN_ASCII + "\n" + _rules("one ASCII column is 2 grid cells, one row is 2 grid cells")
SYSTEM_PROMPT_VISION = _SEEN_IMAGE + "\n" + _rules("one image pixel is 2x2 grid cells")


@dataclass(frozen=True)
class HistorySpec:
    mode: str = "actions"  # "none", "actions" or "frames"
    frames: int = 0

    @classmethod
    def parse(cls, text: str) -> "HistorySpec":
        if text in ("none", "actions"):
            return cls(text, 0)
        if text.startswith("frames:") and text[7:].isdigit() and int(text[7:]) > 0:
            return cls("frames", int(text[7:]))
        raise ValueError(f"history must be 'none', 'actions' or 'frames:K', got {text!r}")

    def __str__(self) -> str:
        return f"frames:{self.frames}" if self.mode == "frames" else self.mode


def user_message(instruction: str, raster: str, history: str | HistorySpec = DEFAULT_HISTORY,
                 actions: tuple[str, ...] = (), frames: tuple[str, ...] = ()) -> str:
    """Text of the user turn."""
    spec = history if isinstance(history, HistorySpec) else HistorySpec.parse(history)
    parts = [f"Instruction: {instruction}"]
    if spec.mode != "none":
        parts.append("Previous actions: " + (" ".join(actions) if actions else "none"))
    if spec.mode == "frames":
        for i, f in enumerate(frames[-spec.frames:]):
            parts.append(f"Earlier image {i + 1}:\n{f}")
    parts.append(f"Image:\n{raster}")
    return "\n".join(parts)


def messages(instruction: str, raster: str, history: str | HistorySpec = DEFAULT_HISTORY,
             actions: tuple[str, ...] = (), frames: tuple[str, ...] = ()) -> list[dict]:
    """System + user messages of one decision step (the prompt)."""
    return [
        {"role": "system", "content": SYSTEM_PROMPT},
        {"role": "user", "content": user_message(instruction, raster, history, actions, frames)},
    ]


def record(prompt: list[dict], action: str) -> dict:
    """A TRL conversational prompt-completion record."""
    return {"prompt": prompt, "completion": [{"role": "assistant", "content": action}]}
