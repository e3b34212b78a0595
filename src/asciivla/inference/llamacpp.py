"""llama.cpp as the CPU decoder: a merged Llama-family controller exported to GGUF, decoded greedily.

The optional extra `llamacpp` (`llama-cpp-python`, compiled on install for the machine's own CPU)
brings llama.cpp's CPU kernels: Q8_0 weights (int8 in blocks of 32 with one scale each) multiplied
against activations quantized the same way, in AVX2 / AVX-512 / NEON integer dot products. On CPUs
without bf16 units this is what torch cannot offer: fbgemm's int8 quantizes each activation matrix
with one scale and loses answers; llama.cpp's per-block scales keep them (docs/training.md gives
the agreement and timings measured per CPU).

- `export_gguf(model, base_gguf, out)`: the merged model's weights written over the base model's
  GGUF (its tokenizer and hyper-parameters kept), each layer matrix in Q8_0 (or F16 / F32).
- `LlamaCppDecoder`: `greedy_ids` with the signature of `lean.LeanLlama.greedy_ids`: the prompt's
  token ids as given (the project's tokenizer, not llama.cpp's), the longest prefix shared with the
  previous prompt reused from llama.cpp's KV cache (the chat template and instruction; prompts of a
  batch are decoded in sorted order so neighbours share the most), and drafted tokens
  (`asciivla.inference.drafts`) verified several per pass.

Nothing here imports torch; `export_gguf` takes a state dict of numpy-convertible tensors.
"""

from __future__ import annotations

import hashlib
import os
import weakref
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..core.errors import InputError

QTYPES = ("Q8_0", "F16", "F32")
DEFAULT_QTYPE = "Q8_0"


def available() -> bool:
    """Whether llama-cpp-python imports here (the `llamacpp` extra)."""
    try:
        import llama_cpp  # noqa: F401
    except ImportError:
        return False
    return True


def _need_llama_cpp():
    try:
        import llama_cpp
    except ImportError as e:
        raise InputError("the llama.cpp decoder needs llama-cpp-python: pip install 'asciivla[llamacpp]' "
                         "(it compiles llama.cpp for this CPU, ~10 min on 2 cores)") from e
    return llama_cpp


# -- export ----------------------------------------------------------------------------------------

_LAYER = {  # GGUF tensor (in block N) -> Hugging Face Llama parameter (in layer N)
    "attn_norm": "input_layernorm",
    "attn_q": "self_attn.q_proj",
    "attn_k": "self_attn.k_proj",
    "attn_v": "self_attn.v_proj",
    "attn_output": "self_attn.o_proj",
    "ffn_norm": "post_attention_layernorm",
    "ffn_gate": "mlp.gate_proj",
    "ffn_up": "mlp.up_proj",
    "ffn_down": "mlp.down_proj",
}
_GLOBAL = {"token_embd": "model.embed_tokens", "output_norm": "model.norm", "output": "lm_head"}


def hf_name(gguf_name: str) -> str:
    """The Hugging Face parameter a GGUF tensor of the llama architecture holds."""
    stem, _, suffix = gguf_name.rpartition(".")
    if stem.startswith("blk."):
        _, n, part = stem.split(".", 2)
        if part not in _LAYER:
            raise KeyError(gguf_name)
        return f"model.layers.{n}.{_LAYER[part]}.{suffix}"
    if stem not in _GLOBAL:
        raise KeyError(gguf_name)
    return f"{_GLOBAL[stem]}.{suffix}"


