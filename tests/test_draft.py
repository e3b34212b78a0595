"""Drafted tokens: the grammar's forced text, the prompt's coordinate pairs, and a decoder that keeps
exactly its own greedy answer whatever the draft."""

from __future__ import annotations

import pytest

from asciivla.inference.drafts import DSLDraft, forced_text


class CharTok:
    """A character-level tokenizer: token id = code point (enough to check the draft's text)."""

    def __call__(self, text, add_special_tokens=False):
        return {"input_ids": [ord(c) for c in text]}

    def decode(self, ids, skip_special_tokens=True):
        return "".join(chr(i) for i in ids)


def test_forced_text_is_what_every_action_continues_with():
    assert forced_text("M") == "OVE(" and forced_text("MO") == "VE("
    assert forced_text("G") == "RIP(" and forced_text("GRIP(P") == "ICK)" and forced_text("GRIP(") == ""
    assert forced_text("U") == "NREACHABLE(" and forced_text("UNREACHABLE(UN") == "DEFINED)"
    assert forced_text("UNREACHABLE(") == ""  # three subtypes
    for free in ("", "MOVE(", "MOVE(12", "MOVE(12,", "MOVE(12,3)", "GRIP(PICK)", "X", "move("):
        assert forced_text(free) == "", free


def test_draft_copies_a_prompt_pair_inside_a_move():
    tok = CharTok()
    prompt = ("Instruction: put 12,5 here\nImage:\nGripper: 53,67\nObjects: red 86,12; green none\n"
              "Targets: red 179,41; green 174,96\nObstacles: 86-97,38-49 n32")
    d = DSLDraft(tok, prompt)
    assert d.pairs == ["53,67", "86,12", "179,41", "174,96"]  # the image part only; ranges are not pairs
    ids = lambda s: tok(s)["input_ids"]  # noqa: E731
    assert tok.decode(d(ids("MO"))) == "VE("
    assert tok.decode(d(ids("MOVE(1"))) == "79,41)"  # the first pair that extends the digits
    assert tok.decode(d(ids("MOVE(174,"))) == "96)"
    assert d(ids("MOVE(9")) == [] and d(ids("MOVE(179,41)")) == [] and d(ids(" MOVE(")) == []
    assert tok.decode(d(ids("GRIP(D"))) == "ROP)"


torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from test_lean import _tiny_llama  # noqa: E402
from test_train import cache  # noqa: E402,F401 - the shared fixture
from ties import MARGIN as BF16_MARGIN  # noqa: E402
from ties import first_parting_margin


def test_drafted_decoding_keeps_the_greedy_answer_whatever_the_draft(cache):
    """Exact in fp32 (the bookkeeping): one at a time and batched, with right, wrong, partial and no
    drafts per row."""
    from asciivla.inference import lean

    model = _tiny_llama(torch.float32)
    dec = lean.LeanLlama(model, prefix_cache_mb=0)
    g = torch.Generator().manual_seed(1)
    prompts_ids = [torch.randint(3, model.config.vocab_size, (n,), generator=g).tolist() for n in (5, 17, 9, 30)]
    kw = dict(max_new_tokens=10, eos_ids=[2], pad_id=2)
    ref = [dec.greedy_ids([p], **kw)[0] for p in prompts_ids]
    assert any(len(r) > 3 for r in ref)
    calls = []

    def oracle(answer):  # the right continuation: a whole answer verified in one pass
        def guess(out):
            calls.append(len(out))
            return answer[len(out):] + [5, 6]
        return guess

    def wrong(out):
        return [(out[-1] + 1) % model.config.vocab_size, 3, 4]

    def half(answer):  # right for two tokens, then wrong
        return lambda out: answer[len(out):len(out) + 2] + [7]

    for p, r in zip(prompts_ids, ref):
        calls.clear()
        assert dec.greedy_ids([p], **kw, drafts=[oracle(r)]) == [r]
        assert len(calls) == (1 if len(r) > 0 else 0)  # the draft was used: one verifying pass after the prefill
        assert dec.greedy_ids([p], **kw, drafts=[wrong]) == [r]
        assert dec.greedy_ids([p], **kw, drafts=[half(r)]) == [r]
        for m in (1, 2, 3):  # the budget holds with any draft
            assert dec.greedy_ids([p], **{**kw, "max_new_tokens": m}, drafts=[oracle(r)]) == [r[:m]]
    # batched: rows of different prompt lengths, each with its own kind of draft (rows advance by
    # different amounts per pass), and a row without one
    batched = dec.greedy_ids(prompts_ids, **kw)
    assert batched == ref
    mixed = [oracle(ref[0]), wrong, half(ref[2]), None]
    assert dec.greedy_ids(prompts_ids, **kw, drafts=mixed) == ref
    assert dec.greedy_ids(prompts_ids[::-1], **kw, drafts=[wrong, oracle(ref[2]), None, half(ref[0])]) == ref[::-1]
    with pytest.raises(ValueError):
        dec.greedy_ids(prompts_ids, **kw, drafts=[wrong])


def test_drafted_decoding_in_bf16_parts_from_fp32_only_at_near_ties(cache):
    """bf16: a drafted pass feeds more tokens than a plain one, so its sums round differently (and
    differently per CPU); an answer may leave the fp32 greedy one only at a near-tie of fp32."""
    from asciivla.inference import lean

    ref_model = _tiny_llama(torch.float32)
    dec = lean.LeanLlama(_tiny_llama(torch.bfloat16), prefix_cache_mb=0)
    g = torch.Generator().manual_seed(1)
    prompts_ids = [torch.randint(3, ref_model.config.vocab_size, (n,), generator=g).tolist() for n in (5, 17, 9, 30)]
    kw = dict(max_new_tokens=10, eos_ids=[2], pad_id=2)
    ref = [lean.LeanLlama(ref_model, prefix_cache_mb=0).greedy_ids([p], **kw)[0] for p in prompts_ids]

    def wrong(out):
        return [(out[-1] + 1) % ref_model.config.vocab_size, 3, 4]

    for drafts in ([wrong] * 4, [lambda out, r=r: r[len(out):] for r in ref], [None, wrong, None, wrong]):
        got = dec.greedy_ids(prompts_ids, **kw, drafts=drafts)
        for p, r, o in zip(prompts_ids, ref, got):
            if r != o:
                margin = first_parting_margin(ref_model, p, r, o)
                assert 0 <= margin < BF16_MARGIN, (r, o, margin)
