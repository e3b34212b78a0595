"""The matrix products of one SmolLM2-135M layer on this CPU, by the number of tokens they run over.

    python benchmarks/bench_kernels.py [--tokens 1,4,16,64,256,800] [--emulate-avx2]

Why it matters: a decision of the CPU controller is one prefill (the prompt tokens the prefix cache
does not hold, tens per step) and a few decode passes (a token and its drafted guess). A product over
few tokens reads every weight for little arithmetic (memory-bound), one over many is bound by the
CPU's multiply-add rate. Batching rows gains what the few-token products waste, and nothing where a
single row's prefill is already compute-bound. So GFLOP/s by token count says how much a batch can
win on this CPU: if the rate at a single step's prefill size is near the rate at a batch's, batched
decisions/s cannot pass one decision's rate by much more than 1 / (prefill share of a decision).

Rows: the layer's four products (q|k|v 960x576, o 576x576, gate|up 3072x576, down 576x1536, fp32
activations) through `F.linear` (the baseline, fp32 weights), MKL-packed fp32 weights (the lean
decoder's fp32 path) and fbgemm's fp16-weight GEMM (`quantized.linear_dynamic_fp16`, the lean decoder's
pick where the dtype is fp32 on x86), `F.linear` in bf16 where the capability picks bf16 (bf16 weights
and activations: the lean decoder's products there), plus MKL's 2048^3 sgemm as the CPU's reachable fp32 rate.
`--emulate-avx2` runs the same in a subprocess with torch's, oneDNN's, MKL's and fbgemm's kernels capped
at AVX2 (an AVX2-only CPU's instructions on this one, not its caches or clocks).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_train import AVX2_ENV  # noqa: E402 - the one list of kernel caps the benches emulate AVX2 with
LAYER = [(960, 576), (576, 576), (3072, 576), (576, 1536)]  # (out, in) of q|k|v, o, gate|up, down


def _rate(f, flop: float, seconds: float = 0.5) -> float:
    """GFLOP/s of f (one call = flop), repeated for about `seconds` after a warm-up call."""
    f()
    n, t0 = 0, time.perf_counter()
    while True:
        f()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return flop * n / dt / 1e9


def measure(tokens: list[int]) -> dict:
    import torch
    import torch.nn.functional as F

    torch.manual_seed(0)
    n = 2048
    a, b = torch.randn(n, n), torch.randn(n, n)
    peak = _rate(lambda: a @ b, 2 * n ** 3, 1.0)
    weights = [torch.randn(o, i) / i ** 0.5 for o, i in LAYER]
    fp16 = ("fbgemm" in torch.backends.quantized.supported_engines)
    half = [torch.ops.quantized.linear_prepack_fp16(w, None) for w in weights] if fp16 else None
    mkl = torch.backends.mkl.is_available()
    from asciivla.inference import hardware

    cap = hardware.capability()
    bf16 = cap.dtype == "bf16"  # the lean decoder's products where the capability picks bf16
    wb = [w.bfloat16() for w in weights] if bf16 else None
    rows = []
    for m in tokens:
        x = {i: torch.randn(m, i) for i in {i for _, i in LAYER}}
        flop = sum(2 * m * o * i for o, i in LAYER)
        row = {"tokens": m, "linear": _rate(lambda: [F.linear(x[w.shape[1]], w) for w in weights], flop)}
        if mkl:
            packed = [torch.ops.mkl._mkl_reorder_linear_weight(w, m) for w in weights]
            row["mkl_packed"] = _rate(lambda: [torch.ops.mkl._mkl_linear(x[w.shape[1]], p, w, None, m)
                                               for w, p in zip(weights, packed)], flop)
        if bf16:
            xb = {i: v.bfloat16() for i, v in x.items()}
            row["bf16"] = _rate(lambda: [F.linear(xb[w.shape[1]], w) for w in wb], flop)
        if fp16:
            row["fp16_weights"] = _rate(lambda: [torch.ops.quantized.linear_dynamic_fp16(x[w.shape[1]], h)
                                                 for w, h in zip(weights, half)], flop)
        rows.append(row)
    return {"capability": cap.line(), "threads": torch.get_num_threads(),
            "sgemm_2048": peak, "rows": rows}


def table(res: dict, title: str) -> None:
    print(f"\n{title}: {res['capability']}, {res['threads']} threads; MKL sgemm 2048^3: {res['sgemm_2048']:.1f} GFLOP/s")
    cols = [c for c in ("linear", "mkl_packed", "fp16_weights", "bf16") if c in res["rows"][0]]
    names = {"linear": "F.linear fp32 (baseline)", "mkl_packed": "MKL-packed fp32", "fp16_weights": "fbgemm fp16 weights",
             "bf16": "F.linear bf16"}
    print("| tokens | " + " | ".join(f"{names[c]} GFLOP/s" for c in cols) + " | best / baseline | best / best at most tokens |")
    print("|---|" + "---|" * (len(cols) + 2))
    top = max(res["rows"][-1][c] for c in cols)
    for r in res["rows"]:
        best = max(r[c] for c in cols)
        print(f"| {r['tokens']} | " + " | ".join(f"{r[c]:.1f}" for c in cols)
              + f" | {best / r['linear']:.2f}x | {best / top:.2f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tokens", default="1,4,16,64,256,800", help="comma-separated token counts (rows of the products)")
    ap.add_argument("--emulate-avx2", action="store_true", help="also measure with the kernels capped at AVX2")
    ap.add_argument("--json-out", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    try:
        tokens = [int(t) for t in a.tokens.split(",")]
        if not tokens or min(tokens) < 1:
            raise ValueError
    except ValueError:
        print(f"bench_kernels: --tokens wants positive integers separated by commas, got {a.tokens!r}", file=sys.stderr)
        sys.exit(2)
    if a.json_out:
        import json

        print(json.dumps(measure(tokens)))
        return
    table(measure(tokens), "this CPU")
    if a.emulate_avx2:
        import json

        out = subprocess.run([sys.executable, __file__, "--tokens", a.tokens, "--json-out"], env={**os.environ, **AVX2_ENV},
                             capture_output=True, text=True, check=True).stdout
        table(json.loads(out.strip().splitlines()[-1]), "AVX2 path emulated (" + " ".join(f"{k}={v}" for k, v in AVX2_ENV.items()) + ")")


if __name__ == "__main__":
    main()
