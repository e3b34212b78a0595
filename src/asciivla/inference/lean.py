"""A lean greedy decoder for Llama-family text models on the CPU (the shipped SmolLM2 controller).

`greedy.greedy_ids` runs the Hugging Face modules: about 40 small ops per layer and a cache object
per step, so one 135M decision spends most of its time in Python and op dispatch, not in matrix
products. `LeanLlama` keeps the same (LoRA-merged) weights as a few fused matrices per layer (q|k|v
and gate|up in one product each), a preallocated KV cache, and a forward written out in ~15 ops per
layer. Same arithmetic as the HF Llama (RMSNorm in fp32, rotary tables in fp32 cast to the model
dtype, SDPA attention), so it returns the same greedy tokens up to floating-point ties; the test
suite and `benchmarks/bench_train.py` check that agreement.

Batches: one packed prefill (every row's prompt tokens one after another, no padding: the matrix
products run once over all of them, attention per row), then decode passes packed the same way: each
pass feeds only the rows still running, each with its last token and its drafted guess, no pads.

Three levers for CPUs, all chosen by `hardware.capability()`:
- a prefix cache: the keys and values of recent prompts are kept (`prefix_cache_mb`), and a prompt
  that starts with the tokens of one of them (the steps of an episode share the chat template, the
  instruction and the earlier actions) prefills only the rest. The kept keys are those the full
  prefill computes (causal attention: a token's key depends on the tokens before it only), so the
  answer is the same up to floating-point rounding of the shorter matrix products;
- `packed=True` (fp32 on an MKL build of torch): the layers' matrices prepacked for MKL's GEMM
  (`torch.ops.mkl._mkl_linear`, what torch.compile's CPU backend uses). A drafted decode pass feeds
  2-12 rows of tokens, where the plain fp32 GEMM is 1.5-3x slower than with packed weights; for a
  prefill it is the same speed and the same numbers. Small-M products round differently from
  `F.linear` (~1e-4), so answers agree with the Hugging Face modules up to near-ties. With drafts
(`asciivla.inference.drafts`) a pass feeds each row's last token and its drafted ones and keeps the drafted tokens that equal its own
greedy choice (a decode pass on a 2-core CPU reads every weight from memory, so it costs about the
same for 1 token as for 30); without them it feeds one token per row;
- `fp16_rows` (fp32 models on x86, where there are no bf16 units): fp16 copies of the matrices and the
  LM head multiplied by fbgemm's fp16 GEMM, fp32 activations and sums. A decode pass reads half the
  bytes, and MKL's fp32 GEMM for a few rows was slow besides: with the AVX2 path emulated on a Zen 4
  EPYC one pass's products took 16 ms against 72 (packed fp32), the LM head 2.5 against 19, a decision
  0.36 s against 0.59. The weights are rounded to 11 significant bits, so answers follow fp32 up to
  near-ties (300 of 300 val answers equal, docs/training.md, "fp16 weight copies for the fp32 path").
"""

from __future__ import annotations

import time
from typing import Sequence

from .hardware import FP16_ALL  # noqa: F401  (`LeanLlama(fp16_rows=FP16_ALL)`: every product on the fp16 copies)


def supports(model) -> bool:
    """Whether `LeanLlama` can run this model: a plain (merged) Llama-architecture causal LM."""
    cfg = getattr(model, "config", None)
    rope = getattr(cfg, "rope_parameters", None) or {}
    return (getattr(cfg, "model_type", None) == "llama" and not getattr(cfg, "attention_bias", True)
            and not getattr(cfg, "mlp_bias", True) and getattr(cfg, "hidden_act", None) == "silu"
            and rope.get("rope_type", "default") == "default" and hasattr(model, "lm_head")
            and not hasattr(model, "peft_config"))


