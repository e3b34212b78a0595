"""Greedy answers compared across batch make-up or shapes: exactly in fp32, up to measured near-ties in bf16 and int8.

A policy runs in bf16 on a CPU with bf16 units (AMX / AVX512-BF16) or CUDA, else in fp32. bf16 kernels
sum in another order for another batch shape, so two greedy decodes of one prompt may part where the
model is at a near-tie. `assert_same_answers` therefore asserts equality when the model runs in fp32;
in bf16 an answer may differ only where `tie_gap`, measured with an fp32 copy of the policy's model, is
below MARGIN (then the top-2 logit margin at that token is below MARGIN too). The answers are
re-tokenized from their text: fine for DSL-shaped text, not for torn UTF-8 (compare such output in fp32).

A policy whose lean decoder multiplies by fp16 copies of fp32 weights (the pick on CPUs without bf16
units, `pol.lean.fp16_rows`) may part from fp32 where fp32's margin is below FP16_MARGIN.

A policy on the llama.cpp engine (`pol.engine == "llama.cpp"`) runs fp32 weights in llama.cpp's own
kernels: an answer may part from torch's only where fp32's margin is below LLAMA_CPP_MARGIN.

A policy on the int8 CPU path (`pol.int8`, `asciivla.inference.lean.RefereedInt8`) runs fp32 weights beside
int8 ones and re-decides with them every answer int8 made within 1.0 of a tie; what is left may part
from fp32 where fp32's own margin is below INT8_MARGIN (the largest measured on 400 val prompts of the
shipped controller, without the referee, was 3.14).
"""

from __future__ import annotations

import copy

MARGIN = 0.5  # logits of ~20 carry ~0.1 of bf16 rounding; 30 layers of it stay well under this
FP16_MARGIN = 0.2  # fp16 weight copies (`lean.LeanLlama(fp16_rows=...)`): each weight off by <= 2^-11 of itself
INT8_MARGIN = 4.0
LLAMA_CPP_MARGIN = 0.05  # llama.cpp's fp32 kernels sum in their own order: ~1e-3 of a logit apart from torch's


def dtype(pol):
    """The dtype the policy's model runs in."""
    return next(pol.model.parameters()).dtype


def tie_gap(model, tok, prompt: str, a: str, b: str) -> float:
    """At the first token where answers `a` and `b` (texts, each followed by EOS) part, after `prompt`
    and their common prefix: how far the lower of their two tokens' logits lies below the best logit."""
    import torch

    ids = [tok(t + tok.eos_token, add_special_tokens=False)["input_ids"] for t in (a, b)]
    j = next(k for k, (x, y) in enumerate(zip(*ids)) if x != y)
    p = tok(prompt, add_special_tokens=False)["input_ids"]
    with torch.inference_mode():
        logits = model(input_ids=torch.tensor([p + ids[0][:j]])).logits[0, -1].float()
    return float(logits.max() - torch.minimum(logits[ids[0][j]], logits[ids[1][j]]))


def exact(pol) -> bool:
    """Whether `pol` decodes with fp32 weights only (then batch make-up and shapes change no answer)."""
    import torch

    return (dtype(pol) == torch.float32 and not getattr(pol, "int8", False)
            and getattr(pol, "engine", "lean") != "llama.cpp" and not fp16(pol))


def fp16(pol) -> bool:
    """Whether `pol`'s lean decoder multiplies by fp16 copies of the weights (`hardware.capability().fp16_rows`)."""
    return bool(getattr(getattr(pol, "lean", None), "fp16_rows", 0))


def assert_same_answers(pol, obs, got: list[str], want: list[str], bound: float | None = None) -> None:
    """`got == want` for an fp32 HFPolicy `pol`; in bf16, int8 or on fp16 weight copies each differing
    answer parts at a near-tie."""
    import torch

    from asciivla.inference import loading

    assert len(got) == len(want), (got, want)
    if exact(pol):
        assert got == want, "fp32: the same answers expected"
        return
    if bound is None:
        bound = (INT8_MARGIN if getattr(pol, "int8", False) else
                 LLAMA_CPP_MARGIN if getattr(pol, "engine", "") == "llama.cpp" else
                 FP16_MARGIN if fp16(pol) and dtype(pol) == torch.float32 else MARGIN)
    differ = [i for i, (g, w) in enumerate(zip(got, want)) if g != w]
    ref = copy.deepcopy(pol.model).float() if differ else None
    for i in differ:
        gap = tie_gap(ref, pol.tok, loading.chat_prompt(pol.tok, pol.messages(obs[i])), want[i], got[i])
        assert gap < bound, f"answer {i}: {got[i]!r} != {want[i]!r} at a logit gap of {gap:.3f} (bound {bound})"


def first_parting_margin(model, prompt: list[int], a: list[int], b: list[int], eos: int = 2) -> float:
    """How far fp32 `model` prefers answer a's token over b's at the first position where they part
    (its logit difference there, after the prompt and their common prefix): ~0 at a near-tie.
    Token ids, for decoders compared below the text level (`tests/test_lean.py`, `test_draft.py`)."""
    import torch

    j = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    x, y = (a + [eos])[j], (b + [eos])[j]
    with torch.inference_mode():
        logits = model(input_ids=torch.tensor([prompt + a[:j]])).logits[0, -1].float()
    return float(logits[x] - logits[y])


def assert_mostly_same_episodes(served, local, n: int, at_least: int) -> None:
    """Two `asciivla eval` runs of one controller through two engines (a server and in process) on the
    same seeds: the same `n` (regime, seed) episodes in order, and at least `at_least` with the same
    outcome (engines sum in their own orders, so a near-tie may part them)."""
    import json
    from pathlib import Path

    def outcomes(d):
        return [(e["regime"], e["seed"], e["outcome"])
                for e in map(json.loads, (Path(d) / "episodes.jsonl").read_text().splitlines())]

    a, b = outcomes(served), outcomes(local)
    assert len(a) == len(b) == n and [s[:2] for s in a] == [s[:2] for s in b], (a, b)
    assert sum(x == y for x, y in zip(a, b)) >= at_least, (a, b)
