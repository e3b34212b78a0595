"""`hf:RUN_OR_PATH`: a transformers model (base + LoRA adapter of an `asciivla train` run) as a batched policy.

Each `act` call decodes the whole batch greedily, so a lockstep rollout of N episodes costs one
forward pass per decode step for all N. The dtype comes from `hardware.capability()` (bf16 only where
the CPU or GPU has bf16 units). Text models decode with the engine it picks: on the CPU the lean
decoder (`inference.lean`; in fp32 on fp16 weight copies where fbgemm runs), or llama.cpp on a GGUF
export of the merged model where `ASCIIVLA_ENGINE=llama.cpp` asks for it (`inference.llamacpp`), both
with a prefix cache across an episode's steps and drafted tokens (`ASCIIVLA_DTYPE=int8`: int8 lean
layers with the float decoder re-deciding near-ties, `lean.RefereedInt8`); on CUDA the right-padded
decoder over the Hugging Face modules (`inference.greedy`). Vision models and `constrained=True`
use `generate` (left-padded).
The prompt is built in the run's profile (any of `prompts.PROFILES`). The outputs are returned raw:
the simulator records malformed ones as invalid actions. With `constrained=True` a DSL logits processor
makes every output a canonical action (report those results separately: the paper counts malformed
outputs as failures).
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from typing import Sequence

from ..acting import prompts
from ..acting.observation import Observation, prompt
from ..inference import hardware, loading

BRANCH_FROM = 4  # the guard's search branches from the last this many avoided actions (it avoids them all)
GUARD_CHUNK = 8  # guarded observations searched together: their prompts' keys and values fit the prefix cache
FIRST_TRIES = 2  # branches per observation completed first; the rest only where none of these was taken


def _image(rgb):
    from PIL import Image

    return Image.fromarray(rgb)


INT8_CALIBRATION = "v1: 24 teacher states, train seeds 990000000+, alpha 0.5"


def calibration_states(n: int = 24) -> list[Observation]:
    """The first `n` teacher states of episodes on train-split seeds far from any dataset's, regimes
    in turn (every step of each episode): what the int8 calibration measures its ranges on."""
    from ..acting.policy import TeacherPolicy
    from ..acting.rollout import EpisodeSpec, run_episodes
    from ..core.splits import split_seed

    regimes = ("simple", "complex", "blocked", "narrow", "undefined")
    specs = [EpisodeSpec(regimes[k % 5], split_seed("train", 990_000_000 + k)) for k in range(10)]
    obs = [ob for log in run_episodes(TeacherPolicy(), specs, batch_size=10) for ob in log.observations()]
    return obs[:n]


def calibration_ids(tok, history: str, profile: str) -> list[list[int]]:
    """The token ids of the calibration prompts (`calibration_states`) in a policy's history and profile."""
    return [tok(loading.chat_prompt(tok, prompt(ob, history, profile)), add_special_tokens=False)["input_ids"]
            for ob in calibration_states()]


