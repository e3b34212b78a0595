"""Training examples/s and policy decisions/s for smollm2-135m on real prompts: today's configuration
and the product's path on THIS CPU side by side in one run, each lever added one at a time.

    python benchmarks/bench_train.py [--steps 3] [--quick] [--objectives] [--inference-only] [--agreement 200] [--json out.json]

The first line is `asciivla.inference.hardware.capability()`: the CPU, its vector/matrix extensions, and the dtype
and decoder the product picks from them (bf16 only where there are bf16 units: AMX-BF16, AVX512-BF16).

Training (LoRA all-linear, AdamW, forward + backward + step on stage-0 teacher prompts; each
configuration in its own process so its peak RSS and system time are its own):
  baseline   fp32, paper profile (system prompt + raster), logits over every position, padding mask,
             batch 4, LoRA r=16, glibc malloc as it comes: what `asciivla train --engine trainer` runs
  +keepmem   malloc keeps freed memory (`hardware.keep_freed_memory`: no mmap/munmap per large buffer)
  +dtype     the capability's dtype (bf16 base weights under autocast with bf16 units, else fp32)
  +labels    the LM head only at label positions
  +nomask    right padding without an attention mask (exact under causal attention)
  +ways      no system prompt: the "ways" profile (the class raster and its entity list with way points)
  +facts     the "slots-facts" profile (the entity list read from the raster, events, ways; no raster)
  recipe/fp32  the shipped controller's recipe (slots-facts, batch 8 length-grouped, r=16) in plain fp32,
             default malloc: what a CPU without bf16 units ran before
  new        the shipped recipe as `asciivla train --engine fast` runs it here (capability dtype,
             kept memory)
  unlikelihood / dpo  the same recipe with `--objective unlikelihood` / `--objective dpo` (`fast.objective_loss`)
             on the same rows, each with a rejected action (the first bad one of `consequences.Judge.proposals`):
             preference examples/s and peak RSS beside the SFT row "new" (DPO's reference log-probs are
             computed before the timed steps, as the engine does once per run)
Inference (greedy, one decision = one action of the shipped controller, models/smollm2-135m-ascii, on
its own prompt profile; `--no-adapter` times a fresh LoRA instead, 12 decode steps per answer):
  baseline   HFPolicy as before: fp32, `generate`
  +decoder   the capability's dtype + merged LoRA + the unmasked right-padded decoder (`asciivla.inference.greedy`)
  new        what `HFPolicy` runs on this CPU (`capability().engine`): the lean decoder
             (`asciivla.inference.lean`: fused weights, preallocated KV cache, the prefix cache, drafted
             tokens) in the capability's dtype, fp32 on fp16 copies of the weights where fbgemm runs
             (`capability().fp16_rows`; "fp32, fp16 weights" in the table); with ASCIIVLA_ENGINE=llama.cpp,
             llama.cpp on a GGUF export of the merged model (`asciivla.inference.llamacpp`: KV sequences
             kept as a prefix cache, drafted tokens)
  lean       (only with ASCIIVLA_ENGINE=llama.cpp) the lean decoder beside it, as HFPolicy would run it
On an AVX-512 or AMX machine the baseline and new rows are run again with the AVX2 path emulated
(`ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2`, so bf16 is off):
the best path for an AVX2-only CPU. One decision is the median over 8 consecutive steps of episodes
(as `asciivla demo` runs them, so the prefix cache sees an episode's earlier prompts); prefill
tokens/s is measured cold (no prefix cache) on the same prompts. Batched decisions/s: 16 val
episodes stepped in lockstep (batch k = step k of each, as `asciivla eval` batches them), 2 steps;
"the same alone": those 32 decisions again, one prompt at a time in the same order (so with the same
prefix reuse), and "batched / alone" the throughput batching adds on that workload (the 8-step
"one decision" figure reuses more of each prompt: most of a lockstep batch is episodes' first steps).
"Prefill share": the part of the lean decoder's decoding time spent in prefills, one prompt at a time /
batched; batching shares the decode passes between rows but not prefill work, so the bench also prints
the most batched / alone can reach at the batched prefill cost per decision. `--agreement N` also decodes N
held-out prompts with the product path and with fp32 greedy (HF modules) and reports the share of
identical answers, with the fp32 logit margin where they part.

Every configuration trains on the same 8 x (steps + 1) examples (examples/s over all but the first,
warm-up batch); every figure is printed with its ratio to the baseline measured in the same run.
Each row also gives "steal": the share of CPU time the hypervisor gave to other guests while it ran
(/proc/stat; a virtual machine only). Above 5 % the bench says so: such figures are slower and noisier
than the CPU itself, so compare rows of one run only.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from contextlib import nullcontext

os.environ.setdefault("HF_HUB_OFFLINE", "1")

TRAIN_CONFIGS = {
    "baseline": dict(dtype="fp32", profile="paper", labels_only=False, mask=True, batch=4, r=16, keepmem=False),
    "+keepmem": dict(dtype="fp32", profile="paper", labels_only=False, mask=True, batch=4, r=16),
    "+dtype": dict(dtype="auto", profile="paper", labels_only=False, mask=True, batch=4, r=16),
    "+labels": dict(dtype="auto", profile="paper", labels_only=True, mask=True, batch=4, r=16),
    "+nomask": dict(dtype="auto", profile="paper", labels_only=True, mask=False, batch=4, r=16),
    "+ways": dict(dtype="auto", profile="ways", labels_only=True, mask=False, batch=4, r=16),
    "+facts": dict(dtype="auto", profile="slots-facts", labels_only=True, mask=False, batch=4, r=16),
    "recipe/fp32": dict(dtype="fp32", profile="slots-facts", labels_only=True, mask=False, batch=8, r=16, grouped=True,
                        keepmem=False),
    "new": dict(dtype="auto", profile="slots-facts", labels_only=True, mask=False, batch=8, r=16, grouped=True),
    "unlikelihood": dict(dtype="auto", profile="slots-facts", labels_only=True, mask=False, batch=8, r=16, grouped=True,
                         objective="unlikelihood"),
    "dpo": dict(dtype="auto", profile="slots-facts", labels_only=True, mask=False, batch=8, r=16, grouped=True, objective="dpo"),
}
QUICK = ("baseline", "+keepmem", "+labels", "recipe/fp32", "new", "unlikelihood", "dpo")
# the AVX2 path on an AVX-512/AMX machine: torch's kernels, oneDNN and MKL all capped at AVX2 (bf16 off)
AVX2_ENV = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2",
            "FBGEMM_ENABLE_INSTRUCTIONS": "AVX2"}
SHIPPED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models", "smollm2-135m-ascii")
MAX_NEW = 16  # a trained controller's answer ends well before this (the longest action is 14 characters)


def real_rows(n: int, seed0: int = 0, split: str = "train") -> list[dict]:
    """Teacher states of `split` episodes in the paper's regime mix (every step, in episode order).
    Training rows are train-split; inference and agreement rows val-split (held out from training)."""
    from asciivla.acting.policy import TeacherPolicy
    from asciivla.acting.rollout import EpisodeSpec, run_episodes
    from asciivla.core.splits import split_seed

    regimes = ("simple",) * 4 + ("complex", "blocked", "narrow", "undefined")
    rows, k = [], 0
    while len(rows) < n:
        specs = [EpisodeSpec(regimes[(k + i) % len(regimes)], split_seed(split, 7_000_000 + seed0 + k + i))
                 for i in range(16)]
        k += 16
        for e, log in enumerate(run_episodes(TeacherPolicy(), specs, batch_size=16)):
            rows += [{"obs": ob, "action": st.action, "episode": k - 16 + e, "step": j}
                     for j, (st, ob) in enumerate(zip(log.steps, log.observations()))]
    return rows[:n]


def lockstep_rows(episodes: int, steps: int, split: str = "val") -> list[dict]:
    """The first `steps` states of `episodes` episodes, step by step, as a batched eval meets them
    (batch k holds step k of every episode; episodes shorter than `steps` are skipped)."""
    rows = real_rows(episodes * 12, seed0=30_000, split=split)
    by_ep: dict[int, list[dict]] = {}
    for r in rows:
        by_ep.setdefault(r["episode"], []).append(r)
    eps = [v for v in by_ep.values() if len(v) >= steps][:episodes]
    return [ep[j] for j in range(steps) for ep in eps]


def _dtype(name: str):
    from asciivla.inference import hardware

    return hardware.torch_dtype(name)


def _model(dtype: str, r: int):
    import torch
    from peft import LoraConfig, get_peft_model
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla.inference import loading

    path = loading.resolve_model("smollm2-135m")
    tok = AutoTokenizer.from_pretrained(path)
    model = AutoModelForCausalLM.from_pretrained(path, dtype=_dtype(dtype))
    model = get_peft_model(model, LoraConfig(r=r, lora_alpha=2 * r, lora_dropout=0.0, target_modules="all-linear",
                                             task_type="CAUSAL_LM"))
    for p in model.parameters():
        if p.requires_grad:
            p.data = p.data.float()
    return model, tok


def train_one(name: str, steps: int) -> dict:
    """One training configuration: warm-up step, then `steps` timed steps; examples/s, peak RSS, and
    the share of the timed steps' CPU time spent in the kernel."""
    from types import SimpleNamespace

    import torch

    from asciivla.inference import hardware
    from asciivla.inference.greedy import body_and_head
    from asciivla.training import fast as ft

    c = TRAIN_CONFIGS[name]
    if c.get("keepmem", True):
        hardware.keep_freed_memory()
    model, tok = _model(c["dtype"], c["r"])
    model.train()
    # every configuration trains on the same 8 * (steps + 1) examples, so tokens per example match
    rows = real_rows(8 * (steps + 1))
    objective = c.get("objective")
    if objective:
        rows = [dict(r, rejected=_rejected(r)) for r in rows]
    ex = ft.encode_rows(tok, rows, "actions", c["profile"], pairs=bool(objective))
    if c.get("grouped"):
        batches = ft.length_grouped_batches([len(e[0]) for e in ex], c["batch"], seed=0, group=steps + 1)
    else:
        batches = [list(range(k, k + c["batch"])) for k in range(0, len(ex), c["batch"])]
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    dt = _dtype(c["dtype"])
    autocast = dt if dt != torch.float32 else None
    times, toks, n_timed, user, system = [], [], 0, 0.0, 0.0
    ref = None
    if objective == "dpo":
        model.eval()
        ref = ft.reference_logps(model, ex, tok.pad_token_id, autocast, "cpu")
        model.train()
    ocfg = SimpleNamespace(objective=objective, ul_weight=1.0, dpo_beta=0.1, sft_weight=1.0) if objective else None
    for k, b in enumerate(batches):
        ids, mask, rws, pos, tgt = ft.collate([ex[i] for i in b], tok.pad_token_id)
        t = time.perf_counter()
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        if objective:
            loss, _ = ft.objective_loss(model, [ex[i] for i in b], tok.pad_token_id, autocast, "cpu", ocfg,
                                        [ref.get(i) for i in b] if ref is not None else None)
        elif c["labels_only"]:
            if c["mask"]:
                body, head = body_and_head(model)
                with torch.autocast("cpu", dtype=autocast) if autocast else nullcontext():
                    h = body(input_ids=ids, attention_mask=mask).last_hidden_state
                    loss = torch.nn.functional.cross_entropy(head(h[rws, pos]).float(), tgt)
            else:
                loss = ft.label_loss(model, ids, mask, rws, pos, tgt, autocast)
        else:
            labels = torch.full_like(ids, -100)
            labels[rws, pos + 1] = tgt
            with torch.autocast("cpu", dtype=autocast) if autocast else nullcontext():
                loss = model(input_ids=ids, attention_mask=mask, labels=labels).loss
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        if k:  # the first step is warm-up
            r1 = resource.getrusage(resource.RUSAGE_SELF)
            user += r1.ru_utime - r0.ru_utime
            system += r1.ru_stime - r0.ru_stime
            times.append(time.perf_counter() - t)
            toks.append(int(mask.sum()) / len(b))
            n_timed += len(b)
    per_step = statistics.median(times)
    return {"name": name, "examples_per_s": n_timed / sum(times), "step_s": per_step, "batch": c["batch"],
            "dtype": str(dt).replace("torch.", ""), "system_share": system / max(user + system, 1e-9),
            "tokens_per_example": statistics.mean(toks), "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def _rejected(row: dict) -> str | None:
    """The first bad proposal from the row's state (what `dagger-collect` rejects where the policy is right)."""
    from asciivla.core.consequences import Judge

    ob = row["obs"]
    judge = Judge(ob.scene)
    previous = ob.actions[-1] if ob.actions else None
    return next((v.action for v in (judge.judge(ob.state, a, previous) for a in judge.proposals(ob.state, previous))
                 if v.bad), None)


def _adapter_model(dtype: str, adapter: str):
    """The base model with a trained LoRA adapter (a run directory or models/<name>)."""
    from peft import PeftModel
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla.inference import loading

    path = loading.resolve_model(json.loads(open(os.path.join(adapter, "meta.json")).read())["model"])
    tok = AutoTokenizer.from_pretrained(path)
    base = AutoModelForCausalLM.from_pretrained(path, dtype=_dtype(dtype))
    return PeftModel.from_pretrained(base, adapter), tok


def _texts(tok, n: int, adapter: str | None, new: bool, seed0: int = 10_000,
           rows: list[dict] | None = None) -> tuple[list[str], str]:
    from asciivla.training import fast as ft

    if adapter:
        profile = json.loads(open(os.path.join(adapter, "meta.json")).read()).get("profile", "paper")
    else:
        profile = "slots-facts" if new else "paper"
    rows = rows if rows is not None else real_rows(n, seed0=seed0, split="val")
    return [ft.prompt_text(tok, r["obs"], "actions", profile) for r in rows], profile


def product_decoder(model, tok, cap, prefix_cache_mb: float = 512, profile: str = "slots-facts", ranges: list | None = None,
                    engine: str | None = None):
    """The CPU decoder `HFPolicy` builds on this machine: llama.cpp on a GGUF export of the merged
    model where the capability picks that engine, int8 with the float referee where it picks int8
    (calibrated as the policy calibrates, `policies.hf.calibration_ids`), else the float lean decoder.
    `ranges`: activation ranges measured earlier for this model; `engine`: another engine than the
    capability's ("lean" for the lean row beside llama.cpp); prefix_cache_mb=0: no prefix reuse."""
    from asciivla.inference.lean import LeanLlama, RefereedInt8
    from asciivla.policies.hf import calibration_ids

    engine = engine or cap.engine
    if engine == "llama.cpp":
        import hashlib

        from asciivla.inference import llamacpp, loading

        h = hashlib.sha256(b"bench")
        for v in model.state_dict().values():  # the merged weights themselves (~1 s)
            h.update(v.detach().float().contiguous().numpy().tobytes())
        tag = h.hexdigest()
        path = llamacpp.cached_gguf(model, loading.source_gguf(loading.resolve_model("smollm2-135m")), tag, cap.gguf)
        return llamacpp.LlamaCppDecoder(path, reuse=prefix_cache_mb > 0)
    if not cap.int8:
        return LeanLlama(model, prefix_cache_mb=prefix_cache_mb, fp16_rows=cap.fp16_rows)
    if ranges is None:
        ranges = LeanLlama(model, prefix_cache_mb=0).activation_ranges(calibration_ids(tok, "actions", profile))
    return RefereedInt8(model, ranges, prefix_cache_mb=prefix_cache_mb)


def infer_one(name: str, n: int, adapter: str | None = None) -> dict:
    """Decision latency (one prompt at a time, 8 consecutive steps of episodes), batched decisions/s,
    and cold prefill tokens/s.

    With `adapter` (a trained controller), every row runs that adapter on its own prompt profile, and
    an answer ends at end-of-turn (at most MAX_NEW tokens): a decision is what the controller really
    emits. Without one, a fresh LoRA (the base model) never ends its answer, so every decision costs
    exactly 12 decode steps; the baseline row then uses the paper profile."""
    import torch

    from asciivla.inference import hardware
    from asciivla.inference.drafts import DSLDraft
    from asciivla.inference.greedy import greedy_texts

    new = name != "baseline"
    cap = hardware.capability()
    engine = "lean" if name == "lean" else None  # the lean decoder beside llama.cpp where that is the product
    dtype = cap.dtype if new else "fp32"
    if name == "new":
        hardware.keep_freed_memory()
    if adapter:
        model, tok = _adapter_model(dtype, adapter)
        max_new = MAX_NEW
    else:
        model, tok = _model(dtype, 8)
        max_new = 12
    model = model.merge_and_unload().eval()
    texts, profile = _texts(tok, n, adapter, new)
    eos = [t for t in {tok.eos_token_id, tok.pad_token_id} if t is not None]
    dec = product_decoder(model, tok, cap, profile=profile, engine=engine) if name in ("new", "lean") else None

    def hf_generate(batch: list[str], m: int) -> list[str]:
        tok.padding_side = "left"
        enc = tok(batch, return_tensors="pt", padding=True, add_special_tokens=False)
        with torch.inference_mode():
            g = model.generate(**enc, do_sample=False, max_new_tokens=m, pad_token_id=tok.pad_token_id,
                               eos_token_id=eos, temperature=None, top_p=None, top_k=None)
        return [tok.decode(x, skip_special_tokens=True) for x in g[:, enc["input_ids"].shape[1]:]]

    def lean_texts(d, batch: list[str], m: int) -> list[str]:
        enc = tok(batch, add_special_tokens=False)["input_ids"]
        drafts = [DSLDraft(tok, t) for t in batch]  # as HFPolicy does
        ids = d.greedy_ids(enc, max_new_tokens=m, eos_ids=eos, pad_id=tok.pad_token_id, drafts=drafts)
        return [tok.decode(x, skip_special_tokens=True).strip() for x in ids]

    def run(batch: list[str], m: int = max_new, d=None) -> list[str]:
        d = d or dec
        if d is not None:
            return lean_texts(d, batch, m)
        return greedy_texts(model, tok, batch, max_new_tokens=m, batch_size=len(batch)) if new else hf_generate(batch, m)

    # cold prefill: the prompt and one token, no prefix cache
    cold = product_decoder(model, tok, cap, 0, profile, getattr(dec, "ranges", None), engine) if dec is not None else None
    run(texts[8:9], 1, cold)
    s = time.perf_counter()
    for t in texts[:8]:
        run([t], 1, cold)
    prefill_tok_s = sum(len(tok(t, add_special_tokens=False)["input_ids"]) for t in texts[:8]) / (time.perf_counter() - s)
    run(texts[-1:])  # warm-up (a prompt of another episode: the prefix cache holds no step before the timed ones)
    single, answers, tokens = [], [], []
    t_single = list(getattr(dec, "seconds", [0.0, 0.0]))
    for t in texts[:8]:
        s = time.perf_counter()
        answers += run([t])
        single.append(time.perf_counter() - s)
        tokens.append(len(tok(answers[-1].strip(), add_special_tokens=False)["input_ids"]) + 1)  # + end-of-turn
    # the share of a decision spent prefilling (the lean decoder times it): batching shares decode
    # passes between rows, not prefill work, so batched/single cannot pass 1 / (prefill share)
    share = (lambda a, b: (b[0] - a[0]) / (b[1] - a[1]) if b[1] > a[1] else None)
    prefill_share = share(t_single, getattr(dec, "seconds", [0.0, 0.0]))
    bs = 16
    lock, _ = _texts(tok, 0, adapter, new, rows=lockstep_rows(bs, n // bs))
    if dec is not None:
        # a fresh prefix cache: the batched figure's reuse is its own
        dec = product_decoder(model, tok, cap, profile=profile, ranges=getattr(dec, "ranges", None), engine=engine)
    s = time.perf_counter()
    batched_answers = []
    for k in range(0, len(lock), bs):  # step k of 16 episodes per batch, as `asciivla eval` runs them
        batched_answers += run(lock[k:k + bs])
    batched = len(lock) / (time.perf_counter() - s)
    batched_prefill_share = share([0.0, 0.0], dec.seconds) if hasattr(dec, "seconds") else None
    batched_dec = dec
    # the same decisions one at a time, in the same order (the same prefix reuse): what batching gains
    if dec is not None:
        dec = product_decoder(model, tok, cap, profile=profile, ranges=getattr(dec, "ranges", None), engine=engine)
    s = time.perf_counter()
    for t in lock:
        run([t], d=dec)
    alone = len(lock) / (time.perf_counter() - s)
    dec = batched_dec
    reuse = (1 - dec.prefilled[1] / dec.prefilled[0]) if dec is not None else 0.0
    if name == "new" and cap.int8:
        dtype = "int8+referee"
    elif name == "new" and cap.engine == "llama.cpp":
        dtype = f"{cap.gguf.lower()} (llama.cpp)"
    elif name in ("new", "lean") and cap.fp16_rows:
        dtype = f"{dtype}, fp16 weights"
    return {"name": name, "dtype": dtype, "decision_s": statistics.median(single), "single_per_s": 1 / statistics.median(single),
            "batched_per_s": batched, "alone_per_s": alone, "batch": bs, "answers": [a.strip() for a in answers],
            "batched_answers": [a.strip() for a in batched_answers], "prefill_tok_s": prefill_tok_s,
            "prefix_reuse": reuse, "prefill_share": prefill_share, "batched_prefill_share": batched_prefill_share,
            "answer_tokens": statistics.median(tokens), "adapter": adapter, "profile": profile,
            "capability": cap.line()}


def agreement(n: int, adapter: str) -> dict:
    """The product path's answers against fp32 greedy (HF modules) on n held-out prompts, in episode
    order and batches of 16 as an eval runs them; where they part, the fp32 logit margin between the
    two tokens at the first differing position (a near-tie is a margin near 0)."""
    import torch

    from asciivla.inference import hardware
    from asciivla.inference.drafts import DSLDraft
    from asciivla.inference.greedy import greedy_ids


    ref_model, tok = _adapter_model("fp32", adapter)
    ref_model = ref_model.merge_and_unload().eval()
    cap = hardware.capability()
    model = ref_model
    if cap.dtype != "fp32":
        model, _ = _adapter_model(cap.dtype, adapter)
        model = model.merge_and_unload().eval()
    texts, profile = _texts(tok, n, adapter, True, seed0=50_000)
    dec = product_decoder(model, tok, cap, profile=profile)
    enc = [tok(t, add_special_tokens=False)["input_ids"] for t in texts]
    eos = [t for t in {tok.eos_token_id, tok.pad_token_id} if t is not None]
    ref, got = [], []
    t0 = time.perf_counter()
    for k in range(0, n, 16):
        ref += greedy_ids(ref_model, enc[k:k + 16], max_new_tokens=MAX_NEW, eos_ids=eos, pad_id=tok.pad_token_id)
    t1 = time.perf_counter()
    for k in range(0, n, 16):
        got += dec.greedy_ids(enc[k:k + 16], max_new_tokens=MAX_NEW, eos_ids=eos, pad_id=tok.pad_token_id,
                              drafts=[DSLDraft(tok, t) for t in texts[k:k + 16]])
    t2 = time.perf_counter()
    margins = []
    for p, a, b in zip(enc, ref, got):
        if a == b:
            continue
        j = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
        x = a[j] if j < len(a) else eos[0]
        y = b[j] if j < len(b) else eos[0]
        with torch.inference_mode():
            logits = ref_model(input_ids=torch.tensor([p + a[:j]])).logits[0, -1].float()
        margins.append(round(float(logits[x] - logits[y]), 3))
    dtype = ("int8+referee" if cap.int8 else f"{cap.gguf.lower()} (llama.cpp)" if cap.engine == "llama.cpp"
             else f"{cap.dtype}, fp16 weights" if cap.fp16_rows else cap.dtype)
    return {"n": n, "same": n - len(margins), "margins": margins, "dtype": dtype,
            "ref_s": t1 - t0, "product_s": t2 - t1, "prefix_reuse": 1 - dec.prefilled[1] / dec.prefilled[0],
            "refereed": getattr(dec, "refereed", None)}


def _subprocess(kind: str, name: str, steps: int, adapter: str | None = None, env: dict | None = None,
                n: int = 0) -> dict:
    from asciivla.inference import hardware

    extra = ["--adapter", adapter] if adapter else ["--no-adapter"]
    t0 = hardware.cpu_clock()
    out = subprocess.run([sys.executable, __file__, "--one", kind, name, "--steps", str(steps), "--agreement", str(n)]
                         + extra, capture_output=True, text=True, check=True, env={**os.environ, **(env or {})})
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["steal"] = hardware.steal_share(t0, hardware.cpu_clock())  # the hypervisor's share, over the whole process
    return res


def _steal(r: dict) -> str:
    return "n/a" if r.get("steal") is None else f"{100 * r['steal']:.0f} %"


def _steal_note(rows: list[dict]) -> None:
    worst = max((r["steal"] for r in rows if r.get("steal") is not None), default=None)
    if worst is not None and worst > 0.05:
        print(f"\nnote: this virtual machine lost up to {100 * worst:.0f} % of its CPU time to other guests "
              "(steal, /proc/stat) during these rows: its figures are slower and noisier than the CPU; "
              "compare rows of one run, and rerun when steal is low")


def _shares(r: dict) -> str:
    """The prefill share of a decision, alone / batched (timed by the lean decoder; n/a elsewhere)."""
    a, b = r.get("prefill_share"), r.get("batched_prefill_share")
    return "n/a" if a is None or b is None else f"{100 * a:.0f} % / {100 * b:.0f} %"


def _infer_table(inf: list[dict], b0: dict) -> None:
    print("| inference | dtype | one decision (s) | x baseline | batched decisions/s | the same alone /s | batched / alone | "
          "prefill tok/s (cold) | prompt tokens reused | prefill share single / batched | answer tokens | steal |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in inf:
        print(f"| {r['name']} | {r['dtype']} | {r['decision_s']:.3f} | {b0['decision_s'] / r['decision_s']:.2f}x faster | "
              f"{r['batched_per_s']:.2f} (batch {r['batch']}) | {r['alone_per_s']:.2f} | "
              f"{r['batched_per_s'] / r['alone_per_s']:.2f}x | "
              f"{r['prefill_tok_s']:.0f} | {100 * r['prefix_reuse']:.0f} % | {_shares(r)} | {r['answer_tokens']:.0f} | "
              f"{_steal(r)} |")
    for r in inf:
        if r.get("batched_prefill_share"):
            per = r["batched_prefill_share"] / r["batched_per_s"]  # prefill seconds per decision, batched
            print(f"{r['name']}: batched, prefilling alone takes {per:.3f} s per decision; batching shares decode "
                  f"passes, not prefill work, so batched / alone stays under {1 / (r['alone_per_s'] * per):.2f}x "
                  f"unless a decision prefills fewer tokens")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3, help="timed training steps per configuration (after one warm-up)")
    ap.add_argument("--quick", action="store_true", help=f"training configurations {', '.join(QUICK)} only")
    ap.add_argument("--objectives", action="store_true",
                    help="training rows new (SFT), unlikelihood and dpo only (their ratios are to new), no inference rows")
    ap.add_argument("--inference-only", action="store_true", help="skip the training configurations")
    ap.add_argument("--train-only", action="store_true", help="skip the inference rows")
    ap.add_argument("--no-emulate", action="store_true", help="skip the AVX2-emulated rows")
    ap.add_argument("--agreement", type=int, default=0, metavar="N",
                    help="also compare the product path's answers with fp32 greedy on N held-out prompts")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--adapter", default=SHIPPED if os.path.exists(os.path.join(SHIPPED, "meta.json")) else None,
                    help="trained adapter whose decisions the inference rows time (default: the shipped controller "
                         f"{SHIPPED}, when present)")
    ap.add_argument("--no-adapter", dest="adapter", action="store_const", const=None,
                    help="time a fresh LoRA instead: the base model never ends an answer, so 12 decode steps each")
    ap.add_argument("--one", nargs=2, metavar=("KIND", "NAME"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        kind, name = a.one
        res = (train_one(name, a.steps) if kind == "train" else agreement(a.agreement, a.adapter) if kind == "agree"
               else infer_one(name, 32, a.adapter))
        print(json.dumps(res))
        return
    import torch

    from asciivla.inference import hardware

    cap = hardware.capability()
    print(f"capability: {cap.line()}")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, smollm2-135m, real stage-0 prompts")
    names = (() if a.inference_only else ("new", "unlikelihood", "dpo") if a.objectives else QUICK if a.quick
             else tuple(TRAIN_CONFIGS))
    if a.objectives:
        a.train_only, a.no_emulate = True, True
    train = [_subprocess("train", n, a.steps) for n in names]
    if train:
        base = train[0]["examples_per_s"]
        print("\n| training config | dtype | examples/s | x baseline | s/step | system time | batch | tokens/example | "
              "peak RSS GB | steal |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in train:
            print(f"| {r['name']} | {r['dtype']} | {r['examples_per_s']:.3f} | {r['examples_per_s'] / base:.2f}x | "
                  f"{r['step_s']:.2f} | {100 * r['system_share']:.0f} % | {r['batch']} | {r['tokens_per_example']:.0f} | "
                  f"{r['peak_rss_gb']:.1f} | {_steal(r)} |")
        sft = next((r for r in train if r["name"] == "new"), None)
        for r in train:
            if sft is not None and r["name"] in ("unlikelihood", "dpo"):
                print(f"{r['name']}: {r['examples_per_s'] / sft['examples_per_s']:.2f}x the SFT row's examples/s, "
                      f"peak RSS {r['peak_rss_gb']:.1f} GB against {sft['peak_rss_gb']:.1f} GB")
        if not a.no_emulate and cap.aten.upper() == "AVX512":
            emu = [_subprocess("train", n, a.steps, env=AVX2_ENV) for n in ("recipe/fp32", "new")]
            print(f"\ntraining with the AVX2 path emulated ({' '.join(f'{k}={v}' for k, v in AVX2_ENV.items())})")
            print("| training config | dtype | examples/s | x recipe/fp32 | s/step | system time |")
            print("|---|---|---|---|---|---|")
            for r in emu:
                print(f"| {r['name']} | {r['dtype']} | {r['examples_per_s']:.3f} | "
                      f"{r['examples_per_s'] / emu[0]['examples_per_s']:.2f}x | {r['step_s']:.2f} | "
                      f"{100 * r['system_share']:.0f} % |")
            train += [{**r, "name": r["name"] + " [avx2]"} for r in emu]
    if a.train_only:
        _steal_note(train)
        if a.json:
            with open(a.json, "w") as f:
                json.dump({"capability": cap.as_dict(), "train": train}, f, indent=2)
        return
    rows = ("baseline", "+decoder", "new") + (("lean",) if cap.engine == "llama.cpp" else ())
    inf = [_subprocess("infer", n, a.steps, a.adapter) for n in rows]
    b0 = inf[0]
    what = (f"adapter {a.adapter}, {b0['profile']} profile on every row, answers end at end-of-turn"
            if a.adapter else "fresh LoRA, 12 decode steps per answer")
    print(f"\ninference on this CPU: {what}")
    _infer_table(inf, b0)
    same = sum(x == y for x, y in zip(inf[0]["batched_answers"], inf[2]["batched_answers"]))
    print(f"\nnew and the fp32 baseline gave the same answer on {same} of {len(inf[2]['batched_answers'])} prompts")
    emulated = []
    if not a.no_emulate and cap.aten.upper() == "AVX512":
        emulated = [_subprocess("infer", n, a.steps, a.adapter, env=AVX2_ENV) for n in ("baseline", "new")]
        print(f"\ninference with the AVX2 path emulated ({' '.join(f'{k}={v}' for k, v in AVX2_ENV.items())}): "
              f"{emulated[1]['capability']}")
        _infer_table(emulated, emulated[0])
    elif not a.no_emulate:
        print(f"\n(no AVX2 emulation row: torch's kernels here are {cap.aten}, already the narrowest path)")
    if not cap.bf16_units:
        print("(the bf16 path of an AMX/AVX512-BF16 CPU cannot be emulated on this one: it has no bf16 units)")
    agree = None
    if a.agreement and a.adapter:
        agree = _subprocess("agree", "new", a.steps, a.adapter, n=a.agreement)
        print(f"\nagreement with fp32 greedy on {agree['n']} held-out prompts ({agree['dtype']} product path): "
              f"{agree['same']}/{agree['n']} = {100 * agree['same'] / agree['n']:.1f} %; fp32 logit margins where they "
              f"part: {agree['margins']}; prompt tokens reused {100 * agree['prefix_reuse']:.0f} %"
              + (f"; answers the float referee re-decided: {agree['refereed'][1]}/{agree['refereed'][0]}"
                 if agree.get("refereed") else ""))
    _steal_note(train + inf + emulated + ([agree] if agree else []))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"capability": cap.as_dict(), "train": train, "inference": inf, "emulated_avx2": emulated,
                       "agreement": agree}, f, indent=2)


if __name__ == "__main__":
    main()