class _PrefixCache:
    """Keys and values of recently prefilled prompts, least recently used evicted past `budget` bytes."""

    def __init__(self, budget: int):
        from collections import OrderedDict

        self.budget, self.used = budget, 0
        self.entries: "OrderedDict[bytes, object]" = OrderedDict()  # token bytes -> (L, 2, nkv, n, hd)

    @staticmethod
    def key(ids) -> bytes:
        import array

        return array.array("i", ids).tobytes()

    def longest(self, ids: list[int]):
        """(number of leading tokens of `ids` held, the entry holding them) for the best entry."""
        import os

        want, best, hit = self.key(ids), 0, None
        for k in reversed(self.entries):  # newest first: an episode's previous step is usually the best
            n = len(os.path.commonprefix([want, k])) // 4
            if n > best:
                best, hit = n, k
        if hit is not None:
            self.entries.move_to_end(hit)
            return best, self.entries[hit]
        return 0, None

    def add(self, ids: list[int], kv) -> None:
        k = self.key(ids)
        size = kv.numel() * kv.element_size()
        if size > self.budget:
            return
        if k in self.entries:
            self.used -= self.entries.pop(k).numel() * kv.element_size()
        self.entries[k] = kv
        self.used += size
        while self.used > self.budget:
            old = self.entries.popitem(last=False)[1]
            self.used -= old.numel() * old.element_size()


