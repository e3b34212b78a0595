"""The lean CPU decoder returns the tokens of the Hugging Face modules it replaces.

`LeanLlama` is checked against `greedy.greedy_ids` (itself checked against `generate` in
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
from ties import MARGIN as BF16_MARGIN  # noqa: E402
from ties import first_parting_margin

from asciivla.inference import lean, loading  # noqa: E402
from asciivla.inference.greedy import greedy_ids  # noqa: E402


def _tiny_llama(dtype):
    from transformers import AutoModelForCausalLM

    path = loading.resolve_model("tiny-llama")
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
    assert 0 < dec.seconds[0] < dec.seconds[1]  # prefill time is timed, and is part of the decoding time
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


def test_forced_logits_of_many_sequences_in_one_pass_are_each_ones_own(cache):
    """The guard's teacher-forced pass: several continuations of one prompt scored together (the prompt
    computed once, or taken from the prefix cache) give each continuation's own logits (fp32: to
    rounding), the HF modules' included."""
    model = _tiny_llama(torch.float32)
    prompt, a, b, c = _prompts(model, (23, 4, 7, 1))
    with torch.inference_mode():
        want = [model(input_ids=torch.tensor([prompt + s])).logits[0, len(prompt) - 1:-1].float() for s in (a, b, c)]
        for mb in (0, 64):
            dec = lean.LeanLlama(model, prefix_cache_mb=mb)
            got = dec.forced_logits(prompt, [a, b, c])
            assert [g.shape[0] for g in got] == [4, 7, 1]
            for g, w in zip(got, want):
                torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-4)
            if mb:  # after a decode of the prompt, the cache holds it and the pass runs only the continuations
                dec.greedy_ids([prompt], **KW)
                for g, w in zip(dec.forced_logits(prompt, [a, b, c]), want):
                    torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-4)
        assert dec.forced_logits(prompt, []) == []
        # several prompts at once (the guard's chunk), one of them with no sequence
        other = _prompts(model, (12,))[0]
        got = dec.forced_logits_many([prompt, other, prompt[:9]], [[a, c], [], [b]])
        assert [len(g) for g in got] == [2, 0, 1]
        solo = [dec.forced_logits(p, ss) for p, ss in ((prompt, [a, c]), (prompt[:9], [b]))]
        for g, w in zip(got[0] + got[2], solo[0] + solo[1]):
            torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-4)
        assert dec.forced_logits_many([prompt], [[]]) == [[]]


def _outlier_llama():
    """The tiny Llama with one large input channel per RMSNorm, as trained LLMs have."""
    model = _tiny_llama(torch.float32)
    with torch.no_grad():
        for layer in model.model.layers:
            layer.input_layernorm.weight[5] *= 30
            layer.post_attention_layernorm.weight[7] *= 30
    return model


def _last_logits(dec, prompts_ids):
    """The LM-head logits after each prompt, from one prefill each (no prefix cache)."""
    out = []
    with torch.inference_mode():
        for p in prompts_ids:
            h = dec._hidden(list(p))
            out.append(dec._logits(h[:, -1:])[0, 0])
    return torch.stack(out)


FBGEMM = "fbgemm" in torch.backends.quantized.supported_engines