def rope_permute(w: np.ndarray, n_head: int) -> np.ndarray:
    """Hugging Face's q/k rows (rotate-half order per head) in llama.cpp's order (interleaved pairs)."""
    return w.reshape(n_head, 2, w.shape[0] // n_head // 2, *w.shape[1:]).swapaxes(1, 2).reshape(w.shape)


def _field(reader, key: str):
    f = reader.fields.get(key)
    return None if f is None else f.contents()


def export_gguf(state: Mapping[str, object], base_gguf: str | Path, out: str | Path, qtype: str = DEFAULT_QTYPE) -> Path:
    """Write `state` (a merged Llama state dict: HF names, torch tensors or arrays) as a GGUF file in
    the layout of `base_gguf` (same tensors, hyper-parameters and tokenizer). Layer matrices and the
    embedding go to `qtype` (Q8_0, F16 or F32), norms stay F32. Written to a temporary name and
    moved into place, so a crash leaves no half file."""
    import gguf

    if qtype not in QTYPES:
        raise InputError(f"GGUF type {qtype!r}: use one of {', '.join(QTYPES)}")
    reader = gguf.GGUFReader(str(base_gguf))
    arch = _field(reader, "general.architecture")
    if arch != "llama":
        raise InputError(f"{base_gguf}: architecture {arch!r}; the export knows llama only")
    n_head, n_kv = _field(reader, "llama.attention.head_count"), _field(reader, "llama.attention.head_count_kv")
    target = getattr(gguf.GGMLQuantizationType, qtype)
    file_type = {"Q8_0": gguf.LlamaFileType.MOSTLY_Q8_0, "F16": gguf.LlamaFileType.MOSTLY_F16,
                 "F32": gguf.LlamaFileType.ALL_F32}[qtype]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f"{out.name}.{os.getpid()}.tmp")
    try:
        _write(reader, state, tmp, arch, qtype, target, file_type, n_head, n_kv)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, out)
    return out


def _write(reader, state, tmp: Path, arch: str, qtype: str, target, file_type, n_head: int, n_kv: int) -> None:
    import gguf

    w = gguf.GGUFWriter(str(tmp), arch=arch)
    for f in reader.fields.values():
        if f.name.startswith("GGUF.") or f.name in ("general.architecture", "general.file_type"):
            continue
        vtype = gguf.GGUFValueType(f.types[0])
        sub = gguf.GGUFValueType(f.types[-1]) if vtype == gguf.GGUFValueType.ARRAY else None
        w.add_key_value(f.name, f.contents(), vtype, sub_type=sub)
    w.add_file_type(int(file_type))
    for t in reader.tensors:
        key = hf_name(t.name)
        if key not in state and t.name == "output.weight":
            key = "model.embed_tokens.weight"
        if key not in state:
            raise InputError(f"the model has no {key} for the GGUF tensor {t.name}")
        a = state[key]
        a = (a.detach().float().cpu().numpy() if hasattr(a, "detach") else np.asarray(a, dtype=np.float32))
        if t.name.startswith("blk.") and ".attn_q." in t.name:
            a = rope_permute(a, n_head)
        elif t.name.startswith("blk.") and ".attn_k." in t.name:
            a = rope_permute(a, n_kv)
        want = tuple(int(x) for x in reversed(t.shape.tolist()))  # GGUF lists dims innermost first
        if a.shape != want:
            raise InputError(f"{key}: shape {a.shape}, the GGUF's {t.name} is {want}")
        if a.ndim == 1 or qtype == "F32":
            w.add_tensor(t.name, np.ascontiguousarray(a, dtype=np.float32))
        elif qtype == "F16":
            w.add_tensor(t.name, a.astype(np.float16))
        else:
            q = gguf.quants.quantize(np.ascontiguousarray(a, dtype=np.float32), target)
            w.add_tensor(t.name, q, raw_shape=q.shape, raw_dtype=target)
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()