class LeanLlama:
    """The weights of a merged `LlamaForCausalLM`, and a greedy decoder over them.

    Args:
        model: a plain (merged) Llama-architecture causal LM (`supports`).
        packed: MKL-prepacked fp32 matrices (default: when the model is fp32 and torch has MKL).
        prefix_cache_mb: memory for the keys and values of recent prompts (0: no prefix reuse).
        fp16_rows: products over at most this many tokens multiply by fp16 copies of the layer matrices
            and the LM head (fbgemm's fp16 GEMM: activations and accumulation stay fp32, half the bytes
            read; `FP16_ALL`: every product, 0: none; needs torch's fbgemm, x86). A bf16 model's weights
            are exact in fp16, so only the accumulation changes; an fp32 model's weights are rounded to
            11 significant bits, so answers follow fp32 up to near-ties (`hardware.capability` picks it).
    """

    def __init__(self, model, *, packed: bool | None = None, prefix_cache_mb: float = 512, fp16_rows: int = 0):
        import torch

        if not supports(model):
            raise ValueError("LeanLlama runs plain (merged) Llama models with default rotary embeddings")
        cfg = model.config
        body = model.model
        self.dtype = body.embed_tokens.weight.dtype
        self.n_heads, self.n_kv = cfg.num_attention_heads, cfg.num_key_value_heads
        self.head_dim = getattr(cfg, "head_dim", None) or cfg.hidden_size // cfg.num_attention_heads
        self.eps = float(cfg.rms_norm_eps)
        theta = float(cfg.rope_parameters["rope_theta"])
        self.inv_freq = 1.0 / (theta ** (torch.arange(0, self.head_dim, 2, dtype=torch.int64).float() / self.head_dim))
        self.embed = body.embed_tokens.weight
        self.norm = body.norm.weight
        self.head = model.lm_head.weight
        if packed is None:  # not beside fp16 copies that take every product: they would never be read
            packed = self.dtype == torch.float32 and torch.backends.mkl.is_available() and fp16_rows < FP16_ALL
        if packed and (self.dtype != torch.float32 or not torch.backends.mkl.is_available()):
            raise ValueError("MKL-packed weights need an fp32 model and a torch built with MKL")
        self.packed, self.int8 = packed, False
        if fp16_rows and "fbgemm" not in torch.backends.quantized.supported_engines:
            raise ValueError("fp16 weights need torch's fbgemm (an x86 build of torch)")
        self.fp16_rows = fp16_rows
        half = (lambda w: torch.ops.quantized.linear_prepack_fp16(w.float(), None)) if fp16_rows else (lambda w: None)

        # (weight, MKL-packed copy or None, fbgemm fp16 copy or None): _lin takes all three
        def pack(w):
            return w, (torch.ops.mkl._mkl_reorder_linear_weight(w, 1) if packed else None), half(w)
        self.layers = []
        for layer in body.layers:
            a, m = layer.self_attn, layer.mlp
            self.layers.append((
                layer.input_layernorm.weight,
                pack(torch.cat([a.q_proj.weight, a.k_proj.weight, a.v_proj.weight]).contiguous()),
                pack(a.o_proj.weight),
                layer.post_attention_layernorm.weight,
                pack(torch.cat([m.gate_proj.weight, m.up_proj.weight]).contiguous()),
                pack(m.down_proj.weight),
            ))
        self.head_fp16 = half(self.head)
        self.inter = cfg.intermediate_size
        self.prefix = _PrefixCache(int(prefix_cache_mb * 2**20)) if prefix_cache_mb > 0 else None
        self.prefilled = [0, 0]  # prompt tokens seen, prompt tokens run through the layers (prefix reuse)
        self.seconds = [0.0, 0.0]  # wall time in prefills, wall time in greedy_ids (how prefill-bound decoding is)

    def _lin(self, x, w):
        """x @ W.T for a layer matrix kept as (weight, MKL-packed copy or None, fp16 copy or None), or
        (None, int8-packed, None)."""
        import torch
        import torch.nn.functional as F

        weight, packed, half = w
        if half is not None and x.shape[0] * x.shape[1] <= self.fp16_rows:
            y = torch.ops.quantized.linear_dynamic_fp16(x.float(), half)
            return y if x.dtype == torch.float32 else y.to(x.dtype)
        if packed is None:
            return F.linear(x, weight)
        if weight is None:  # fbgemm int8, activations quantized per tensor on the fly (7-bit: no VNNI needed)
            return torch.ops.quantized.linear_dynamic(x, packed, True)
        return torch.ops.mkl._mkl_linear(x, packed, weight, None, x.shape[0] * x.shape[1])

    def _logits(self, h):
        """fp32 logits of hidden states h (B, T, d): the LM head (its fp16 copy for few tokens)."""
        import torch
        import torch.nn.functional as F

        if self.head_fp16 is not None and h.shape[0] * h.shape[1] <= self.fp16_rows:
            return torch.ops.quantized.linear_dynamic_fp16(h.float(), self.head_fp16)
        return F.linear(h, self.head).float()

    # -- int8 ----------------------------------------------------------------------------------------

    def activation_ranges(self, prompts_ids: Sequence[Sequence[int]]) -> list:
        """Per layer, the largest |x| of each input channel of its four matrices (q|k|v, o, gate|up,
        down) over the prefills of `prompts_ids`: the calibration `quantize_int8` reads. Needs the
        float weights (call it before quantizing)."""
        import torch

        if self.int8:
            raise ValueError("activation ranges are measured on the float weights, before quantize_int8")
        ranges = [[None] * 4 for _ in self.layers]
        calls = [0]
        plain = self._lin

        def record(x, w):  # _forward calls q|k|v, o, gate|up, down in this order, layer by layer
            li, k = divmod(calls[0], 4)
            calls[0] += 1
            m = x.detach().abs().reshape(-1, x.shape[-1]).amax(0).float()
            ranges[li][k] = m if ranges[li][k] is None else torch.maximum(ranges[li][k], m)
            return plain(x, w)

        held, self.prefix = self.prefix, None
        self._lin = record
        try:
            with torch.inference_mode():
                for ids in prompts_ids:
                    calls[0] = 0
                    self._hidden(list(ids))
        finally:
            del self._lin
            self.prefix = held
        return ranges

    def smoothed(self, ranges, alpha: float = 0.5) -> list:
        """The layers with SmoothQuant-style smoothing folded in, still float (exact up to rounding):
        each input channel j of a matrix gets s_j = max|x_j|^alpha / max|W_:,j|^(1-alpha) (`ranges`
        from `activation_ranges`); W's column j is multiplied by s_j and the input divided by it where
        that is exact: in the RMSNorm weights before q|k|v and gate|up, in the v rows before o (one scale
        per v channel, shared by the query heads of its group) and in the up rows before down (the MLP
        is linear in up). Per-tensor activation quantization then keeps a few large channels from
        taking its range."""
        nh, nkv, hd, inter = self.n_heads, self.n_kv, self.head_dim, self.inter
        group = nh // nkv

        def scale(ax, w):
            return (ax.clamp_min(1e-5) ** alpha / w.abs().amax(0).float().clamp_min(1e-5) ** (1 - alpha)).clamp_min(1e-5)

        out = []
        for (ln1, wqkv, wo, ln2, wgu, wd), (a_qkv, a_o, a_gu, a_d) in zip(self.layers, ranges):
            qkv, o, gu, d = wqkv[0].float(), wo[0].float(), wgu[0].float(), wd[0].float()
            s1 = scale(a_qkv, qkv)
            so = scale(a_o, o).view(nkv, group, hd).amax(1)  # one scale per v channel
            v = slice((nh + nkv) * hd, (nh + 2 * nkv) * hd)
            qkv = qkv * s1
            qkv[v] = qkv[v] / so.reshape(-1, 1)
            o = o * so[:, None, :].expand(nkv, group, hd).reshape(-1)
            s2 = scale(a_gu, gu)
            gu = gu * s2
            sd = scale(a_d, d)
            gu[inter:] = gu[inter:] / sd[:, None]
            out.append(((ln1.float() / s1).to(self.dtype), qkv, o, (ln2.float() / s2).to(self.dtype), gu, d * sd))
        return out

    def quantize_int8(self, ranges, alpha: float = 0.5) -> None:
        """Smooth (`smoothed`), then quantize every layer matrix to int8 per output channel for
        fbgemm's dynamic linear, in place. fbgemm quantizes a product's activations per tensor, so a
        row's numbers depend a little on the rows batched with it (compare answers to fp32 up to
        near-ties, never exactly across batch make-up). The embedding, final norm and LM head stay float."""
        import warnings

        import torch

        if self.int8:
            raise ValueError("already int8")

        def pack(w):
            w = w.float().contiguous()
            sc = (w.abs().amax(1).clamp_min(1e-12) / 127).double()
            with warnings.catch_warnings():  # torch 2.13 marks quantized tensors deprecated; fbgemm's ops still take them
                warnings.filterwarnings("ignore", message=".*quantized tensor creation functions.*")
                q = torch.quantize_per_channel(w, sc, torch.zeros(w.shape[0], dtype=torch.long), 0, torch.qint8)
            return (None, torch.ops.quantized.linear_prepack(q, None), None)

        self.layers = [(ln1, pack(q), pack(o), ln2, pack(gu), pack(d))
                       for ln1, q, o, ln2, gu, d in self.smoothed(ranges, alpha)]
        self.int8, self.packed = True, False
        if self.prefix is not None:
            self.prefix = _PrefixCache(self.prefix.budget)  # keys of the float weights are not this model's

    def _empty_cache(self, b: int, slots: int):
        import torch

        shape = (b, self.n_kv, slots, self.head_dim)
        # empty: a segment attends to its own row's slots [0, first + n) only, all of them written before
        return [(torch.empty(shape, dtype=self.dtype), torch.empty(shape, dtype=self.dtype)) for _ in self.layers]

    # -- pieces ------------------------------------------------------------------------------------

    def _rms(self, x, w):
        import torch

        h = x.float()
        h = h * torch.rsqrt(h.pow(2).mean(-1, keepdim=True) + self.eps)
        return w * h.to(x.dtype)

    def _rope(self, pos):
        """cos, sin of shape (B, 1, T, head_dim) for integer positions (B, T)."""
        import torch

        f = pos[..., None].float() * self.inv_freq
        emb = torch.cat([f, f], dim=-1)
        return emb.cos().to(self.dtype)[:, None], emb.sin().to(self.dtype)[:, None]

    @staticmethod
    def _rotate(x, cos, sin):
        import torch

        h = x.shape[-1] // 2
        return x * cos + torch.cat([-x[..., h:], x[..., :h]], dim=-1) * sin

    def _forward(self, ids, pos, cache, packed):
        """Hidden states after the final norm for tokens `ids` (1, T) at positions `pos` (1, T), fed
        packed: `packed` (rows (T,), slots (T,), segments) says that token j goes to cache row rows[j]
        at slot slots[j], and each segment (row, offset in T, length, first slot) attends to its own
        row's slots before `first` and causally to its own tokens. Several rows' tokens run one after
        another without padding (a prefill's new prompt tokens, or a decode pass's last token and
        drafted guesses of each running row): every matrix product runs once over all T tokens,
        attention runs per segment."""
        import torch.nn.functional as F

        b, t = ids.shape
        nh, nkv, hd = self.n_heads, self.n_kv, self.head_dim
        x = F.embedding(ids, self.embed)
        cos, sin = self._rope(pos)
        masks = self._segment_masks(packed[2])
        for li, (ln1, wqkv, wo, ln2, wgu, wd) in enumerate(self.layers):
            qkv = self._lin(self._rms(x, ln1), wqkv).view(b, t, nh + 2 * nkv, hd).transpose(1, 2)
            q, k, v = qkv.split((nh, nkv, nkv), dim=1)
            q, k = self._rotate(q, cos, sin), self._rotate(k, cos, sin)
            kc, vc = cache[li]
            att = self._packed_attention(q, k, v, kc, vc, packed, masks)
            x = x + self._lin(att.transpose(1, 2).reshape(b, t, nh * hd), wo)
            gu = self._lin(self._rms(x, ln2), wgu)
            x = x + self._lin(F.silu(gu[..., :self.inter]) * gu[..., self.inter:], wd)
        return self._rms(x, self.norm)

    @staticmethod
    def _segment_masks(segments) -> list:
        """Per segment, None (nothing held before it: causal over its own keys) or the boolean mask of
        its tokens over its row's slots [0, first + n): all of the first, then causally its own."""
        import torch

        return [None if first == 0 else torch.ones(n, first + n, dtype=torch.bool).tril(first)
                for _, _, n, first in segments]

    def _hidden(self, ids: list[int]):
        """Hidden states (1, T, d) of one prompt from slot 0 in a cache of its own (no prefix cache)."""
        return self._feed(self._empty_cache(1, len(ids)), [(0, 0, list(ids))])[0]

    def forced_logits(self, prompt: Sequence[int], seqs: Sequence[Sequence[int]]) -> list:
        """fp32 logits (len(s), vocab) predicting each token of every `s` in `seqs` after `prompt`
        (teacher-forced); row j of `s`'s logits predicts s[j]. `forced_logits_many` for one prompt."""
        return self.forced_logits_many([prompt], [seqs])[0]

    def forced_logits_many(self, prompts: Sequence[Sequence[int]], seqs: Sequence[Sequence[Sequence[int]]]) -> list:
        """For every prompt i, the teacher-forced fp32 logits of each sequence in `seqs[i]` after it, in two
        packed passes for all of them: the prompts' keys and values (less the leading tokens the prefix
        cache holds, which are copied), then every sequence from a row of its own holding its prompt's."""
        import torch

        rows = [(i, s) for i, ss in enumerate(seqs) for s in ss]
        if not rows:
            return [[] for _ in prompts]
        prompts = [list(p) for p in prompts]
        cache = self._empty_cache(len(rows), max(len(prompts[i]) + len(s) for i, s in rows))
        first = {}  # prompt -> its first row, where its keys and values are computed
        for r, (i, _) in enumerate(rows):
            first.setdefault(i, r)
        base_feed = []
        for i, r in first.items():
            base = prompts[i][:-1]
            k, kv = self.prefix.longest(base) if self.prefix is not None and base else (0, None)
            for li, (kc, vc) in enumerate(cache):
                if k:
                    kc[r, :, :k] = kv[li, 0, :, :k]
                    vc[r, :, :k] = kv[li, 1, :, :k]
            if k < len(base):
                base_feed.append((r, k, base[k:]))
        if base_feed:
            self._feed(cache, base_feed)
        if self.prefix is not None:  # held for the greedy completions of the same prompts that follow
            for i, r in first.items():
                n = len(prompts[i]) - 1
                if n:
                    self.prefix.add(prompts[i][:-1], torch.stack([torch.stack((kc[r, :, :n], vc[r, :, :n])) for kc, vc in cache]))
        for r, (i, _) in enumerate(rows):  # every other row of a prompt holds its keys and values too
            r0, n = first[i], len(prompts[i]) - 1
            if r != r0 and n:
                for kc, vc in cache:
                    kc[r, :, :n] = kc[r0, :, :n]
                    vc[r, :, :n] = vc[r0, :, :n]
        h, segments = self._feed(cache, [(r, len(prompts[i]) - 1, [prompts[i][-1]] + list(s[:-1]))
                                         for r, (i, s) in enumerate(rows)])
        logits = self._logits(h)[0]
        out = [[] for _ in prompts]
        for (i, _), (_, off, m, _) in zip(rows, segments):
            out[i].append(logits[off:off + m])
        return out

    @staticmethod
    def _packed_attention(q, k, v, kc, vc, packed, masks):
        """`_forward`'s attention for a packed feed: q, k, v (1, heads, T, hd); the keys and values go
        to their rows' slots, then each segment attends causally to its row's slots up to its own
        (`masks`: `_segment_masks` of the segments, the same for every layer)."""
        import torch
        import torch.nn.functional as F

        rows, slots, segments = packed
        kc[rows, :, slots] = k[0].transpose(0, 1)  # (T, nkv, hd) at (row, slot) pairs
        vc[rows, :, slots] = v[0].transpose(0, 1)
        parts = []
        for (row, off, n, first), see in zip(segments, masks):
            qs = q[:, :, off:off + n]
            if see is None:  # nothing held before it: its own keys, causally
                parts.append(F.scaled_dot_product_attention(qs, k[:, :, off:off + n], v[:, :, off:off + n],
                                                            is_causal=True, enable_gqa=True))
            else:  # the held slots, then its own tokens causally
                parts.append(F.scaled_dot_product_attention(qs, kc[row:row + 1, :, :first + n], vc[row:row + 1, :, :first + n],
                                                            attn_mask=see, enable_gqa=True))
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=2)

    # -- prefill -----------------------------------------------------------------------------------

    def _feed(self, cache, pieces):
        """One packed `_forward` pass: `pieces` (row, first slot, tokens) each put its tokens at its row's
        slots first, first + 1, ... (also their positions) and attend to that row's slots before them.
        Returns the hidden states (1, T, d) and the segments (row, offset in T, length, first)."""
        import torch

        feed, rows, where, segments, off = [], [], [], [], 0
        for row, first, toks in pieces:
            feed += toks
            rows += [row] * len(toks)
            where += range(first, first + len(toks))
            segments.append((row, off, len(toks), first))
            off += len(toks)
        where_t = torch.tensor(where)
        h = self._forward(torch.tensor([feed]), where_t[None, :], cache, packed=(torch.tensor(rows), where_t, segments))
        return h, segments

    def _prefill(self, prompts: list[list[int]], extra: int):
        """The KV cache (prompt i at slots [0, len_i), `extra` free slots after the longest) and each
        prompt's last hidden state. Leading tokens held by the prefix cache are copied, not
        recomputed; the rest of every row is fed in one packed sequence, without padding (rows differ
        in length and in what the cache held: a padded batch wasted 23-36 % of an eval batch's prefill)."""
        import torch

        held = [self.prefix.longest(p[:-1]) if self.prefix is not None else (0, None) for p in prompts]
        start = [k for k, _ in held]
        cache = self._empty_cache(len(prompts), max(len(p) for p in prompts) + extra)
        self.prefilled[0] += sum(len(p) for p in prompts)
        self.prefilled[1] += sum(len(p) - k for p, k in zip(prompts, start))
        for i, (k, kv) in enumerate(held):
            if k:
                for li, (kc, vc) in enumerate(cache):
                    kc[i, :, :k] = kv[li, 0, :, :k]
                    vc[i, :, :k] = kv[li, 1, :, :k]
        h, segments = self._feed(cache, [(i, k, p[k:]) for i, (p, k) in enumerate(zip(prompts, start))])
        h_last = h[0, torch.tensor([o + m - 1 for _, o, m, _ in segments])]
        if self.prefix is not None:
            for i, p in enumerate(prompts):
                kv = torch.stack([torch.stack((kc[i, :, :len(p)], vc[i, :, :len(p)])) for kc, vc in cache])
                self.prefix.add(p, kv)
        return cache, h_last

    # -- decoding ----------------------------------------------------------------------------------

    def greedy_ids(self, prompts_ids: Sequence[Sequence[int]], *, max_new_tokens: int, eos_ids: Sequence[int],
                   pad_id: int, drafts: Sequence | None = None, margins: list | None = None) -> list[list[int]]:
        """Greedy continuations (token ids, end-of-turn excluded), as `greedy.greedy_ids` returns them.

        `drafts`: one `draft.DSLDraft`-like callable (or None) per prompt, guessing the next tokens from
        those generated so far; each pass then verifies the guess and keeps the tokens the model itself
        would choose (speculative greedy decoding, see `asciivla.inference.drafts`). Without drafts every pass
        yields one token per row. `margins`: a list that gets, per prompt, the smallest top-2 logit
        margin over the tokens it chose (end-of-turn included): how near the answer came to a tie.
        `pad_id` is taken for the same signature only: the packed feeds have no padding."""
        if not prompts_ids:
            return []
        drafts = [None] * len(prompts_ids) if drafts is None else list(drafts)
        if len(drafts) != len(prompts_ids):
            raise ValueError(f"{len(drafts)} drafts for {len(prompts_ids)} prompts")
        return self._greedy_drafted([list(p) for p in prompts_ids], max_new_tokens, set(eos_ids), drafts,
                                    margins)

    @staticmethod
    def _choose(logits, margins: bool):
        """argmax per position as lists; with `margins`, also the top-2 margins (same shape), else None."""
        best = logits.argmax(-1).tolist()
        if not margins:
            return best, None
        top = logits.topk(2, dim=-1).values
        return best, (top[..., 0] - top[..., 1]).tolist()

    def _greedy_drafted(self, prompts: list[list[int]], max_new_tokens: int, eos: set, drafts,
                        margins: list | None = None) -> list[list[int]]:
        """Greedy, with drafted tokens verified in the pass that feeds each row's last token: row i's
        pass sees [last] + guess at its positions, and the model's argmax at each of them says how
        much of the guess is its own choice; a pass always yields at least one token per running row
        (its choice after what it kept). Each pass is one packed feed of the running rows only (no pads,
        finished rows left out: in a lockstep batch of 16 val episodes 48 % of a right-padded pass's
        tokens were pads); row i's tokens go to the slots right after its prompt and the tokens it kept,
        and attend to those; slots past what a row kept hold rejected guesses, which no segment reads
        and its next pass overwrites. The cache is never gathered."""
        import torch

        t0 = time.perf_counter()
        b = len(prompts)
        out: list[list[int]] = [[] for _ in range(b)]
        with torch.inference_mode():
            cache, h_last = self._prefill(prompts, 2 * max_new_tokens + 1)
            self.seconds[0] += time.perf_counter() - t0
            # low: per row, the smallest top-2 margin over its chosen tokens (None: not asked for)
            last, low = self._choose(self._logits(h_last[None]).squeeze(0), margins is not None)
            running = set()
            for i in range(b):
                if last[i] not in eos:
                    out[i].append(last[i])
                    if len(out[i]) < max_new_tokens:
                        running.add(i)
            while running:
                # only the running rows' real tokens, packed: row i's last token and its guess go to the
                # slots right after what its cache holds (its prompt, then the tokens it kept)
                order = sorted(running)
                guesses = {i: list(drafts[i](out[i]))[: max_new_tokens - len(out[i]) - 1] if drafts[i] is not None
                           else [] for i in order}
                h, segments = self._feed(cache, [(i, len(prompts[i]) + len(out[i]) - 1, [out[i][-1]] + guesses[i])
                                                 for i in order])
                best_all, mg_all = self._choose(self._logits(h)[0], low is not None)  # (T,)
                best = {i: best_all[o:o + m] for i, o, m, _ in segments}
                mg = {i: mg_all[o:o + m] for i, o, m, _ in segments} if low is not None else None
                for i in list(running):
                    g, bi = guesses[i], best[i]
                    k = 0
                    while k < len(g) and g[k] == bi[k] and g[k] not in eos:
                        k += 1
                    if low is not None:
                        low[i] = min([low[i], *mg[i][:k + 1]])
                    out[i].extend(g[:k])
                    if bi[k] in eos:
                        running.discard(i)
                        continue
                    out[i].append(bi[k])
                    if len(out[i]) >= max_new_tokens:
                        running.discard(i)
        if margins is not None:
            margins.extend(low)
        self.seconds[1] += time.perf_counter() - t0
        return out