def test_fp16_weights_are_the_fp32_model_with_weights_rounded_to_fp16(cache):
    """`fp16_rows`: the layer matrices and the LM head are multiplied as fp16 copies with fp32
    activations and sums, i.e. exactly the fp32 decoder of a model whose matrices were rounded to fp16
    (up to the order of the sums), and not the fp32 model itself; above `fp16_rows` tokens a product
    takes the float weights again."""
    if not FBGEMM:
        pytest.skip("no fbgemm in this torch build")
    model = _tiny_llama(torch.float32)
    prompts_ids = _prompts(model, (5, 17, 9, 30, 1, 12))
    exact = _last_logits(lean.LeanLlama(model, prefix_cache_mb=0), prompts_ids)
    half = lean.LeanLlama(model, prefix_cache_mb=0, fp16_rows=lean.FP16_ALL)
    assert all(w[2] is not None for layer in half.layers for w in layer[1:3] + layer[4:])
    rounded = lean.LeanLlama(model, prefix_cache_mb=0, packed=False)
    r16 = (lambda w: (w[0].half().float(), None, None))
    rounded.layers = [(a, r16(q), r16(o), b, r16(g), r16(d)) for a, q, o, b, g, d in rounded.layers]
    rounded.head = rounded.head.half().float()
    want = _last_logits(rounded, prompts_ids)
    got = _last_logits(half, prompts_ids)
    scale = float(exact.abs().max())
    off_rounded = float((got - want).abs().max()) / scale
    off_exact = float((got - exact).abs().max()) / scale
    assert off_rounded < 1e-5 and off_exact > 20 * off_rounded, (off_rounded, off_exact)
    # above fp16_rows the float weights: a 30-token prefill is then the fp32 one
    above = lean.LeanLlama(model, prefix_cache_mb=0, fp16_rows=29)
    with torch.inference_mode():
        h_above, h_exact = above._hidden(prompts_ids[3]), lean.LeanLlama(model, prefix_cache_mb=0)._hidden(prompts_ids[3])
    assert torch.allclose(h_above, h_exact, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_fp16_weights_part_from_fp32_only_at_near_ties(cache, dtype):
    """Greedy answers with the fp16 weight copies (every product of an fp32 model, the decode passes of
    a bf16 one), batched and alone, leave the fp32 answer only where fp32 is within the bound."""
    from ties import FP16_MARGIN

    if not FBGEMM:
        pytest.skip("no fbgemm in this torch build")
    ref_model = _tiny_llama(torch.float32)
    dec = lean.LeanLlama(_tiny_llama(dtype), prefix_cache_mb=0,
                         fp16_rows=lean.FP16_ALL if dtype == torch.float32 else 16)
    prompts_ids = _prompts(ref_model, (5, 17, 9, 30, 1, 12, 23, 3))
    ref = greedy_ids(ref_model, prompts_ids, **KW)
    bound = FP16_MARGIN if dtype == torch.float32 else BF16_MARGIN
    for got in (dec.greedy_ids(prompts_ids, **KW), [dec.greedy_ids([p], **KW)[0] for p in prompts_ids]):
        parted = [i for i, (a, b) in enumerate(zip(ref, got)) if a != b]
        assert len(parted) <= len(ref) // 4, (ref, got)
        for i in parted:
            margin = first_parting_margin(ref_model, prompts_ids[i], ref[i], got[i])
            assert 0 <= margin < bound, (i, ref[i], got[i], margin)


def test_smoothing_is_exact_in_float_and_makes_int8_closer(cache):
    """The folded smoothing changes no number beyond float rounding; int8 after it is much nearer
    the fp32 logits than int8 without it (alpha 0) on a model with outlier channels."""
    if not FBGEMM:
        pytest.skip("no fbgemm in this torch build")
    model = _outlier_llama()
    prompts_ids = _prompts(model, (5, 17, 9, 30, 1, 12, 23, 3))
    ref = _last_logits(lean.LeanLlama(model, prefix_cache_mb=0), prompts_ids)
    probe = lean.LeanLlama(model, prefix_cache_mb=0, packed=False)
    ranges = probe.activation_ranges(_prompts(model, (25, 14, 31, 8)))
    assert len(ranges) == len(probe.layers) and all(r.dim() == 1 and (r > 0).all() for rr in ranges for r in rr)
    folded = lean.LeanLlama(model, prefix_cache_mb=0, packed=False)
    folded.layers = [(a, (q, None, None), (o, None, None), b, (g, None, None), (d, None, None))
                     for a, q, o, b, g, d in probe.smoothed(ranges)]
    assert float((_last_logits(folded, prompts_ids) - ref).abs().max()) < 1e-3 * float(ref.abs().max())
    err = {}
    for alpha in (0.0, 0.5):
        q8 = lean.LeanLlama(model, prefix_cache_mb=0, packed=False)
        q8.quantize_int8(ranges, alpha)
        assert q8.int8 and all(w[0] is None for layer in q8.layers for w in layer[1:3] + layer[4:])
        err[alpha] = float((_last_logits(q8, prompts_ids) - ref).abs().mean() / ref.std())
    assert err[0.5] < 0.5 * err[0.0], err
    with pytest.raises(ValueError):
        q8.quantize_int8(ranges)
    with pytest.raises(ValueError):
        q8.activation_ranges(prompts_ids)


def test_int8_decoder_keeps_most_greedy_answers_and_its_prefix_cache(cache):
    """int8 greedy decoding mostly starts with the fp32 answer's token (a random model's 10-token
    answers compound any change, so only their first tokens are compared), and its prefix cache holds
    keys of the int8 layers (an episode's next step reuses them, with the answer it gets alone)."""
    if not FBGEMM:
        pytest.skip("no fbgemm in this torch build")
    model = _outlier_llama()
    prompts_ids = _prompts(model, (5, 17, 9, 30, 1, 12, 23, 3))
    ref = lean.LeanLlama(model, prefix_cache_mb=0).greedy_ids(prompts_ids, **KW)
    q8 = lean.LeanLlama(model, prefix_cache_mb=64)
    q8.greedy_ids([prompts_ids[0]], **KW)  # a float prefix cache entry would be dropped by quantize_int8
    q8.quantize_int8(q8.activation_ranges(_prompts(model, (25, 14, 31, 8))))
    assert not q8.prefix.entries
    got = [q8.greedy_ids([p], **KW)[0] for p in prompts_ids]
    assert sum(a[:1] == b[:1] for a, b in zip(ref, got)) >= len(ref) // 2, (ref, got)
    before = q8.prefilled[1]
    longer = prompts_ids[3] + [7, 8]
    alone = lean.LeanLlama(model, prefix_cache_mb=0)
    alone.layers, alone.int8 = q8.layers, True
    assert q8.greedy_ids([longer], **KW) == alone.greedy_ids([longer], **KW)
    assert q8.prefilled[1] - before == 2  # only the 2 new tokens ran


def test_refereed_int8_hands_near_ties_to_the_float_decoder(cache):
    """Answers whose smallest top-2 margin is under the bound are the float decoder's (a bound above
    every margin gives fp32's answers exactly, a bound of 0 int8's own), and the margins reported are
    those of the decoder whose answer was kept."""
    if not FBGEMM:
        pytest.skip("no fbgemm in this torch build")
    model = _outlier_llama()
    prompts_ids = _prompts(model, (5, 17, 9, 30, 1, 12, 23, 3))
    ranges = lean.LeanLlama(model, prefix_cache_mb=0).activation_ranges(_prompts(model, (25, 14, 31, 8)))
    fp32, fp32_m = lean.LeanLlama(model, prefix_cache_mb=0), []
    want = fp32.greedy_ids(prompts_ids, **KW, margins=fp32_m)
    assert len(fp32_m) == len(prompts_ids) and all(m >= 0 for m in fp32_m)
    plain = lean.LeanLlama(model, prefix_cache_mb=0, packed=False)
    plain.quantize_int8(ranges)
    int8_m = []
    int8 = plain.greedy_ids(prompts_ids, **KW, margins=int8_m)
    assert int8 != want  # the random model's long answers part somewhere: the cases below differ
    always = lean.RefereedInt8(model, ranges, margin=float("inf"), prefix_cache_mb=0)
    got_m = []
    assert always.greedy_ids(prompts_ids, **KW, margins=got_m) == want and got_m == pytest.approx(fp32_m)
    assert always.refereed == [8, 8]
    never = lean.RefereedInt8(model, ranges, margin=0.0, prefix_cache_mb=0)
    assert never.greedy_ids(prompts_ids, **KW) == int8 and never.refereed == [8, 0]
    cut = sorted(int8_m)[3] + 1e-6  # the 4 nearest ties go to the referee
    some = lean.RefereedInt8(model, ranges, margin=cut, prefix_cache_mb=0)
    got = some.greedy_ids(prompts_ids, **KW)
    assert some.refereed == [8, 4]
    assert got == [w if m < cut else q for w, q, m in zip(want, int8, int8_m)]


def test_lean_refuses_what_it_cannot_run(cache):
    from peft import LoraConfig, get_peft_model

    model = _tiny_llama(torch.float32)
    peft_model = get_peft_model(model, LoraConfig(r=2, target_modules=["q_proj"]))
    assert not lean.supports(peft_model)  # merge first
    with pytest.raises(ValueError):
        lean.LeanLlama(peft_model)
    from transformers import AutoModelForCausalLM

    assert not lean.supports(AutoModelForCausalLM.from_pretrained(loading.resolve_model("tiny-qwen3")))


@pytest.mark.smollm2
@pytest.mark.parametrize("engine", ["lean", "llama.cpp"])
def test_shipped_controller_decodes_the_same_with_and_without_lean(monkeypatch, engine):
    """Each CPU engine (ASCIIVLA_ENGINE) against the Hugging Face modules, batched and alone."""
    from pathlib import Path

    from ties import assert_same_answers

    from asciivla.acting import observation
    from asciivla.core import sim
    from asciivla.core.scenes import generate_scene
    from asciivla.core.splits import split_seed
    from asciivla.policies.hf import HFPolicy

    shipped = Path(__file__).resolve().parents[1] / "models" / "smollm2-135m-ascii"
    if not (shipped / "adapter_model.safetensors").exists():
        pytest.skip("no shipped adapter in models/")
    if engine == "llama.cpp" and not llama_cpp_installed():
        pytest.skip("llama-cpp-python is not installed (pip install 'asciivla[llamacpp]')")
    monkeypatch.setenv("ASCIIVLA_ENGINE", engine)
    monkeypatch.delenv("ASCIIVLA_DTYPE", raising=False)
    if engine == "llama.cpp":
        monkeypatch.setenv("ASCIIVLA_DTYPE", "fp32")  # llama.cpp runs fp32 weights (what the capability falls back to for it)
    pol = HFPolicy(str(shipped), batch_size=8, device="cpu")  # the CPU decoder is the CPU path, GPU or not
    assert pol.lean is not None and pol.engine == engine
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


def llama_cpp_installed() -> bool:
    from asciivla.inference import llamacpp

    return llamacpp.available()


@pytest.mark.smollm2
def test_shipped_controller_on_the_int8_path_when_asked(monkeypatch, tmp_path):
    """ASCIIVLA_DTYPE=int8: HFPolicy calibrates once (ranges cached per adapter), decodes with int8
    layers and the float referee, and its answers part from fp32 only at near-ties."""
    from pathlib import Path

    from ties import assert_same_answers

    from asciivla.acting import observation
    from asciivla.core import sim
    from asciivla.core.scenes import generate_scene
    from asciivla.core.splits import split_seed
    from asciivla.policies.hf import HFPolicy

    if not FBGEMM:
        pytest.skip("no fbgemm in this torch build")
    shipped = Path(__file__).resolve().parents[1] / "models" / "smollm2-135m-ascii"
    if not (shipped / "adapter_model.safetensors").exists():
        pytest.skip("no shipped adapter in models/")
    monkeypatch.setattr(loading, "cache_dir", lambda: tmp_path)
    monkeypatch.setenv("ASCIIVLA_DTYPE", "int8")
    monkeypatch.delenv("ASCIIVLA_ENGINE", raising=False)
    pol = HFPolicy(str(shipped), batch_size=8, device="cpu")
    assert pol.int8 and isinstance(pol.lean, lean.RefereedInt8) and pol.lean.fast.int8
    cached = list((tmp_path / "int8").glob("*.pt"))
    assert len(cached) == 1
    obs = []
    for k in range(6):
        s = generate_scene(split_seed("test", 700_000_100 + k), ("simple", "complex", "blocked")[k % 3])
        obs.append(observation.observe_scene(s, sim.initial_state(s)))
    got = pol.act(obs)
    assert pol.lean.refereed[0] == len(obs)
    monkeypatch.setenv("ASCIIVLA_DTYPE", "fp32")
    monkeypatch.setenv("ASCIIVLA_ENGINE", "lean")  # torch's fp32 as the reference, whatever this CPU's engine
    ref = HFPolicy(str(shipped), batch_size=8, device="cpu")
    assert not ref.int8
    assert_same_answers(pol, obs, got, ref.act(obs))
    monkeypatch.setenv("ASCIIVLA_DTYPE", "int8")
    again = HFPolicy(str(shipped), batch_size=8, device="cpu")  # the cached ranges: the same int8 layers
    assert list((tmp_path / "int8").glob("*.pt")) == cached and again.act(obs) == got


@pytest.mark.smollm2
def test_guard_alternatives_batched_are_the_ones_found_one_at_a_time(monkeypatch):
    """The progress guard's search on the shipped controller (fp32: exact): observations searched together,
    in chunks, choose what each would alone, and none of them an avoided action."""
    from pathlib import Path

    from asciivla.acting import observation
    from asciivla.core import sim
    from asciivla.core.scenes import generate_scene
    from asciivla.core.splits import split_seed
    from asciivla.policies import hf

    shipped = Path(__file__).resolve().parents[1] / "models" / "smollm2-135m-ascii"
    if not (shipped / "adapter_model.safetensors").exists():
        pytest.skip("no shipped adapter in models/")
    monkeypatch.setenv("ASCIIVLA_DTYPE", "fp32")
    monkeypatch.setattr(hf, "GUARD_CHUNK", 2)  # three observations: a chunk of two and one alone
    pol = hf.HFPolicy(str(shipped), batch_size=8, device="cpu")
    obs = []
    for k in range(3):
        s = generate_scene(split_seed("test", 700_000_100 + k), ("simple", "complex", "simple")[k])
        obs.append(observation.observe_scene(s, sim.initial_state(s)))
    first = [a.strip() for a in pol.act(obs)]
    avoid = [[f] for f in first]
    together = pol.alternatives(obs, avoid)
    assert all(t is not None and t != f for t, f in zip(together, first))
    assert [pol.alternatives([o], [av])[0] for o, av in zip(obs, avoid)] == together