def dequantized(gguf_path: str | Path) -> dict[str, np.ndarray]:
    """Every tensor of a GGUF file as float32 in Hugging Face layout (q/k rows un-permuted), by HF name:
    what `export_gguf` wrote, read back (tests and checks)."""
    import gguf

    reader = gguf.GGUFReader(str(gguf_path))
    n_head, n_kv = _field(reader, "llama.attention.head_count"), _field(reader, "llama.attention.head_count_kv")
    res = {}
    for t in reader.tensors:
        a = gguf.quants.dequantize(t.data, t.tensor_type).astype(np.float32)
        a = a.reshape(tuple(int(x) for x in reversed(t.shape.tolist())))
        for part, n in ((".attn_q.", n_head), (".attn_k.", n_kv)):
            if part in t.name:  # the inverse of rope_permute
                a = a.reshape(n, a.shape[0] // n // 2, 2, *a.shape[1:]).swapaxes(1, 2).reshape(a.shape)
        res[hf_name(t.name)] = a
    return res


GGUF_KEEP = 6  # exports kept in the cache directory (each ~150-550 MB); the least recently used go first


def cached_gguf(model, base_gguf: str | Path, tag: str, qtype: str = DEFAULT_QTYPE) -> Path:
    """The GGUF of a merged model, exported once per (base, adapter tag, qtype) under the cache
    directory (`loading.cache_dir()/gguf`, ~150 MB for SmolLM2-135M in Q8_0, ~540 MB in F32). Every
    training increment is a new adapter tag, so only the GGUF_KEEP most recently used exports stay."""
    from .loading import cache_dir

    h = hashlib.sha256(f"{Path(base_gguf).resolve()}|{tag}|{qtype}".encode()).hexdigest()[:32]
    path = cache_dir() / "gguf" / f"{h}.{qtype.lower()}.gguf"
    if path.exists():
        os.utime(path)  # used now: the pruning below goes by modification time
    else:
        export_gguf(model.state_dict(), base_gguf, path, qtype)
    prune_gguf_cache(path.parent, GGUF_KEEP, keep=path)
    return path


def prune_gguf_cache(folder: Path, n: int, keep: Path | None = None) -> list[Path]:
    """Delete all but the `n` most recently used `*.gguf` files of `folder` (never `keep`); returns
    what was deleted."""
    files = sorted(Path(folder).glob("*.gguf"), key=lambda p: p.stat().st_mtime, reverse=True)
    gone = [p for p in files[n:] if keep is None or p.resolve() != Path(keep).resolve()]
    for p in gone:
        p.unlink(missing_ok=True)
    return gone


# -- decoding ---------------------------------------------------------------------------------------

class LlamaCppDecoder:
    """Greedy decoding with llama.cpp on a GGUF file: up to `slots` prompts decoded together, each in
    its own KV sequence, and the sequences kept between calls as a prefix cache (a prompt goes to the
    sequence holding its longest prefix, typically its episode's previous step; that prefix is not fed
    again).

    `threads`: llama.cpp's threads (default: torch's thread count where torch is loaded, else the CPUs
    this process may use). `slots`: KV sequences; a larger batch rebuilds the context with one per
    prompt (up to `max_slots`). `ctx_per_slot`: tokens of prompt + answer one sequence holds; a
    longer prompt rebuilds the context with room for it. `reuse=False`: every prompt fed whole
    (timing a cold prefill). KV entries are kept in fp32 (46 kB a token for SmolLM2-135M: 16 slots
    of 512 take ~380 MB)."""

    def __init__(self, gguf_path: str | Path, *, threads: int | None = None, slots: int = 8,
                 ctx_per_slot: int = 512, n_batch: int = 512, reuse: bool = True, max_slots: int = 64):
        self.llama_cpp = _need_llama_cpp()
        from llama_cpp import _internals
        from llama_cpp._logger import set_verbose

        set_verbose(False)  # llama.cpp's load and graph messages: errors only

        self._internals = _internals
        self.path = str(gguf_path)
        if not Path(self.path).exists():
            raise InputError(f"no GGUF file at {self.path}")
        self.threads = threads or _default_threads()
        self.slots, self.n_batch, self.reuse, self.max_slots = slots, n_batch, reuse, max(slots, max_slots)
        lc = self.llama_cpp
        mp = lc.llama_model_default_params()
        self._model = _internals.LlamaModel(path_model=self.path, params=mp, verbose=False)
        self.n_vocab = self._model.n_vocab()
        self._ctx = self._batch = None
        # closed in this order by close(), or at garbage collection / exit (before llama_cpp is torn down)
        self._owned: list = [self._model]
        self._finalizer = weakref.finalize(self, _close_all, self._owned)
        self._open(ctx_per_slot)
        self.prefilled = [0, 0]  # prompt tokens asked for, prompt tokens actually fed (the rest reused)

    def _open(self, ctx_per_slot: int, slots: int | None = None) -> None:
        lc = self.llama_cpp
        self._close_ctx()
        self.slots = slots or self.slots
        cp = lc.llama_context_default_params()
        cp.n_ctx = ctx_per_slot * self.slots
        cp.n_batch = cp.n_ubatch = self.n_batch
        cp.n_seq_max = self.slots
        cp.kv_unified = False  # each sequence attends over its own cells only
        cp.n_threads = cp.n_threads_batch = self.threads
        cp.type_k = cp.type_v = lc.GGML_TYPE_F32
        cp.flash_attn_type = lc.LLAMA_FLASH_ATTN_TYPE_DISABLED
        cp.no_perf = True
        self._ctx = self._internals.LlamaContext(model=self._model, params=cp, verbose=False)
        self._batch = self._internals.LlamaBatch(n_tokens=self.n_batch, embd=0, n_seq_max=1, verbose=False)
        self._owned[:0] = [self._batch, self._ctx]
        self.ctx_per_slot = ctx_per_slot
        self._kv: list[list[int]] = [[] for _ in range(self.slots)]  # per sequence: the tokens it holds

    def _close_ctx(self) -> None:
        for obj in (self._batch, self._ctx):
            if obj is not None:
                obj.close()
                self._owned.remove(obj)
        self._ctx = self._batch = None

    def close(self) -> None:
        """Free llama.cpp's model and context (also done when the decoder is garbage-collected)."""
        self._finalizer()

    # -- llama.cpp calls -----------------------------------------------------------------------------

    def _rewind(self, s: int, n: int) -> None:
        """Keep the first n tokens of sequence s (the cells past them go at its next `_feed`)."""
        del self._kv[s][n:]

    def _feed(self, feeds: list[tuple[int, list[int], int]]) -> list[np.ndarray]:
        """Append each (sequence, tokens, logits_from) after what that sequence holds, in as few
        llama_decode calls as the batch size allows; per feed, the logits of its tokens from
        `logits_from` on, (k, vocab)."""
        lc = self.llama_cpp
        flat = [(f, j) for f, (_, toks, _) in enumerate(feeds) for j in range(len(toks))]
        base = [len(self._kv[s]) for s, _, _ in feeds]
        for s, n in zip((f[0] for f in feeds), base):  # the one place llama.cpp's cells follow the record:
            lc.llama_memory_seq_rm(self._ctx.memory, s, n, -1)  # rewound tokens, an interrupted call's leftovers
        rows: list[list[np.ndarray]] = [[] for _ in feeds]
        b = self._batch.batch
        for c in range(0, len(flat), self.n_batch):
            part = flat[c:c + self.n_batch]
            b.n_tokens = len(part)
            for i, (f, j) in enumerate(part):
                s, toks, lf = feeds[f]
                b.token[i] = toks[j]
                b.pos[i] = base[f] + j
                b.seq_id[i][0] = s
                b.n_seq_id[i] = 1
                b.logits[i] = j >= lf
            rc = lc.llama_decode(self._ctx.ctx, b)
            if rc != 0:
                raise RuntimeError(f"llama_decode returned {rc} (context of {self.ctx_per_slot} tokens a slot)")
            for i, (f, j) in enumerate(part):
                if j >= feeds[f][2]:
                    rows[f].append(np.ctypeslib.as_array(lc.llama_get_logits_ith(self._ctx.ctx, i),
                                                         shape=(self.n_vocab,)).copy())
        for s, toks, _ in feeds:
            self._kv[s].extend(toks)
        return [np.stack(r) if r else np.zeros((0, self.n_vocab), np.float32) for r in rows]

    def _assign(self, prompts: list[list[int]]) -> list[tuple[int, int]]:
        """A distinct sequence per prompt, each the free one sharing the longest prefix with it (ties:
        the emptiest); (sequence, reusable prefix length) per prompt."""
        free = set(range(self.slots))
        res = []
        for p in prompts:
            def shared(s):
                if not self.reuse:
                    return 0
                n = 0
                for a, c in zip(self._kv[s], p):
                    if a != c:
                        break
                    n += 1
                return min(n, len(p) - 1)  # the last prompt token is fed again for its logits

            s = max(sorted(free), key=lambda k: (shared(k), -len(self._kv[k])))
            free.discard(s)
            res.append((s, shared(s)))
        return res

    # -- greedy --------------------------------------------------------------------------------------

    def greedy_ids(self, prompts_ids: Sequence[Sequence[int]], *, max_new_tokens: int, eos_ids: Sequence[int],
                   pad_id: int | None = None, drafts: Sequence | None = None, margins: list | None = None) -> list[list[int]]:
        """As `lean.LeanLlama.greedy_ids`: greedy continuations (end-of-turn excluded), drafted tokens
        verified several per pass, and with `margins` each answer's smallest top-2 logit margin."""
        if not prompts_ids:
            return []
        drafts = [None] * len(prompts_ids) if drafts is None else list(drafts)
        if len(drafts) != len(prompts_ids):
            raise ValueError(f"{len(drafts)} drafts for {len(prompts_ids)} prompts")
        prompts = [list(p) for p in prompts_ids]
        longest = max(len(p) for p in prompts) + 2 * max_new_tokens + 1
        wide = min(len(prompts), self.max_slots)
        if longest > self.ctx_per_slot or wide > self.slots:
            # room for the longest prompt, and a sequence per prompt of the batch (each episode of a
            # batched eval keeps its own prefix); the cache starts over once
            self._open(max(self.ctx_per_slot, 1 << (longest - 1).bit_length()), max(self.slots, wide))
        out: list[list[int]] = []
        low: list[float] = []
        for k in range(0, len(prompts), self.slots):
            o, m = self._chunk(prompts[k:k + self.slots], drafts[k:k + self.slots], max_new_tokens, set(eos_ids))
            out += o
            low += m
        if margins is not None:
            margins.extend(low)
        return out

    def _chunk(self, prompts, drafts, max_new: int, eos: set):
        where = self._assign(prompts)
        feeds = []
        for (s, keep), p in zip(where, prompts):
            self._rewind(s, keep)
            self.prefilled[0] += len(p)
            self.prefilled[1] += len(p) - keep
            feeds.append((s, p[keep:], len(p) - keep - 1))
        logits = self._feed(feeds)
        out: list[list[int]] = [[] for _ in prompts]
        low = [_margin(r[-1]) for r in logits]
        running = []
        for i, r in enumerate(logits):
            best = int(r[-1].argmax())
            if best not in eos:
                out[i].append(best)
                if len(out[i]) < max_new:
                    running.append(i)
        while running:
            guesses = {i: list(drafts[i](out[i]))[: max_new - len(out[i]) - 1] if drafts[i] is not None else []
                       for i in running}
            base = {i: len(self._kv[where[i][0]]) for i in running}
            logits = self._feed([(where[i][0], [out[i][-1], *guesses[i]], 0) for i in running])
            still = []
            for i, r in zip(running, logits):
                g, picks = guesses[i], r.argmax(-1).tolist()
                k = 0
                while k < len(g) and g[k] == picks[k] and g[k] not in eos:
                    k += 1
                low[i] = min([low[i], *(_margin(x) for x in r[:k + 1])])
                self._rewind(where[i][0], base[i] + 1 + k)  # keys past what was kept: rejected guesses
                out[i].extend(g[:k])
                if picks[k] in eos:
                    continue
                out[i].append(picks[k])
                if len(out[i]) < max_new:
                    still.append(i)
            running = still
        return out, low


def _close_all(owned: list) -> None:
    while owned:
        owned.pop(0).close()


def _margin(row: np.ndarray) -> float:
    top = np.partition(row, -2)[-2:]
    return float(top.max() - top.min())


def _default_threads() -> int:
    import sys

    if "torch" in sys.modules:
        return sys.modules["torch"].get_num_threads()
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1
