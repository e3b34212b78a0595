"""Draft tokens for verifying several answer tokens in one decoder pass (speculative greedy decoding).

One decision of the CPU controller is ~10 answer tokens, and on a 2-core CPU each decode pass costs
the same for 1 token as for 30: it is bound by reading the weights from memory, not by arithmetic. So
the decoder (`lean.LeanLlama`) feeds the last token plus a guess of the next ones, keeps the guessed
tokens that equal the model's own greedy choice, and always gains the model's token after them. The
answer is exactly the greedy one whatever the guess (a wrong guess only costs the speed-up).

`DSLDraft` guesses from the action grammar and the prompt:
- the grammar: text no other action could continue with (`MO` -> `VE(`, `GRIP(P` -> `ICK)`,
  `UN` -> `REACHABLE(`);
- the prompt: inside `MOVE(`, the first `x,y` pair written in the prompt's image part that extends
  the digits so far (a move to an entity copies its coordinates);
- the note a noting model writes first (`dsl.NOTES`): what every note starting with the text so far
  continues with (`Now: ` at the start, ` target` and the newline after the last colour word).
"""

from __future__ import annotations

import re
from typing import Sequence

from ..core.dsl import GRIP_MODES, NOTES, REASONS

# every argument-free action of the DSL, spelt from its own word lists
_FIXED = tuple(f"GRIP({m})" for m in GRIP_MODES) + tuple(f"UNREACHABLE({r})" for r in REASONS)
_MOVE = "MOVE("
_PAIR = re.compile(r"(?<![\d,-])(\d{1,3},\d{1,3})(?![\d,-])")  # not the ends of "86-97,38-49" ranges
_NOTE_LINES = tuple(n + "\n" for n in NOTES)
_IN_MOVE = re.compile(r"MOVE\((\d{0,3}(?:,\d{0,3})?)$")


def _common(prefix: str, texts) -> str:
    ends = [a[len(prefix):] for a in texts if a.startswith(prefix) and len(a) > len(prefix)]
    if not ends:
        return ""
    common = ends[0]
    for e in ends[1:]:
        n = 0
        while n < min(len(common), len(e)) and common[n] == e[n]:
            n += 1
        common = common[:n]
    return common


def forced_text(prefix: str) -> str:
    """The text every DSL action that starts with `prefix` continues with (empty when they differ, and
    inside a MOVE's digits); inside a note (`dsl.NOTES`), what every note line starting so continues with,
    and after a note line, the action's forced text."""
    if not prefix:
        return ""
    line = prefix.rpartition("\n")[2]
    if "\n" in prefix:
        return _common(line, (_MOVE,) + _FIXED) if line else ""
    return _common(prefix, (_MOVE,) + _FIXED) or _common(prefix, _NOTE_LINES)


class DSLDraft:
    """Draft tokens for one prompt's answer (see the module doc). `tok` is the model's tokenizer."""

    def __init__(self, tok, prompt_text: str, max_draft: int = 12):
        self.tok, self.max_draft = tok, max_draft
        image = prompt_text[prompt_text.rfind("Image:"):] if "Image:" in prompt_text else prompt_text
        self.pairs = list(dict.fromkeys(_PAIR.findall(image)))  # in prompt order, once each

    def __call__(self, generated: Sequence[int]) -> list[int]:
        text = self.tok.decode(list(generated), skip_special_tokens=True)
        if text != text.lstrip():
            return []
        more = forced_text(text)
        m = _IN_MOVE.match(text.rpartition("\n")[2])
        if m is not None and not more:
            digits = m.group(1)
            more = next((p[len(digits):] + ")" for p in self.pairs if p.startswith(digits)), "")
        if not more:
            return []
        # the continuation's tokens as the whole answer would be tokenized, when that keeps what is generated
        whole = self.tok(text + more, add_special_tokens=False)["input_ids"]
        if list(whole[:len(generated)]) == list(generated):
            ids = whole[len(generated):]
        else:
            ids = self.tok(more, add_special_tokens=False)["input_ids"]
        return list(ids[:self.max_draft])
