"""Training examples/s and policy decisions/s for smollm2-135m on real prompts: today's configuration
and the new default side by side in one run, each lever added one at a time.

    python benchmarks/bench_train.py [--steps 3] [--quick] [--inference-only] [--json out.json]

Training (LoRA all-linear, AdamW, forward + backward + step on stage-0 teacher prompts; each
configuration in its own process so its peak RSS is its own):
  baseline   fp32, paper profile (system prompt + raster), logits over every position, padding mask,
             batch 4, LoRA r=16: what `asciivla train --engine trainer` runs on a CPU today
  +bf16      bf16 base weights, fp32 LoRA under autocast
  +labels    the LM head only at label positions
  +nomask    right padding without an attention mask (exact under causal attention)
  +compact   no system prompt (the "compact" profile)
  +sparse    the "sparse" profile (row-labelled class runs)
  +blobs     the "blobs" profile (the raster read as a list of entities with grid coordinates)
  new        +blobs with batch 8 in length-grouped batches, LoRA r=16: the recipe of the shipped
             controller
Inference (greedy, one decision = one action of the shipped controller, models/smollm2-135m-ascii, on
its own prompt profile, every row; `--no-adapter` times a fresh LoRA instead, 12 decode steps per
answer, with the paper profile on the baseline row):
  baseline   HFPolicy as before: fp32, `generate`
  +decoder   bf16 + merged LoRA + the unmasked right-padded decoder (`asciivla.decode`)
  new        +decoder with the lean CPU decoder (`asciivla.lean`: fused weights, preallocated KV cache,
             and drafted tokens verified several per pass, `asciivla.draft`), what
             `HFPolicy` runs on a CPU; its answers are compared with +decoder's (same prompts)

Every configuration trains on the same 8 x (steps + 1) examples (examples/s over all but the first,
warm-up batch); every figure is printed with its ratio to the baseline measured in the same run.
"""

from __future__ import annotations

import argparse
from contextlib import nullcontext
import json
import os
import resource
import statistics
import subprocess
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")

TRAIN_CONFIGS = {
    "baseline": dict(dtype="fp32", profile="paper", labels_only=False, mask=True, batch=4, r=16),
    "+bf16": dict(dtype="bf16", profile="paper", labels_only=False, mask=True, batch=4, r=16),
    "+labels": dict(dtype="bf16", profile="paper", labels_only=True, mask=True, batch=4, r=16),
    "+nomask": dict(dtype="bf16", profile="paper", labels_only=True, mask=False, batch=4, r=16),
    "+compact": dict(dtype="bf16", profile="compact", labels_only=True, mask=False, batch=4, r=16),
    "+sparse": dict(dtype="bf16", profile="sparse", labels_only=True, mask=False, batch=4, r=16),
    "+blobs": dict(dtype="bf16", profile="blobs", labels_only=True, mask=False, batch=4, r=16),
    "new": dict(dtype="bf16", profile="blobs", labels_only=True, mask=False, batch=8, r=16, grouped=True),
}
QUICK = ("baseline", "+bf16", "+labels", "new")
SHIPPED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "models", "smollm2-135m-ascii")
MAX_NEW = 16  # a trained controller's answer ends well before this (the longest action is 14 characters)


def real_rows(n: int, seed0: int = 0) -> list[dict]:
    """Stage-0 teacher states of train-split episodes in the paper's regime mix (every step)."""
    from asciivla.policies.base import TeacherPolicy
    from asciivla.rollout import EpisodeSpec, run_episodes

    regimes = ("simple",) * 4 + ("complex", "blocked", "narrow", "undefined")
    rows, k = [], 0
    while len(rows) < n:
        specs = [EpisodeSpec(regimes[(k + i) % len(regimes)], 7_000_000 + seed0 + k + i) for i in range(16)]
        k += 16
        for log in run_episodes(TeacherPolicy(), specs, batch_size=16):
            rows += [{"obs": ob, "action": st.action} for st, ob in zip(log.steps, log.observations())]
    return rows[:n]