INT8_REFEREE_MARGIN = 1.0  # logits; see `RefereedInt8`


class RefereedInt8:
    """The int8 decoder with the float one as referee: `greedy_ids` decodes with int8 layers
    (`LeanLlama.quantize_int8`), and each answer that came within `margin` of a tie at one of its
    tokens (smallest top-2 logit gap) is decoded again with the float weights, whose answer is kept.

    int8 rounding moves logits by a few tenths, so it can only flip a choice the model nearly tied
    on; the referee re-makes exactly those. Measured on the shipped controller (400 val prompts):
    where plain int8 left the fp32 answer, fp32's own margin was below 0.35 in 13 of 14 cases.

    Args:
        model: a merged Llama-architecture causal LM in fp32 (`supports`).
        ranges: its activation ranges (`LeanLlama.activation_ranges`) on calibration prompts.
        margin: answers with a smaller top-2 margin go to the referee.
        referee: the float `LeanLlama` of `model` if one is built already.
        prefix_cache_mb: each decoder's prefix cache.
    """

    def __init__(self, model, ranges, *, margin: float = INT8_REFEREE_MARGIN, alpha: float = 0.5,
                 referee: LeanLlama | None = None, prefix_cache_mb: float = 512):
        self.referee = referee if referee is not None else LeanLlama(model, prefix_cache_mb=prefix_cache_mb)
        self.fast = LeanLlama(model, packed=False, prefix_cache_mb=prefix_cache_mb)
        self.fast.quantize_int8(ranges, alpha)
        self.ranges, self.margin = ranges, margin  # the calibration it was built from (another instance can reuse it)
        self.int8 = True
        self.refereed = [0, 0]  # answers decoded, answers the referee decoded again

    @property
    def prefilled(self) -> list[int]:
        """[prompt tokens seen, prompt tokens run through the layers] by both decoders."""
        return [a + b for a, b in zip(self.fast.prefilled, self.referee.prefilled)]

    @property
    def seconds(self) -> list[float]:
        """[seconds in prefills, seconds in greedy_ids] of both decoders."""
        return [a + b for a, b in zip(self.fast.seconds, self.referee.seconds)]

    def greedy_ids(self, prompts_ids: Sequence[Sequence[int]], *, max_new_tokens: int, eos_ids: Sequence[int],
                   pad_id: int, drafts: Sequence | None = None, margins: list | None = None) -> list[list[int]]:
        """As `LeanLlama.greedy_ids`: int8 answers, the near-ties among them re-decoded in float."""
        low: list[float] = []
        out = self.fast.greedy_ids(prompts_ids, max_new_tokens=max_new_tokens, eos_ids=eos_ids, pad_id=pad_id,
                                   drafts=drafts, margins=low)
        near = [i for i, m in enumerate(low) if m < self.margin]
        if near:
            again_low: list[float] = []
            again = self.referee.greedy_ids([prompts_ids[i] for i in near], max_new_tokens=max_new_tokens,
                                            eos_ids=eos_ids, pad_id=pad_id,
                                            drafts=None if drafts is None else [drafts[i] for i in near],
                                            margins=again_low)
            for i, g, m in zip(near, again, again_low):
                out[i], low[i] = g, m
        self.refereed[0] += len(out)
        self.refereed[1] += len(near)
        if margins is not None:
            margins.extend(low)
        return out
