"""DPO with TRL's DPOTrainer against the fast engine's own DPO step, on the same pairs, on THIS CPU.

    python benchmarks/bench_trl.py [--steps 4] [--json out.json]

Both train smollm2-135m with a fresh LoRA (r=16, all linear layers) on the same 8 x (steps + 1) pairs:
real teacher states of the "slots-facts" prompt profile, each with the teacher's action as chosen and the first
bad alternative the simulator finds (`consequences.Judge.proposals`) as rejected; batch 8, the
capability's dtype (bf16 only with bf16 units). Each runs in its own process (its peak RSS is its own);
examples/s over all steps but the first (warm-up); the reference log-probs are computed before the timed
steps in both (TRL: `precompute_ref_log_probs`; fast: `fast.reference_logps`). The ratio is TRL's
against the fast engine, measured in the same run. TRL is not a dependency of asciivla: without it
installed (`pip install trl`), its row says so.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _pairs(n: int):
    from bench_train import _rejected, real_rows

    rows = [dict(r, rejected=_rejected(r)) for r in real_rows(n * 2)]
    return [r for r in rows if r["rejected"]][:n]


def fast_dpo(steps: int) -> dict:
    from types import SimpleNamespace

    import torch
    from bench_train import _dtype, _model

    from asciivla.inference import hardware
    from asciivla.training import fast as ft

    hardware.keep_freed_memory()
    model, tok = _model("auto", 16)
    rows = _pairs(8 * (steps + 1))
    ex = ft.encode_rows(tok, rows, "actions", "slots-facts", pairs=True)
    dt = _dtype("auto")
    autocast = dt if dt != torch.float32 else None
    model.eval()
    ref = ft.reference_logps(model, ex, tok.pad_token_id, autocast, "cpu")
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=1e-5)
    cfg = SimpleNamespace(objective="dpo", ul_weight=1.0, dpo_beta=0.1, sft_weight=1.0)
    times = []
    for k in range(0, len(ex), 8):
        b = list(range(k, min(k + 8, len(ex))))
        t = time.perf_counter()
        loss, _ = ft.objective_loss(model, [ex[i] for i in b], tok.pad_token_id, autocast, "cpu", cfg, [ref.get(i) for i in b])
        loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        if k:
            times.append(time.perf_counter() - t)
    return {"name": "fast engine, --objective dpo", "examples_per_s": 8 * len(times) / sum(times),
            "dtype": str(dt).replace("torch.", ""),
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def trl_dpo(steps: int) -> dict:
    try:
        import trl
    except ImportError:
        return {"name": "TRL DPOTrainer", "missing": "trl is not installed (pip install trl)"}
    import torch
    from bench_train import _dtype, _model
    from datasets import Dataset
    from transformers import TrainerCallback

    from asciivla.inference import hardware
    from asciivla.training import fast as ft

    hardware.keep_freed_memory()
    model, tok = _model("auto", 16)
    rows = _pairs(8 * (steps + 1))
    data = Dataset.from_list([{"prompt": ft.prompt_text(tok, r["obs"], "actions", "slots-facts"), "chosen": r["action"],
                               "rejected": r["rejected"]} for r in rows])
    dt = _dtype("auto")
    times: list[float] = []

    class Clock(TrainerCallback):
        def on_step_begin(self, args, state, control, **kw):
            self.t = time.perf_counter()

        def on_step_end(self, args, state, control, **kw):
            times.append(time.perf_counter() - self.t)

    cfg = trl.DPOConfig(output_dir="/tmp/asciivla-bench-trl", per_device_train_batch_size=8, max_steps=steps + 1,
                        learning_rate=1e-5, beta=0.1, precompute_ref_log_probs=True, bf16=dt == torch.bfloat16,
                        use_cpu=True, report_to="none", save_strategy="no", logging_steps=1, max_length=4096,
                        dataloader_num_workers=0, disable_tqdm=True)
    trainer = trl.DPOTrainer(model=model, args=cfg, train_dataset=data, processing_class=tok, callbacks=[Clock()])
    trainer.train()
    timed = times[1:]
    return {"name": f"TRL {trl.__version__} DPOTrainer (precomputed reference)",
            "examples_per_s": 8 * len(timed) / sum(timed), "dtype": str(dt).replace("torch.", ""),
            "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4, help="timed steps of 8 pairs each (after one warm-up step)")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(fast_dpo(a.steps) if a.one == "fast" else trl_dpo(a.steps)))
        return
    from asciivla.inference import hardware

    print(f"capability: {hardware.capability().line()}")
    res = []
    for kind in ("fast", "trl"):
        out = subprocess.run([sys.executable, __file__, "--one", kind, "--steps", str(a.steps)], capture_output=True,
                             text=True)
        if out.returncode:
            res.append({"name": kind, "missing": out.stderr.strip().splitlines()[-1]})
        else:
            res.append(json.loads(out.stdout.strip().splitlines()[-1]))
    base = res[0].get("examples_per_s")
    print("\n| DPO step | dtype | pairs/s | x fast engine | peak RSS GB |\n|---|---|---|---|---|")
    for r in res:
        if "missing" in r:
            print(f"| {r['name']} | - | - | - | - |  ({r['missing']})")
        else:
            print(f"| {r['name']} | {r['dtype']} | {r['examples_per_s']:.3f} | {r['examples_per_s'] / base:.2f}x | "
                  f"{r['peak_rss_gb']:.1f} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
