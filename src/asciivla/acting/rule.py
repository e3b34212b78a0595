"""The prompt-rule policy (`--policy rule`): a script that reads the prompt the shipped model reads.

It sees what the model sees, the "slots-facts" user message (`prompts.user_message`), and nothing
else: no scene, no state, no model. It reads the instruction with the project's template grammar
(`wording.template_clauses`: the templates' five connectors split the clauses, a clause naming two
colours is a placement, one a visit) and the raster-derived lines with string parsing:

1. an instruction the grammar does not read, or a clause naming an entity the `Objects:`/`Targets:`
   lines lack, gives UNREACHABLE(UNDEFINED);
2. a `Ways:` verdict "no way (narrow gap)" / "no way (blocked)" for an entity a clause still to do
   needs gives UNREACHABLE(NARROW) / UNREACHABLE(BLOCKED);
3. the clause to do is the first one the `Events:` line has not done, in order; its goal is the target
   (a visit, or a placement whose object is held) or the object (a placement, nothing held);
4. within `REACH` cells of the goal it grips (PICK for an object, DROP on the target), else it MOVEs to
   the goal's `Ways:` via point when there is one, or straight to the goal.

Its score is what code alone makes of the prompt: a results table prints it beside the LLM, so the
difference is what the model adds (reading language the grammar does not, mostly).
"""

from __future__ import annotations

import math
import re
from typing import Sequence

from ..core.wording import template_clauses
from .observation import Observation, prompt

REACH = 2.5  # grid cells: grip here (the task's 30 px grasp and place distances, less the raster's rounding)
PROFILE = "slots-facts"
_CELL = re.compile(r"(-?\d+),(-?\d+)")


def _line(msg: str, head: str) -> str:
    for line in msg.split("\n"):
        if line.startswith(head + ":"):
            return line[len(head) + 1:].strip()
    return ""


def _cells(text: str) -> dict[str, tuple[int, int] | None]:
    """"red 8,9; green none; blue 175,32 blocked" -> {colour: first cell or None}."""
    out: dict[str, tuple[int, int] | None] = {}
    for part in text.split(";"):
        words = part.split()
        if not words:
            continue
        m = _CELL.search(part)
        out[words[0]] = (int(m.group(1)), int(m.group(2))) if m else None
    return out


def _ways(text: str) -> dict[tuple[str, str], str]:
    """"red object 134,46 via 105,91; blue target 175,32 no way (blocked)" -> {(colour, kind): rest}."""
    out = {}
    if text == "all straight":
        return out
    for part in text.split(";"):
        words = part.split()
        if len(words) >= 3:
            out[(words[0], words[1])] = " ".join(words[3:])
    return out


def _events(text: str) -> list[tuple[str, ...]]:
    out = []
    for part in text.split(";"):
        w = part.split()
        if len(w) >= 2 and w[0] == "at":
            out.append(("visit", None, w[1]))
        elif len(w) >= 4 and w[0] == "put":
            out.append(("place", w[1], w[3]))
    return out


def decide(msg: str) -> str:
    """The action the rule takes on one "slots-facts" user message (see the module docstring)."""
    clauses = template_clauses(_line(msg, "Instruction"))
    if not clauses:
        return "UNREACHABLE(UNDEFINED)"
    objects, targets = _cells(_line(msg, "Objects")), _cells(_line(msg, "Targets"))
    ways, events = _ways(_line(msg, "Ways")), _events(_line(msg, "Events"))
    held = _line(msg, "Holding").split()[0] if _line(msg, "Holding") not in ("", "nothing", "unknown") else None
    grip = _cells("g " + _line(msg, "Gripper")).get("g")
    done = 0
    for ev in events:  # in order: a clause done before its turn does not count
        if done < len(clauses) and ev == clauses[done]:
            done += 1
    todo = clauses[done:]
    if not todo:
        return "UNREACHABLE(UNDEFINED)"  # nothing left to do (the episode should have ended)
    placed = {(o, t) for _, o, t in events if o is not None}

    def where(kind: str, colour: str) -> tuple[int, int] | None:
        if kind == "target":
            return targets.get(colour)
        cell = objects.get(colour)
        if cell is None and (colour, colour) in placed:  # on its own colour's target it is one blob with it
            return targets.get(colour)
        return cell

    needed = []
    for i, (kind, obj, tgt) in enumerate(todo):
        if kind == "place" and not (i == 0 and held == obj):
            needed.append(("object", obj))
        needed.append(("target", tgt))
    for kind, colour in needed:
        if where(kind, colour) is None:
            return "UNREACHABLE(UNDEFINED)"
    for kind, colour in needed:
        verdict = ways.get((colour, kind), "")
        if verdict.startswith("no way"):
            return "UNREACHABLE(NARROW)" if "narrow" in verdict else "UNREACHABLE(BLOCKED)"
    kind, obj, tgt = todo[0]
    if held is not None and (kind == "visit" or held != obj):
        return "GRIP(DROP)"  # holding what the clause does not need
    goal_kind, colour = ("object", obj) if kind == "place" and held is None else ("target", tgt)
    goal = where(goal_kind, colour)
    if grip is not None and math.dist(grip, goal) <= REACH and kind == "place":
        return "GRIP(PICK)" if goal_kind == "object" else "GRIP(DROP)"
    via = _CELL.search(ways.get((colour, goal_kind), ""))
    x, y = (int(via.group(1)), int(via.group(2))) if via else goal
    return f"MOVE({x},{y})"


class RulePolicy:
    """`decide` on each observation's "slots-facts" prompt (the history as previous actions)."""

    name = "rule"
    profile = PROFILE  # what it reads, as a model's meta.json says it

    def act(self, batch: Sequence[Observation]) -> list[str]:
        # the user turn of the prompt a model reading this profile gets (`observation.prompt`, the one builder)
        return [decide(prompt(ob, "actions", PROFILE)[-1]["content"]) for ob in batch]
