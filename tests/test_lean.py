"""The lean CPU decoder returns the tokens of the Hugging Face modules it replaces.

`LeanLlama` is checked against `decode.greedy_ids` (itself checked against `generate` in
test_fast_train) on a tiny Llama with distinct prompt lengths, one at a time and batched: exactly in
fp32, and in bf16 up to measured near-ties (bf16 kernels differ by CPU and by shape); its prefix cache
keeps the answers; the shipped SmolLM2 controller is checked on real prompts of every regime.
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from test_train import cache  # noqa: E402,F401 - the shared fixture

from ties import MARGIN as BF16_MARGIN, first_parting_margin  # noqa: E402

from asciivla import lean, models  # noqa: E402
from asciivla.decode import greedy_ids  # noqa: E402


def _tiny_llama(dtype):
    from transformers import AutoModelForCausalLM

    path = models.resolve_model("tiny-llama")
    torch.manual_seed(0)
    model = AutoModelForCausalLM.from_pretrained(path, dtype=dtype).eval()
    with torch.no_grad():  # a random model with larger weights than its init: confident, varied tokens
        for p in model.parameters():
            if p.dim() == 2:
                p.normal_(0, 0.2)
    return model


def _prompts(model, lengths=(5, 17, 9, 30, 1)):
    g = torch.Generator().manual_seed(1)
    return [torch.randint(3, model.config.vocab_size, (n,), generator=g).tolist() for n in lengths]


KW = dict(max_new_tokens=10, eos_ids=[2], pad_id=2)


@pytest.mark.parametrize("packed", [False, None])
def test_lean_decoder_matches_the_hf_modules_in_fp32(cache, packed):
    """Exact in fp32, one at a time and batched, with plain and (where torch has MKL) packed weights."""
    model = _tiny_llama(torch.float32)
    assert lean.supports(model)
    dec = lean.LeanLlama(model, packed=packed, prefix_cache_mb=0)
    prompts_ids = _prompts(model)
    ref = greedy_ids(model, prompts_ids, **KW)
    assert any(len(r) > 3 for r in ref)  # the comparison covers several decode steps
    assert dec.greedy_ids(prompts_ids, **KW) == ref
    assert [dec.greedy_ids([p], **KW)[0] for p in prompts_ids] == ref
    assert dec.greedy_ids([], **KW) == []




def test_lean_decoder_in_bf16_parts_from_fp32_only_at_near_ties(cache):
    """bf16 kernels round differently per CPU and per matrix shape, so bf16 answers are never asserted
    exact: each may leave the fp32 greedy answer only where fp32 itself is within BF16_MARGIN."""
    ref_model = _tiny_llama(torch.float32)
    model = _tiny_llama(torch.bfloat16)
    dec = lean.LeanLlama(model, prefix_cache_mb=0)
    prompts_ids = _prompts(ref_model, (5, 17, 9, 30, 1, 12, 23, 3))
    ref = greedy_ids(ref_model, prompts_ids, **KW)
    for got in (dec.greedy_ids(prompts_ids, **KW), [dec.greedy_ids([p], **KW)[0] for p in prompts_ids]):
        parted = [i for i, (a, b) in enumerate(zip(ref, got)) if a != b]
        assert len(parted) <= len(ref) // 2, (ref, got)  # mostly the same answers
        for i in parted:
            margin = first_parting_margin(ref_model, prompts_ids[i], ref[i], got[i])
            assert 0 <= margin < BF16_MARGIN, (i, ref[i], got[i], margin)


def test_prefix_cache_reuses_earlier_prompts_and_keeps_the_answers(cache):
    """A prompt that starts with an earlier prompt's tokens prefills only the rest, with the same
    greedy answer (fp32: exact), alone and in a batch beside rows that hit nothing."""
    model = _tiny_llama(torch.float32)
    plain = lean.LeanLlama(model, prefix_cache_mb=0)
    dec = lean.LeanLlama(model, prefix_cache_mb=64)
    base = _prompts(model, (20, 11))
    shared = base[0] + [7, 8, 9, 10]  # an episode's next step: the earlier prompt and more
    other = [5] + base[1]  # shares nothing
    want = plain.greedy_ids([shared, other, base[0]], **KW)
    assert dec.greedy_ids([base[0]], **KW) == [want[2]]
    assert dec.prefilled == [20, 20]
    assert dec.greedy_ids([shared], **KW) == [want[0]]
    assert dec.prefilled == [20 + 24, 20 + 4]  # only the 4 new tokens ran through the layers
    dec2 = lean.LeanLlama(model, prefix_cache_mb=64)
    dec2.greedy_ids([base[0]], **KW)
    assert dec2.greedy_ids([shared, other, base[0]], **KW) == want  # a hit, a miss, a repeat (>= 1 token runs)
    assert dec2.prefilled[1] == 20 + 4 + 12 + 1
    # the budget holds: entries go least recently used first
    one = dec.prefix.entries[next(iter(dec.prefix.entries))]
    tight = lean.LeanLlama(model, prefix_cache_mb=1.5 * one.numel() * one.element_size() / 2**20)
    tight.greedy_ids([base[0]], **KW)
    tight.greedy_ids([other], **KW)
    assert tight.prefix.used <= tight.prefix.budget and len(tight.prefix.entries) == 1
    assert tight.greedy_ids([shared], **KW) == [want[0]] and tight.prefilled[1] == 20 + 12 + 24  # evicted: no reuse


def test_lean_refuses_what_it_cannot_run(cache):
    from peft import LoraConfig, get_peft_model

    model = _tiny_llama(torch.float32)
    peft_model = get_peft_model(model, LoraConfig(r=2, target_modules=["q_proj"]))
    assert not lean.supports(peft_model)  # merge first
    with pytest.raises(ValueError):
        lean.LeanLlama(peft_model)
    from transformers import AutoModelForCausalLM

    assert not lean.supports(AutoModelForCausalLM.from_pretrained(models.resolve_model("tiny-qwen3")))


@pytest.mark.smollm2
def test_shipped_controller_decodes_the_same_with_and_without_lean():
    from pathlib import Path

    from ties import assert_same_answers

    from asciivla import observation, sim
    from asciivla.generate import generate_scene
    from asciivla.policies.hf import HFPolicy
    from asciivla.splits import split_seed

    shipped = Path(__file__).resolve().parents[1] / "models" / "smollm2-135m-ascii"
    if not (shipped / "adapter_model.safetensors").exists():
        pytest.skip("no shipped adapter in models/")
    pol = HFPolicy(str(shipped), batch_size=8, device="cpu")  # the lean decoder is the CPU path, GPU or not
    assert pol.lean is not None
    obs = []
    for k in range(10):
        s = generate_scene(split_seed("test", 700_000_000 + k), ("simple", "complex", "blocked", "narrow", "undefined")[k % 5])
        obs.append(observation.observe_scene(s, sim.initial_state(s)))
    fast = pol.act(obs)
    lean_dec, pol.lean = pol.lean, None
    ref = pol.act(obs)  # the Hugging Face modules
    pol.lean = lean_dec
    alone = [pol.act([o])[0] for o in obs[:4]]  # alone, and with the batch's prompts in the prefix cache
    assert pol.lean.prefilled[1] < pol.lean.prefilled[0]
    assert_same_answers(pol, obs[:4], alone, fast[:4])
    assert_same_answers(pol, obs, fast, ref)
