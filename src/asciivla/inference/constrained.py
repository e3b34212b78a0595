"""Grammar-constrained decoding: a LogitsProcessor under which greedy generation can only emit one
canonical DSL action followed by end-of-sequence.

Off by default: the paper counts malformed outputs as failures, so constrained results are reported
separately. The language is finite (MOVE over the 192x108 grid, two grips, three UNREACHABLE
subtypes), so "is this text a prefix of some action" is decided directly; at each step only the
vocabulary entries made of DSL characters are tried (a few thousand of any vocabulary). For a model
trained with notes (`core.notes`) the grammar is one note line of `dsl.NOTES`, a newline, then the action.
"""

from __future__ import annotations

from ..core.dsl import GRIP_MODES, NOTES, REASONS
from ..core.scene import GRID_H, GRID_W

FIXED = tuple(f"GRIP({m})" for m in GRIP_MODES) + tuple(f"UNREACHABLE({r})" for r in REASONS)
DSL_CHARS = frozenset("".join(FIXED) + "MOVE(),0123456789")
NOTE_CHARS = frozenset("".join(NOTES) + "\n")
LONGEST = max(len(f"MOVE({GRID_W - 1},{GRID_H - 1})"), *map(len, FIXED))


_PREFIXES = {b: {str(n)[:k] for n in range(b) for k in range(len(str(n)) + 1)} for b in (GRID_W, GRID_H)}


def _number_prefix(d: str, bound: int) -> bool:
    """Whether `d` starts the decimal form (no leading zeros) of some integer in [0, bound)."""
    return d in _PREFIXES[bound]


def _number(d: str, bound: int) -> bool:
    return d.isdigit() and not (len(d) > 1 and d[0] == "0") and int(d) < bound


def _after_note(s: str) -> str | None:
    """The text after `s`'s note line, or None when `s` is no more than a note's prefix (or no note)."""
    line, nl, rest = s.partition("\n")
    return rest if nl and line in NOTES else None


def is_prefix(s: str, notes: bool = False) -> bool:
    """Whether `s` can be extended to (or is) a canonical action (with `notes`: a note line, then one)."""
    if notes:
        rest = _after_note(s)
        if rest is None:
            return any((n + "\n").startswith(s) for n in NOTES)
        s = rest
    if any(f.startswith(s) for f in FIXED) or "MOVE(".startswith(s):
        return True
    if not s.startswith("MOVE("):
        return False
    rest = s[5:]
    if "," not in rest:
        return _number_prefix(rest, GRID_W)
    x, _, tail = rest.partition(",")
    if not _number(x, GRID_W):
        return False
    if tail.endswith(")"):
        return _number(tail[:-1], GRID_H)
    return _number_prefix(tail, GRID_H)


def is_complete(s: str, notes: bool = False) -> bool:
    if notes:
        rest = _after_note(s)
        if rest is None:
            return False
        s = rest
    if s in FIXED:
        return True
    if not (s.startswith("MOVE(") and s.endswith(")") and "," in s):
        return False
    x, _, y = s[5:-1].partition(",")
    return _number(x, GRID_W) and _number(y, GRID_H)


class DSLLogitsProcessor:
    """Masks every token that would leave the generated text outside the DSL's prefixes.

    Args:
        tokenizer: the model's tokenizer.
        prompt_len: length of the (left-padded) prompt: generated tokens start there.
    """

    def __init__(self, tokenizer, prompt_len: int, notes: bool = False):
        import torch

        self.tok, self.prompt_len, self.notes = tokenizer, prompt_len, notes
        chars = DSL_CHARS | NOTE_CHARS if notes else DSL_CHARS
        eos = tokenizer.eos_token_id
        self.eos = [eos] if isinstance(eos, int) else list(eos or [])
        self.pieces: list[tuple[int, str]] = []
        special = set(tokenizer.all_special_ids)
        for i in range(len(tokenizer)):
            if i in special:
                continue
            s = tokenizer.decode([i])
            if s and set(s) <= chars:
                self.pieces.append((i, s))
        self._torch = torch

    def allowed(self, text: str) -> list[int]:
        if is_complete(text, self.notes):
            return self.eos
        ok = [i for i, s in self.pieces if is_prefix(text + s, self.notes)]
        return ok or self.eos

    def __call__(self, input_ids, scores):
        torch = self._torch
        mask = torch.full_like(scores, float("-inf"))
        for row in range(input_ids.shape[0]):
            text = self.tok.decode(input_ids[row, self.prompt_len:], skip_special_tokens=True)
            mask[row, self.allowed(text)] = 0.0
        return scores + mask