class HFPolicy:
    """A local model as a policy.

    Args:
        path: an `asciivla train` run directory or one of its checkpoints (meta.json + LoRA adapter),
            a bare adapter directory, a plain model path, a hub ID or a short name (`smollm2-135m`).
        max_new_tokens: generation budget per action (the longest action is 14 characters); a model trained
            with notes (meta.json `notes`: it writes the clause it is on before the action, `core.notes`)
            gets `NOTE_TOKENS` more.
        constrained: grammar-constrained decoding (always a valid action).
        history: prompt history mode; default: the run's meta.json, else "actions".
        batch_size: most observations per `generate` call (larger batches are split).
        device: "cuda", "cpu", ...; default CUDA when available.
        merge: fold the LoRA weights into the base for faster inference.
        lean: on the CPU, decode merged Llama-family text models with the capability's engine
            (`self.engine`: "llama.cpp" or "lean"; the same greedy tokens but at near-ties, 2-3x faster
            per decision, drafted tokens verified several per pass, `asciivla.inference.drafts`); False keeps
            the Hugging Face modules.
        profile: prompt profile (`prompts.PROFILES`); default: the run's meta.json, else paper.
        dtype: "auto" (`hardware.capability()`: bf16 only with bf16 units, else fp32 with the lean decoder on
            fp16 weight copies where fbgemm runs; int8 lean layers where it picks them), "bf16" or "fp32"
            (exact float weights throughout).
    """

    def __init__(self, path: str, *, max_new_tokens: int = 12, constrained: bool = False, history: str | None = None,
                 batch_size: int = 64, device: str | None = None, merge: bool = True, profile: str | None = None,
                 dtype: str = "auto", lean: bool = True):
        import torch

        self.name = f"hf:{path}" + ("+constrained" if constrained else "")  # reported apart from raw decoding
        self.path = path
        self.max_new_tokens, self.constrained, self.batch_size = max_new_tokens, constrained, batch_size
        self.device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        # bf16 where the hardware has bf16 units (CUDA, or a CPU with AMX / AVX512-BF16), else fp32
        self.capability = hardware.capability(self.device)
        hardware.keep_freed_memory()
        requested, dtype = dtype, hardware.torch_dtype(dtype, self.device)
        p = Path(path)
        self.meta: dict = json.loads((p / "meta.json").read_text()) if (p / "meta.json").exists() else {}
        adapter = (p / "adapter_config.json").exists()
        if adapter:
            base = self.meta.get("base_path")
            if not base or not Path(base).exists():
                base = self.meta.get("model") or json.loads((p / "adapter_config.json").read_text())["base_model_name_or_path"]
            base = loading.resolve_model(base)
        else:
            base = loading.resolve_model(path)
        self.base = base
        self.vision = bool(self.meta.get("vision", loading.is_vision_model(base)))
        self.wants_rgb = self.vision
        self.history = history or self.meta.get("history") or prompts.DEFAULT_HISTORY
        prompts.HistorySpec.parse(self.history)
        self.notes = bool(self.meta.get("notes", False))
        if self.notes:
            from ..core.notes import NOTE_TOKENS

            self.max_new_tokens += NOTE_TOKENS
        try:
            self.profile = prompts.check_profile(profile or self.meta.get("profile") or prompts.DEFAULT_PROFILE)
        except ValueError as e:  # an adapter of a retired profile, or a meta.json edited by hand: the user's input
            from ..core.errors import InputError

            raise InputError(f"hf:{path}: {e}") from None

        model, proc = loading.load_base(base, self.vision, dtype=dtype)
        if adapter:
            from peft import PeftModel

            model = PeftModel.from_pretrained(model, str(p))
            if merge:
                model = model.merge_and_unload()
            # The run dir's tokenizer (identical to the base's) is the one training used.
            proc = loading.load_processor(str(p)) if self.vision else _tokenizer(str(p))
        self.model = model.to(self.device).eval()
        self.proc = proc
        from ..inference import lean as lean_mod

        cpu_decoder = lean and self.device == "cpu" and not self.vision and lean_mod.supports(self.model)
        # the CPU decoder (`self.lean`, whatever its engine): llama.cpp where ASCIIVLA_ENGINE asks for it and
        # the model can be exported to GGUF, else the lean decoder; None: the Hugging Face modules
        self.engine = "hf"
        self.lean = None
        if cpu_decoder and self.capability.engine == "llama.cpp" and requested != "bf16":
            gguf = self._gguf()
            if gguf is not None:
                from ..inference import llamacpp

                self.lean, self.engine = llamacpp.LlamaCppDecoder(gguf), "llama.cpp"
            elif self.capability.why_engine == "ASCIIVLA_ENGINE":
                from ..core.errors import InputError

                raise InputError(f"ASCIIVLA_ENGINE=llama.cpp: {base} cannot be exported to GGUF (a Llama model "
                                 "converted from a GGUF file is needed, e.g. smollm2-135m); unset it for the lean decoder")
        if cpu_decoder and self.lean is None:
            # fp16 weight copies where the capability picks them and no dtype was asked for
            fp16_rows = self.capability.fp16_rows if requested == "auto" else 0
            self.lean, self.engine = lean_mod.LeanLlama(self.model, fp16_rows=fp16_rows), "lean"
        fp16_rows = self.lean.fp16_rows if self.engine == "lean" else self.capability.fp16_rows
        if (self.engine, fp16_rows) != (self.capability.engine, self.capability.fp16_rows):
            import dataclasses  # what this policy runs, where it is not the machine's pick

            what = ("hf modules" if self.engine == "hf" else "lean decoder" + (" (fp16 weights)" if fp16_rows else "")
                    + " + prefix cache + drafted tokens")
            self.capability = dataclasses.replace(self.capability, engine=self.engine, decoder=what, fp16_rows=fp16_rows)
        self.tok = proc.tokenizer if self.vision else proc
        self.tok.padding_side = "left"
        if self.tok.pad_token_id is None:
            self.tok.pad_token = self.tok.eos_token
        # int8 layers, the float decoder as referee at near-ties, where the capability picks them (no bf16
        # units, fbgemm) and no dtype was asked for
        self.int8 = self.engine == "lean" and self.capability.int8 and requested == "auto"
        if self.int8:
            self.lean = lean_mod.RefereedInt8(self.model, self._int8_ranges(self.lean), referee=self.lean)

    # -- llama.cpp export ---------------------------------------------------------------------------

    def _gguf(self):
        """The merged model as a GGUF file for llama.cpp, exported once per adapter and cached; None
        where there is no GGUF of the base to take the layout and tokenizer from."""
        from ..inference import llamacpp

        base_gguf = loading.source_gguf(self.base)
        if base_gguf is None or self.model.config.model_type != "llama":
            return None
        return llamacpp.cached_gguf(self.model, base_gguf, self._weights_tag(), self.capability.gguf)

    def _weights_tag(self) -> str:
        """A digest of what the merged weights come from: the base and the adapter files."""
        import hashlib

        h = hashlib.sha256(str(self.base).encode())
        for name in ("adapter_model.safetensors", "adapter_config.json"):
            f = Path(self.path) / name
            if f.exists():
                h.update(f.read_bytes())
        return h.hexdigest()

    # -- int8 calibration --------------------------------------------------------------------------

    def _int8_ranges(self, float_decoder) -> list:
        """The activation ranges `LeanLlama.quantize_int8` smooths with, measured with the float weights
        on this policy's own prompts (its profile and history) of `INT8_CALIBRATION` teacher states
        on train-split seeds, and cached per adapter under the cache directory (a few hundred kB)."""
        import hashlib
        import os

        import torch

        h = hashlib.sha256(f"{INT8_CALIBRATION}|{self.profile}|{self.history}|{self._weights_tag()}".encode())
        path = loading.cache_dir() / "int8" / f"{h.hexdigest()[:32]}.pt"
        if path.exists():
            return torch.load(path)
        ranges = float_decoder.activation_ranges(calibration_ids(self.tok, self.history, self.profile))
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        torch.save(ranges, tmp)
        os.replace(tmp, path)
        return ranges

    # -- prompts -----------------------------------------------------------------------------------

    def messages(self, ob: Observation) -> list[dict]:
        return prompt(ob, self.history, self.profile, vision=self.vision)

    def act(self, batch: Sequence[Observation]) -> list[str]:
        """One raw action text per observation."""
        if self.vision and any(ob.rgb is None for ob in batch):
            raise ValueError("a vision policy needs Observation.rgb (roll out with want_rgb=True)")
        images = [_image(ob.rgb) for ob in batch] if self.vision else None
        return [text for text, _, _ in self.generate([self.messages(ob) for ob in batch], images)]

    def alternatives(self, batch: Sequence[Observation], avoid: Sequence[Sequence[str]], accept=None,
                     branches: int = 3, tries: int = 8) -> list[str | None]:
        """The model's best action for each observation other than those in `avoid` and that `accept`
        (a predicate on the canonical text, per observation; None: any) takes: the progress guard's
        candidates (`acting.guard`); None where none is found.

        Beam-like and cheap: along the tokens of the last `BRANCH_FROM` avoided actions (the order given:
        the guard puts the repeated proposal last), the `branches` likeliest other tokens at every position
        that keep the text a DSL prefix are scored by their log-probability (the shared prefix's plus their
        own), and the best `tries` branches are completed greedily, best first, until one gives a valid
        action not in `avoid` (all of it) that `accept` takes. The observations go `GUARD_CHUNK` at a time: two
        packed teacher-forced passes for all their searched actions (each prompt's keys and values computed
        once and kept in the lean decoder's prefix cache), one batch of short greedy completions for the best
        `FIRST_TRIES` branches of each, and a second for the rest only where those gave nothing acceptable, so a guarded step costs the same however long its episode has looped, and a step
        with many guarded episodes a few batched passes, not a pass per episode and avoided action."""
        if self.vision:
            return [None] * len(batch)
        accept = list(accept) if accept is not None else [None] * len(batch)
        out: list[str | None] = []
        for c in range(0, len(batch), GUARD_CHUNK):  # a chunk's prompts stay in the prefix cache until completed
            texts = [loading.chat_prompt(self.tok, self.messages(ob)) for ob in batch[c:c + GUARD_CHUNK]]
            if self.notes:
                texts = self._with_notes(texts)
            out += self._best_others(texts, [list(av) for av in avoid[c:c + GUARD_CHUNK]], accept[c:c + GUARD_CHUNK],
                                     branches, tries)
        return out

    def _with_notes(self, texts: list[str]) -> list[str]:
        """A noting model's prompts followed by the note it writes there (greedy), so the other actions
        are searched after the model's own reading of which clause it is on (a prompt whose output has
        no note is left as it was)."""
        from ..core import dsl

        notes = [dsl.note_and_action(said)[0] for said, _, _ in self._generate_fast(texts, self.max_new_tokens)]
        return [text + note + "\n" if note else text for text, note in zip(texts, notes)]

    def _best_others(self, texts: list[str], avoid: list[list[str]], accept: list, branches: int,
                     tries: int) -> list[str | None]:
        import torch

        from ..core import dsl

        prompts = [self.tok(t, add_special_tokens=False)["input_ids"] for t in texts]
        searched = [[self.tok(a, add_special_tokens=False)["input_ids"] for a in list(dict.fromkeys(av))[-BRANCH_FROM:]]
                    for av in avoid]
        with torch.inference_mode():
            forced = self._forced_logits(prompts, searched)
            ranked = [self._branches(seqs, logits, branches, tries) for seqs, logits in zip(searched, forced)]
            eos = [t for t in {self.tok.eos_token_id, self.tok.pad_token_id} if t is not None]
            decode = self.lean.greedy_ids if self.lean is not None else partial(_greedy_ids, self.model)
            out: list[str | None] = [None] * len(prompts)
            # the best FIRST_TRIES branches of every prompt completed in one batch (the prefix cache holds the
            # prompts now); only prompts still without a choice complete the rest, in a second batch
            for lo, hi in ((0, FIRST_TRIES), (FIRST_TRIES, tries)):
                flat = [(i, b) for i, bs in enumerate(ranked) if out[i] is None for b in bs[lo:hi]]
                if not flat:
                    continue
                tails = decode([prompts[i] + b for i, b in flat], max_new_tokens=self.max_new_tokens, eos_ids=eos,
                               pad_id=self.tok.pad_token_id)
                for (i, b), tail in zip(flat, tails):  # best first within each prompt
                    if out[i] is not None:
                        continue
                    act, _ = dsl.try_parse(self.tok.decode(b + list(tail), skip_special_tokens=True).strip())
                    choice = dsl.format_action(act) if act is not None else None
                    if choice is not None and choice not in avoid[i] and (accept[i] is None or accept[i](choice)):
                        out[i] = choice
        return out

    def _branches(self, seqs: list[list[int]], logits: list, branches: int, tries: int) -> list[list[int]]:
        """The best `tries` token prefixes that leave the avoided sequences `seqs` at one position for one
        of the `branches` likeliest other tokens there and still read as a DSL prefix, best first by
        log-probability (the shared prefix's plus the new token's)."""
        import torch

        from ..inference.constrained import is_prefix

        cands: dict[tuple[int, ...], float] = {}
        for ids, lg in zip(seqs, logits):
            lp = torch.log_softmax(lg, dim=-1)  # row j predicts ids[j]
            before = 0.0
            for j in range(len(ids)):
                for tok_id in lp[j].topk(branches + 1).indices.tolist():
                    branch = tuple(ids[:j]) + (tok_id,)
                    if tok_id == ids[j] or not is_prefix(self.tok.decode(list(branch))):
                        continue
                    cands[branch] = max(before + float(lp[j, tok_id]), cands.get(branch, -1e9))
                before += float(lp[j, ids[j]])
        return [list(b) for b, _ in sorted(cands.items(), key=lambda kv: -kv[1])[:tries]]

    def _forced_logits(self, prompts: list[list[int]], seqs: list[list[list[int]]]) -> list:
        """Per prompt, the fp32 logits (len(s), vocab) predicting each token of every `s` of its `seqs`
        (teacher-forced): two packed passes for all on the lean decoder where it runs
        (`LeanLlama.forced_logits_many`), one pass per sequence through the Hugging Face modules otherwise."""
        import torch

        if self.engine == "lean" and hasattr(self.lean, "forced_logits_many"):
            return self.lean.forced_logits_many(prompts, seqs)
        out = []
        for prompt, ss in zip(prompts, seqs):
            out.append([self.model(input_ids=torch.tensor([prompt + list(ids)], device=self.device)).logits[0, len(prompt) - 1:-1].float()
                        for ids in ss])
        return out

    # -- generation --------------------------------------------------------------------------------

    def generate(self, chats: list[list[dict]], images: list | None = None,
                 max_new_tokens: int | None = None) -> list[tuple[str, int, int]]:
        """Greedy completions of chats: (text, prompt tokens, completion tokens) each, in order."""
        out = []
        for i in range(0, len(chats), self.batch_size):
            sub_images = images[i:i + self.batch_size] if images is not None else None
            out += self._generate(chats[i:i + self.batch_size], sub_images, max_new_tokens or self.max_new_tokens)
        return out

    def _generate(self, chats, images, max_new_tokens: int):
        import torch
        from transformers import LogitsProcessorList

        from ..inference.constrained import LONGEST

        if not chats:
            return []
        texts = [loading.chat_prompt(self.tok, c) for c in chats]
        if not self.vision and not self.constrained:
            return self._generate_fast(texts, max_new_tokens)
        if self.vision:
            enc = self.proc(text=texts, images=images, padding=True, return_tensors="pt")
        else:
            enc = self.tok(texts, return_tensors="pt", padding=True, add_special_tokens=False)
        enc = {k: v.to(self.device) for k, v in enc.items()}
        n = enc["input_ids"].shape[1]
        kw = {}
        if self.constrained:
            kw["logits_processor"] = LogitsProcessorList([self._dsl_processor(n)])
            max_new_tokens = max(max_new_tokens, LONGEST + 2)
        with torch.inference_mode():
            gen = self.model.generate(**enc, do_sample=False, max_new_tokens=max_new_tokens, use_cache=True,
                                      pad_token_id=self.tok.pad_token_id, eos_token_id=self.tok.eos_token_id,
                                      temperature=None, top_p=None, top_k=None, **kw)
        new = gen[:, n:]
        prompt_lens = enc["attention_mask"].sum(dim=1).tolist()
        res = []
        for row, plen in zip(new, prompt_lens):
            done = [j for j, t in enumerate(row.tolist()) if t in (self.tok.eos_token_id, self.tok.pad_token_id)]
            used = done[0] + 1 if done else len(row)
            res.append((self.tok.decode(row, skip_special_tokens=True).strip(), int(plen), int(used)))
        return res

    def _generate_fast(self, texts: list[str], max_new_tokens: int):
        """Text models: right-padded unmasked prefill + per-row decode (`inference.greedy`, or the CPU
        engine: `inference.lean` / `inference.llamacpp`), same tokens as running each prompt alone,
        1.5-3x faster than `generate` on CPU."""
        from ..inference.drafts import DSLDraft
        from ..inference.greedy import greedy_ids

        enc = self.tok(texts, add_special_tokens=False)["input_ids"]
        eos = [t for t in {self.tok.eos_token_id, self.tok.pad_token_id} if t is not None]
        if self.lean is not None:
            # drafted tokens (the DSL's forced text, coordinates from the prompt) verified several per pass
            decode = partial(self.lean.greedy_ids, drafts=[DSLDraft(self.tok, t) for t in texts])
        else:
            decode = partial(greedy_ids, self.model)
        gen = decode(enc, max_new_tokens=max_new_tokens, eos_ids=eos, pad_id=self.tok.pad_token_id)
        res = []
        for ids, g in zip(enc, gen):
            used = len(g) + (1 if len(g) < max_new_tokens else 0)
            res.append((self.tok.decode(g, skip_special_tokens=True).strip(), len(ids), used))
        return res

    def _dsl_processor(self, prompt_len: int):
        from ..inference.constrained import DSLLogitsProcessor

        if not hasattr(self, "_dsl"):
            self._dsl = DSLLogitsProcessor(self.tok, prompt_len, notes=self.notes)
        self._dsl.prompt_len = prompt_len
        return self._dsl


def _greedy_ids(model, prompts_ids, **kw):
    from ..inference.greedy import greedy_ids

    return greedy_ids(model, prompts_ids, **kw)


def _tokenizer(path: str):
    from transformers import AutoTokenizer

    return AutoTokenizer.from_pretrained(path)
