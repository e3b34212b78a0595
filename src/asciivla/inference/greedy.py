"""Batched greedy decoding of short answers (one DSL action) for causal LMs, fast on CPU.

The prompts of a batch are right-padded and prefilled WITHOUT an attention mask: under causal
attention a real token never sees the pads that follow it, so every real position's hidden state and
KV entry is exact, and the prefill runs on the fused causal attention kernel instead of the masked
path (1.5-3x faster on CPU). Only the logits at each row's last real token are computed. The decode
steps (one token per row) then mask the pad slots of the cache and give each row its own position
ids, so row i continues exactly as if it had been run alone. Rows stop at end-of-turn; the batch stops
when every row has. Works with plain and PEFT (LoRA, merged or not) models.
"""

from __future__ import annotations

from contextlib import nullcontext
from typing import Sequence


def body_and_head(model):
    """(decoder without LM head, LM head) of a causal LM, with or without a PEFT wrapper."""
    inner = model.get_base_model() if hasattr(model, "get_base_model") else model
    body = inner.get_decoder() if hasattr(inner, "get_decoder") else inner.model
    return body, inner.get_output_embeddings()


def _cache_kw(body) -> str:
    """Name of the KV-cache argument (`cache` in recent transformers, `past_key_values` before)."""
    import inspect

    return "cache" if "cache" in inspect.signature(body.forward).parameters else "past_key_values"


def _cache_of(res):
    return getattr(res, "cache", None) if getattr(res, "cache", None) is not None else res.past_key_values


def right_padded(prompts_ids: Sequence[Sequence[int]], pad_id: int, device=None):
    """(ids (B, n) right-padded with `pad_id`, lengths (B,)) of a batch of tokenized prompts."""
    import torch

    lens = torch.tensor([len(p) for p in prompts_ids], device=device)
    ids = torch.full((len(prompts_ids), int(lens.max())), pad_id, dtype=torch.long, device=device)
    for i, p in enumerate(prompts_ids):
        ids[i, :len(p)] = torch.tensor(list(p), dtype=torch.long)
    return ids, lens


def greedy_loop(first, step, *, max_new_tokens: int, eos_ids: Sequence[int]) -> list[list[int]]:
    """The bookkeeping of a batched greedy decode: `first` holds each row's token after the prefill,
    `step(nxt, k)` feeds the k-th generated tokens back and returns the next ones. Rows stop at an
    end-of-turn token (excluded), the batch when every row has or after `max_new_tokens`."""
    import torch

    eos = torch.tensor(list(eos_ids), device=first.device)
    out: list[list[int]] = [[] for _ in range(len(first))]
    done = torch.zeros(len(first), dtype=torch.bool, device=first.device)
    nxt = first
    for k in range(max_new_tokens):
        done |= torch.isin(nxt, eos)
        if bool(done.all()):
            break
        for i in (~done).nonzero().flatten().tolist():
            out[i].append(int(nxt[i]))
        if k == max_new_tokens - 1:
            break
        nxt = step(nxt, k)
    return out


def greedy_ids(model, prompts_ids: Sequence[Sequence[int]], *, max_new_tokens: int, eos_ids: Sequence[int],
               pad_id: int, autocast_dtype=None) -> list[list[int]]:
    """Greedy continuations (token ids, end-of-turn excluded) of one batch of tokenized prompts."""
    import torch

    body, head = body_and_head(model)
    ckw = _cache_kw(body)
    dev = next(model.parameters()).device
    ids, lens = right_padded(prompts_ids, pad_id, dev)
    b, n = ids.shape
    rows = torch.arange(b, device=dev)
    ctx = torch.autocast(dev.type, dtype=autocast_dtype) if autocast_dtype is not None else nullcontext()
    with torch.inference_mode(), ctx:
        res = body(input_ids=ids, use_cache=True)
        state = {"cache": _cache_of(res), "mask": (torch.arange(n, device=dev)[None, :] < lens[:, None]).long()}

        def step(nxt, k):
            state["mask"] = torch.cat([state["mask"], torch.ones((b, 1), dtype=torch.long, device=dev)], dim=1)
            r = body(input_ids=nxt[:, None], attention_mask=state["mask"], position_ids=(lens + k)[:, None],
                     use_cache=True, **{ckw: state["cache"]})
            state["cache"] = _cache_of(r)
            return head(r.last_hidden_state[:, -1]).float().argmax(-1)

        first = head(res.last_hidden_state[rows, lens - 1]).float().argmax(-1)
        return greedy_loop(first, step, max_new_tokens=max_new_tokens, eos_ids=eos_ids)


def greedy_texts(model, tok, texts: Sequence[str], *, max_new_tokens: int = 12, batch_size: int = 16,
                 autocast_dtype=None) -> list[str]:
    """Greedy completions of raw prompt texts (already chat-formatted), in order, stripped."""
    enc = tok(list(texts), add_special_tokens=False)["input_ids"]
    order = sorted(range(len(enc)), key=lambda i: len(enc[i]))  # similar lengths share a batch
    eos = [t for t in {tok.eos_token_id, tok.pad_token_id} if t is not None]
    pad = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
    res: dict[int, str] = {}
    for s in range(0, len(order), batch_size):
        idx = order[s:s + batch_size]
        gen = greedy_ids(model, [enc[i] for i in idx], max_new_tokens=max_new_tokens, eos_ids=eos, pad_id=pad,
                         autocast_dtype=autocast_dtype)
        for i, g in zip(idx, gen):
            res[i] = tok.decode(g, skip_special_tokens=True).strip()
    return [res[i] for i in range(len(texts))]
