"""int8 for the CPU controller where there are no bf16 units: SmoothQuant-style smoothing + fbgemm.

    python benchmarks/bench_int8.py [--prompts 200] [--alpha 0.5]

A measurement, not yet a product path (`asciivla.inference.hardware.capability()` still picks fp32 there).
fbgemm's dynamic-quantized linear quantizes activations per tensor (7-bit without VNNI), which lost
the fp32 answer on 3 of 64 prompts when applied to the shipped controller as it is. Smoothing first
moves each input channel's range into the weights, exactly in fp32, before quantizing:

- inputs of q|k|v and gate|up: divide the RMSNorm weight by s, multiply the matrix's columns by s;
- input of o: divide the v rows by s (one scale per v channel, shared by the query heads of a group);
- input of down: divide the up rows by s (silu(gate) * up is linear in up);

with s_j = max|x_j|^alpha / max|W_:,j|^(1 - alpha) from fp32 prefills of 24 calibration prompts
(val-split teacher states of other episodes). Then every layer matrix is int8 per output channel and
the decoder is `asciivla.inference.lean` with its drafted tokens (no prefix cache, so the figure is prefill
plus decode). The bench prints the capability line, the agreement of the smoothed fp32 weights (the
folding is exact: all answers must agree) and of int8 with the fp32 greedy answers on held-out val
prompts, and one decision's median time for fp32 lean and int8 in the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def smoothed_layers(dec, calib_ids: list[list[int]], eos: list[int], pad: int, alpha: float):
    """(ln1, qkv, o, ln2, gate|up, down) per layer with the smoothing folded in (fp32 tensors)."""
    import torch

    amax = [[None] * 4 for _ in dec.layers]
    calls = {"i": 0}
    plain = dec._lin

    def record(x, w):  # _forward calls q|k|v, o, gate|up, down in this order, layer by layer
        li, slot = divmod(calls["i"], 4)
        calls["i"] += 1
        m = x.detach().abs().reshape(-1, x.shape[-1]).amax(0)
        amax[li][slot] = m if amax[li][slot] is None else torch.maximum(amax[li][slot], m)
        return plain(x, w)

    dec._lin = record
    for ids in calib_ids:
        calls["i"] = 0
        dec.greedy_ids([ids], max_new_tokens=1, eos_ids=eos, pad_id=pad)  # the prefill only
    del dec._lin
    nh, nkv, hd, inter = dec.n_heads, dec.n_kv, dec.head_dim, dec.inter
    group = nh // nkv

    def scale(ax, w):
        return (ax.clamp_min(1e-5) ** alpha / w.abs().amax(0).clamp_min(1e-5) ** (1 - alpha)).clamp_min(1e-5)

    out = []
    for li, (ln1, wqkv, wo, ln2, wgu, wd) in enumerate(dec.layers):
        qkv, o, gu, d = wqkv[0].clone(), wo[0].clone(), wgu[0].clone(), wd[0].clone()
        s1 = scale(amax[li][0], qkv)
        so = scale(amax[li][1], o).view(nkv, group, hd).amax(1)  # per v channel
        v = slice((nh + nkv) * hd, (nh + 2 * nkv) * hd)
        qkv = qkv * s1
        qkv[v] = qkv[v] / so.reshape(-1, 1)
        o = o * so[:, None, :].expand(nkv, group, hd).reshape(-1)
        s2 = scale(amax[li][2], gu)
        gu = gu * s2
        sd = scale(amax[li][3], d)
        gu[inter:] = gu[inter:] / sd[:, None]
        out.append((ln1 / s1, qkv, o, ln2 / s2, gu, d * sd))
    return out


def _pack_int8(w):
    import torch

    sc = (w.abs().amax(1).clamp_min(1e-12) / 127).double()
    q = torch.quantize_per_channel(w, sc, torch.zeros(w.shape[0], dtype=torch.long), 0, torch.qint8)
    return (w, torch.ops.quantized.linear_prepack(q, None))


def main() -> None:
    import bench_train as bt
    import torch

    from asciivla.inference import hardware
    from asciivla.inference.drafts import DSLDraft
    from asciivla.inference.lean import LeanLlama

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prompts", type=int, default=200, help="held-out val prompts compared with fp32 greedy")
    ap.add_argument("--alpha", type=float, default=0.5, help="smoothing strength (0: none, 1: all into the weights)")
    a = ap.parse_args()
    print(f"capability: {hardware.capability().line()}")
    hardware.keep_freed_memory()
    model, tok = bt._adapter_model("fp32", bt.SHIPPED)
    model = model.merge_and_unload().eval()
    texts, _ = bt._texts(tok, a.prompts, bt.SHIPPED, True, seed0=50_000)
    calib, _ = bt._texts(tok, 24, bt.SHIPPED, True, seed0=90_000)
    enc = [tok(t, add_special_tokens=False)["input_ids"] for t in texts]
    eos = [t for t in {tok.eos_token_id, tok.pad_token_id} if t is not None]
    pad = tok.pad_token_id

    def answers(dec):
        out = []
        for k in range(0, len(enc), 16):
            out += dec.greedy_ids(enc[k:k + 16], max_new_tokens=bt.MAX_NEW, eos_ids=eos, pad_id=pad,
                                  drafts=[DSLDraft(tok, t) for t in texts[k:k + 16]])
        return out

    def one_decision(dec):
        ts = []
        for e, t in zip(enc[:8], texts[:8]):
            s = time.perf_counter()
            dec.greedy_ids([e], max_new_tokens=bt.MAX_NEW, eos_ids=eos, pad_id=pad, drafts=[DSLDraft(tok, t)])
            ts.append(time.perf_counter() - s)
        return statistics.median(ts)

    fp32 = LeanLlama(model, prefix_cache_mb=0)
    ref = answers(fp32)
    t_fp32 = one_decision(fp32)
    layers = smoothed_layers(LeanLlama(model, prefix_cache_mb=0, packed=False),
                             [tok(t, add_special_tokens=False)["input_ids"] for t in calib], eos, pad, a.alpha)
    folded = LeanLlama(model, prefix_cache_mb=0, packed=False)
    folded.layers = [(l1, (q, None), (o, None), l2, (g, None), (d, None)) for l1, q, o, l2, g, d in layers]
    same_fold = sum(x == y for x, y in zip(ref, answers(folded)))
    q8 = LeanLlama(model, prefix_cache_mb=0, packed=False)
    q8.layers = [(l1, _pack_int8(q), _pack_int8(o), l2, _pack_int8(g), _pack_int8(d)) for l1, q, o, l2, g, d in layers]
    q8._lin = lambda x, w: torch.ops.quantized.linear_dynamic(x, w[1], True)  # 7-bit activations, as fbgemm needs without VNNI
    got = answers(q8)
    same = sum(x == y for x, y in zip(ref, got))
    t_q8 = one_decision(q8)
    n = len(ref)
    print(f"smoothed fp32 weights: the fp32 answer on {same_fold}/{n} prompts (the folding is exact)")
    print(f"int8 (alpha {a.alpha}): the fp32 answer on {same}/{n} = {100 * same / n:.1f} %; differing: "
          f"{[(tok.decode(x), tok.decode(y)) for x, y in zip(ref, got) if x != y][:8]}")
    print("| decoder (no prefix cache) | one decision (s) | x fp32 lean |")
    print("|---|---|---|")
    print(f"| fp32 lean + drafts | {t_fp32:.3f} | 1.00x |")
    print(f"| int8 (smoothed) lean + drafts | {t_q8:.3f} | {t_fp32 / t_q8:.2f}x |")


if __name__ == "__main__":
    main()