def _model(dtype: str, r: int):
    import torch
    from peft import LoraConfig, get_peft_model
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla import models

    path = models.resolve_model("smollm2-135m")
    tok = AutoTokenizer.from_pretrained(path)
    model = AutoModelForCausalLM.from_pretrained(path, dtype=torch.bfloat16 if dtype == "bf16" else torch.float32)
    model = get_peft_model(model, LoraConfig(r=r, lora_alpha=2 * r, lora_dropout=0.0, target_modules="all-linear",
                                             task_type="CAUSAL_LM"))
    for p in model.parameters():
        if p.requires_grad:
            p.data = p.data.float()
    return model, tok


def train_one(name: str, steps: int) -> dict:
    """One training configuration: warm-up step, then `steps` timed steps; examples/s and peak RSS."""
    import torch

    from asciivla import fast_train as ft
    from asciivla.decode import body_and_head

    c = TRAIN_CONFIGS[name]
    model, tok = _model(c["dtype"], c["r"])
    model.train()
    # every configuration trains on the same 8 * (steps + 1) examples, so tokens per example match
    rows = real_rows(8 * (steps + 1))
    ex = ft.encode_rows(tok, rows, "actions", c["profile"])
    if c.get("grouped"):
        batches = ft.length_grouped_batches([len(i) for i, _ in ex], c["batch"], seed=0, group=steps + 1)
    else:
        batches = [list(range(k, k + c["batch"])) for k in range(0, len(ex), c["batch"])]
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-4)
    autocast = torch.bfloat16 if c["dtype"] == "bf16" else None
    times, toks, n_timed = [], [], 0
    for k, b in enumerate(batches):
        ids, mask, rws, pos, tgt = ft.collate([ex[i] for i in b], tok.pad_token_id)
        t = time.perf_counter()
        if c["labels_only"]:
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
            times.append(time.perf_counter() - t)
            toks.append(int(mask.sum()) / len(b))
            n_timed += len(b)
    per_step = statistics.median(times)
    return {"name": name, "examples_per_s": n_timed / sum(times), "step_s": per_step, "batch": c["batch"],
            "tokens_per_example": statistics.mean(toks), "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def _adapter_model(dtype: str, adapter: str):
    """The base model with a trained LoRA adapter (a run directory or models/<name>)."""
    import torch
    from peft import PeftModel
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla import models

    path = models.resolve_model(json.loads(open(os.path.join(adapter, "meta.json")).read())["model"])
    tok = AutoTokenizer.from_pretrained(path)
    base = AutoModelForCausalLM.from_pretrained(path, dtype=torch.bfloat16 if dtype == "bf16" else torch.float32)
    return PeftModel.from_pretrained(base, adapter), tok


def infer_one(name: str, n: int, adapter: str | None = None) -> dict:
    """Decision latency (one prompt at a time) and batched decisions/s.

    With `adapter` (a trained controller), every row runs that adapter on its own prompt profile, and
    an answer ends at end-of-turn (at most MAX_NEW tokens): a decision is what the controller really
    emits. Without one, a fresh LoRA (the base model) never ends its answer, so every decision costs
    exactly 12 decode steps; the baseline row then uses the paper profile."""
    import torch

    from asciivla import fast_train as ft
    from asciivla.decode import greedy_texts

    from asciivla.draft import DSLDraft
    from asciivla.lean import LeanLlama

    new = name != "baseline"
    if adapter:
        model, tok = _adapter_model("bf16" if new else "fp32", adapter)
        profile = json.loads(open(os.path.join(adapter, "meta.json")).read()).get("profile", "paper")
        max_new = MAX_NEW
    else:
        model, tok = _model("bf16" if new else "fp32", 8)
        profile = "blobs" if new else "paper"
        max_new = 12
    model = model.merge_and_unload().eval()
    dec = LeanLlama(model) if name == "new" else None
    rows = real_rows(n, seed0=10_000)
    texts = [ft.prompt_text(tok, r["obs"], "actions", profile) for r in rows]
    eos = [t for t in {tok.eos_token_id, tok.pad_token_id} if t is not None]
    tokens: list[int] = []

    def hf_generate(batch: list[str]) -> list[str]:
        tok.padding_side = "left"
        enc = tok(batch, return_tensors="pt", padding=True, add_special_tokens=False)
        with torch.inference_mode():
            g = model.generate(**enc, do_sample=False, max_new_tokens=max_new, pad_token_id=tok.pad_token_id,
                               eos_token_id=eos, temperature=None, top_p=None, top_k=None)
        return [tok.decode(x, skip_special_tokens=True) for x in g[:, enc["input_ids"].shape[1]:]]

    def lean_texts(batch: list[str]) -> list[str]:
        enc = tok(batch, add_special_tokens=False)["input_ids"]
        drafts = [DSLDraft(tok, t) for t in batch]  # as HFPolicy does
        ids = dec.greedy_ids(enc, max_new_tokens=max_new, eos_ids=eos, pad_id=tok.pad_token_id, drafts=drafts)
        return [tok.decode(x, skip_special_tokens=True).strip() for x in ids]

    def run(batch: list[str]) -> list[str]:
        if dec is not None:
            return lean_texts(batch)
        return greedy_texts(model, tok, batch, max_new_tokens=max_new, batch_size=len(batch)) if new else hf_generate(batch)

    run(texts[:1])  # warm-up
    single, answers = [], []
    for t in texts[:8]:
        s = time.perf_counter()
        answers += run([t])
        single.append(time.perf_counter() - s)
        tokens.append(len(tok(answers[-1].strip(), add_special_tokens=False)["input_ids"]) + 1)  # + end-of-turn
    bs = min(16, n)
    s = time.perf_counter()
    for k in range(0, n, bs):
        run(texts[k:k + bs])
    batched = n / (time.perf_counter() - s)
    return {"name": name, "decision_s": statistics.median(single), "single_per_s": 1 / statistics.median(single),
            "batched_per_s": batched, "batch": bs, "answers": [a.strip() for a in answers],
            "answer_tokens": statistics.median(tokens), "adapter": adapter, "profile": profile}


def _subprocess(kind: str, name: str, steps: int, adapter: str | None = None) -> dict:
    extra = ["--adapter", adapter] if adapter else ["--no-adapter"]
    out = subprocess.run([sys.executable, __file__, "--one", kind, name, "--steps", str(steps)] + extra,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3, help="timed training steps per configuration (after one warm-up)")
    ap.add_argument("--quick", action="store_true", help=f"training configurations {', '.join(QUICK)} only")
    ap.add_argument("--inference-only", action="store_true", help="skip the training configurations")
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
        res = train_one(name, a.steps) if kind == "train" else infer_one(name, 32, a.adapter)
        print(json.dumps(res))
        return
    import torch

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, smollm2-135m, real stage-0 prompts")
    names = () if a.inference_only else QUICK if a.quick else tuple(TRAIN_CONFIGS)
    train = [_subprocess("train", n, a.steps) for n in names]
    if train:
        base = train[0]["examples_per_s"]
        print("\n| training config | examples/s | x baseline | s/step | batch | tokens/example | peak RSS GB |")
        print("|---|---|---|---|---|---|---|")
        for r in train:
            print(f"| {r['name']} | {r['examples_per_s']:.3f} | {r['examples_per_s'] / base:.2f}x | {r['step_s']:.2f} | "
                  f"{r['batch']} | {r['tokens_per_example']:.0f} | {r['peak_rss_gb']:.1f} |")
    inf = [_subprocess("infer", n, a.steps, a.adapter) for n in ("baseline", "+decoder", "new")]
    b0 = inf[0]
    what = (f"adapter {a.adapter}, {b0['profile']} profile on every row, answers end at end-of-turn"
            if a.adapter else "fresh LoRA, 12 decode steps per answer")
    print(f"\ninference: {what}")
    print("| inference | one decision (s) | x baseline | batched decisions/s | batched / single | answer tokens |")
    print("|---|---|---|---|---|---|")
    for r in inf:
        print(f"| {r['name']} | {r['decision_s']:.3f} | {b0['decision_s'] / r['decision_s']:.2f}x faster | "
              f"{r['batched_per_s']:.2f} (batch {r['batch']}) | {r['batched_per_s'] / r['single_per_s']:.2f}x | "
              f"{r['answer_tokens']:.0f} |")
    same = sum(x == y for x, y in zip(inf[1]["answers"], inf[2]["answers"]))
    print(f"\nnew and +decoder gave the same answer on {same} of {len(inf[2]['answers'])} prompts")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"train": train, "inference": inf}, f, indent=2)


if __name__ == "__main__":
    main()
