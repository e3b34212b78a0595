"""The action DSL: one command per step.

    MOVE(x,y)                    integers, 0 <= x < 192 and 0 <= y < 108 on the action grid
    GRIP(PICK) | GRIP(DROP)
    UNREACHABLE(BLOCKED) | UNREACHABLE(NARROW) | UNREACHABLE(UNDEFINED)

What the parser accepts, exactly:
- leading and trailing whitespace (spaces, tabs, newlines) is ignored;
- spaces or tabs may stand right after "(", on either side of ",", and right before ")";
  none between the keyword and "(";
- keywords and arguments are upper case; integers are plain decimal digits (no sign), at most 4;
- nothing else: no trailing text, no second command, at most 64 characters in all;
- one exception: a model may write one note line before its command, the clause it is working on
  (`NOTES`, e.g. "Now: put blue on green target"), as a chain-of-thought step trained from the teacher's
  plan (`core.notes`). `split_note` takes it off; the note is the model's reading, never input to code
  that acts, and a text whose first line starts "Now:" but is no note is malformed.
Every rejection is a `DSLError` subclass; the parser never raises anything else.
The canonical form (what `format_action` writes) has no spaces: `MOVE(12,40)`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .scene import COLORS, GRID_H, GRID_W

MAX_LEN = 64


class DSLError(ValueError):
    """A model output that is not one valid action."""


class MalformedAction(DSLError):
    """Not of the DSL's form."""


class UnknownCommand(DSLError):
    """Of the form NAME(...), but NAME (or its argument) is not a command."""


class OutOfRange(DSLError):
    """A MOVE whose coordinates fall outside the action grid."""


@dataclass(frozen=True)
class Move:
    x: int
    y: int


@dataclass(frozen=True)
class Grip:
    mode: str  # "PICK" or "DROP"


@dataclass(frozen=True)
class Unreachable:
    reason: str  # "BLOCKED", "NARROW" or "UNDEFINED"


Action = Move | Grip | Unreachable

GRIP_MODES = ("PICK", "DROP")
REASONS = ("BLOCKED", "NARROW", "UNDEFINED")

NOTE_PREFIX = "Now: "
# every note a model may write: the clause of the plan it works on, in the words of the Events line
NOTES = tuple(f"{NOTE_PREFIX}visit {t} target" for t in COLORS) + tuple(
    f"{NOTE_PREFIX}put {o} on {t} target" for o in COLORS for t in COLORS)

_WS = r"[ \t]*"
_CALL = re.compile(rf"([A-Za-z_]+)\({_WS}([^()]*?){_WS}\)")
_MOVE_ARGS = re.compile(rf"([0-9]{{1,4}}){_WS},{_WS}([0-9]{{1,4}})")


def split_note(text: str) -> tuple[str | None, str]:
    """(note, the rest) of a model output: the note line (one of `NOTES`) when the text starts with
    one, else (None, text). A first line that starts like a note but is none raises `MalformedAction`."""
    s = text.lstrip(" \t\r\n")
    if not s.startswith(NOTE_PREFIX.rstrip()):
        return None, text
    line, _, rest = s.partition("\n")
    line = line.rstrip(" \t\r")
    if line not in NOTES:
        raise MalformedAction(f"not a note: {line[:40]!r}")
    return line, rest


def note_and_action(text: object) -> tuple[str | None, str]:
    """(note, the rest stripped) of any model output, never raising: (None, the text stripped) when it
    carries no valid note (what the guard, the eval's note score and the demo read)."""
    if not isinstance(text, str):
        return None, ""
    try:
        note, rest = split_note(text)
    except MalformedAction:
        return None, text.strip()
    return note, rest.strip()


def parse(text: object) -> Action:
    """Parse one action (after an optional note line, `split_note`); raise a `DSLError` subclass if
    `text` is not exactly one valid command."""
    if not isinstance(text, str):
        raise MalformedAction(f"expected a string, got {type(text).__name__}")
    s = split_note(text)[1].strip(" \t\r\n")
    if len(s) > MAX_LEN:
        raise MalformedAction(f"longer than {MAX_LEN} characters")
    m = _CALL.fullmatch(s)
    if m is None:
        raise MalformedAction(f"not of the form COMMAND(ARGS): {s[:40]!r}")
    name, args = m.group(1), m.group(2)
    if name == "MOVE":
        a = _MOVE_ARGS.fullmatch(args)
        if a is None:
            raise MalformedAction(f"MOVE takes two integers: {s!r}")
        x, y = int(a.group(1)), int(a.group(2))
        if not (0 <= x < GRID_W and 0 <= y < GRID_H):
            raise OutOfRange(f"MOVE({x},{y}) is outside the {GRID_W}x{GRID_H} grid")
        return Move(x, y)
    if name == "GRIP":
        if args not in GRIP_MODES:
            raise UnknownCommand(f"GRIP takes PICK or DROP, got {args!r}")
        return Grip(args)
    if name == "UNREACHABLE":
        if args not in REASONS:
            raise UnknownCommand(f"UNREACHABLE takes BLOCKED, NARROW or UNDEFINED, got {args!r}")
        return Unreachable(args)
    raise UnknownCommand(f"unknown command {name!r}")


def format_action(action: Action) -> str:
    """Canonical text of an action."""
    if isinstance(action, Move):
        return f"MOVE({action.x},{action.y})"
    if isinstance(action, Grip):
        return f"GRIP({action.mode})"
    if isinstance(action, Unreachable):
        return f"UNREACHABLE({action.reason})"
    raise TypeError(f"not an action: {action!r}")


def try_parse(text: object) -> tuple[Action | None, str | None]:
    """(action, None) or (None, error message naming the error type)."""
    try:
        return parse(text), None
    except DSLError as e:
        return None, f"{type(e).__name__}: {e}"
