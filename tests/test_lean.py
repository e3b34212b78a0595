"""The lean CPU decoder returns the tokens of the Hugging Face modules it replaces.

`LeanLlama` is checked against `decode.greedy_ids` (itself checked against `generate` in
test_fast_train) on a tiny Llama with distinct prompt lengths, one at a time and batched, in fp32 and
bf16, and through `HFPolicy` with and without it; the shipped SmolLM2 controller is checked on real
prompts of every regime.
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from test_train import cache  # noqa: E402,F401 - the shared fixture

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


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_lean_decoder_matches_the_hf_modules(cache, dtype):
    model = _tiny_llama(getattr(torch, dtype))
    assert lean.supports(model)
    dec = lean.LeanLlama(model)
    g = torch.Generator().manual_seed(1)
    prompts_ids = [torch.randint(3, model.config.vocab_size, (n,), generator=g).tolist() for n in (5, 17, 9, 30, 1)]
    kw = dict(max_new_tokens=10, eos_ids=[2], pad_id=2)
    ref = greedy_ids(model, prompts_ids, **kw)
    assert any(len(r) > 3 for r in ref)  # the comparison covers several decode steps
    assert dec.greedy_ids(prompts_ids, **kw) == ref
    assert [dec.greedy_ids([p], **kw)[0] for p in prompts_ids] == ref
    assert dec.greedy_ids([], **kw) == []


def test_lean_refuses_what_it_cannot_run(cache):
    from peft import LoraConfig, get_peft_model

    model = _tiny_llama(torch.float32)
    peft_model = get_peft_model(model, LoraConfig(r=2, target_modules=["q_proj"]))
    assert not lean.supports(peft_model)  # merge first
    with pytest.raises(ValueError):
        lean.LeanLlama(peft_model)
    from transformers import AutoModelForCausalLM

    assert not lean.supports(AutoModelForCausalLM.from_pretrained(models.resolve_model("tiny-qwen3")))


def test_shipped_controller_decodes_the_same_with_and_without_lean():
    from pathlib import Path

    from asciivla import observation, sim
    from asciivla.generate import generate_scene
    from asciivla.policies.hf import HFPolicy
    from asciivla.splits import split_seed

    shipped = Path(__file__).resolve().parents[1] / "models" / "smollm2-135m-ascii"
    if not (shipped / "adapter_model.safetensors").exists():
        pytest.skip("no shipped adapter in models/")
    pol = HFPolicy(str(shipped), batch_size=8)
    assert pol.lean is not None
    obs = []
    for k in range(10):
        s = generate_scene(split_seed("test", 700_000_000 + k), ("simple", "complex", "blocked", "narrow", "undefined")[k % 5])
        obs.append(observation.observe_scene(s, sim.initial_state(s)))
    fast = pol.act(obs)
    lean_dec, pol.lean = pol.lean, None
    ref = pol.act(obs)
    pol.lean = lean_dec
    assert [pol.act([o])[0] for o in obs[:4]] == fast[:4]  # alone or batched: the same answers
    # bf16 sums in another order: an answer may differ only where the HF model itself is at a near-tie
    differ = [i for i, (a, b) in enumerate(zip(ref, fast)) if a != b]
    assert len(differ) <= 2, (ref, fast)
    for i in differ:
        margin = _margin(pol, obs[i], ref[i], fast[i])
        assert margin < MARGIN, (ref[i], fast[i], margin)


MARGIN = 0.5  # logits of ~20 carry ~0.1 of bf16 rounding; 30 layers of it stay well under this


def _margin(pol, ob, ref: str, got: str) -> float:
    """How far the HF model prefers its own token over the lean decoder's at the first token where the
    two answers part (logit difference, from the common prefix)."""
    from asciivla import models as m

    a = pol.tok(ref + pol.tok.eos_token, add_special_tokens=False)["input_ids"]
    b = pol.tok(got + pol.tok.eos_token, add_special_tokens=False)["input_ids"]
    j = next(k for k, (x, y) in enumerate(zip(a, b)) if x != y)
    prompt = pol.tok(m.chat_prompt(pol.tok, pol.messages(ob)), add_special_tokens=False)["input_ids"]
    with torch.inference_mode():
        logits = pol.model(input_ids=torch.tensor([prompt + a[:j]])).logits[0, -1].float()
    return float(logits[a[j]] - logits[b[j]])
