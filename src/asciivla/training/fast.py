"""`asciivla train --engine fast`: a lean LoRA training loop for CPUs (and a single GPU).

What it does differently from the Hugging Face `Trainer` path (`--engine trainer`), each measured in
`benchmarks/bench_train.py`:
- the base model runs in bf16 where the CPU has bf16 units (AMX / AVX512-BF16) or on CUDA, with the
  LoRA weights and the optimizer kept in fp32 (autocast);
- the LM head runs only at the positions whose next token is a label (the action), not over the whole
  prompt: over a 49k vocabulary that head is about a fifth of the forward FLOPs and most of the memory;
- a prompt profile without the constant system prompt (`--profile ways|slots-facts`), recorded in the
  run's meta.json and applied the same way by eval, serve, play and deploy;
- batches grouped by length (little padding), examples tokenized once up front;
- learning probes: every `--probe-every` optimizer steps, greedy decoding on a fixed set of held-out
  teacher states (val-split seeds), logged in train_log.jsonl and plotted beside the loss;
- learning from consequences (`--objective`): rows that carry a rejected action (the consequence
  columns of `asciivla dagger-collect`) add a second term to the teacher's cross-entropy:
  `unlikelihood` pushes down the rejected action's first token that differs from the teacher's
  (-log(1 - p), at a position the label loss already computes: no extra forward pass), `dpo` is
  DPO on the whole actions with reference log-probabilities computed once before the first step
  (one forward pass per pair; none for the reference at step time) plus `--sft-weight` x the
  cross-entropy. Both log the preference margin at the first differing token; DPO also its reward margin;
- the reading task (`--task reading`, docs/reading.md): instead of a dataset's actions, the entity
  lists of rasters along teacher rollouts on train-split seeds (`reading.reading_records`, in
  `--encoding`), the same chat template and completion-only loss; its probe reads held-out val states
  greedily and scores them as `asciivla probe-reading` does, against examples seen.

The run directory has the same layout as the Trainer path (adapter, meta.json, train_log.jsonl,
loss.png), plus `state.pt` (optimizer, step, data position) for exact resume and `probe.png`.
"""

from __future__ import annotations

import json
import math
import os
import random
import time
import zlib
from collections import Counter
from contextlib import nullcontext
from pathlib import Path

from ..acting import prompts, reading
from ..acting.observation import Observation, Step, observe, prompt
from ..core.errors import InputError
from ..core.jsonl import read_jsonl
from ..core.notes import NOTE_TOKENS, episode_notes, with_note
from ..core.scenes import generate_scene
from ..core.wording import reword as reword_scene
from ..data import dataset
from ..inference import hardware, loading
from ..inference.greedy import body_and_head
from . import shared

PROBE_START = shared.PROBE_START


class ResumeError(InputError, ValueError):
    """--out holds a run this one cannot go on from (other data or settings, nothing to resume): one line, exit 2."""


# --- hardware ---------------------------------------------------------------------------------------

# --- examples ---------------------------------------------------------------------------------------

def prompt_text(tok, ob: Observation, history: str, profile: str) -> str:
    """The exact text the model reads before its action (chat template with the generation prompt)."""
    return loading.chat_prompt(tok, prompt(ob, history, profile))


def completion_text(tok, action: str) -> str:
    """What follows the prompt in training: the action and the end-of-turn token."""
    return action + tok.eos_token


def keep_row(episode_id: str, step: int, later_steps: float, seed: int = 0) -> bool:
    """Whether `read_rows` keeps a row: every first step, and a fixed `later_steps` fraction of the
    rest (by a hash of the row's identity, so the same rows on every run and every machine)."""
    if step == 0 or later_steps >= 1.0:
        return True
    return zlib.crc32(f"{seed}/{episode_id}/{step}".encode()) / 2**32 < later_steps


def read_rows(data_dirs: list[Path], later_steps: float = 1.0, seed: int = 0, notes: bool = False,
              reword: int = 0) -> list[dict]:
    """Training rows of one or more datasets (their demonstrations): each step's observation rebuilt
    from the dataset's columns (instruction, raster, and the episode's earlier steps: what they output
    and the rasters they saw), so any prompt profile and history mode, frames:K included, can be built
    from it; and the label. With `later_steps` < 1 only that fraction of the rows after each episode's
    first step (`keep_row`). An episode with a step missing is refused: its history cannot be rebuilt.
    With `notes`, the label is the note of the clause the teacher's plan is on at that step, then the
    action (`core.notes`: the episode replayed from its seed and what ran). With `reword` K > 0 each
    kept row appears K more times, its instruction another training-family wording of the episode's plan
    (`wording.word_plan` variants, fixed by `seed`): the teacher's label does not depend on the words, so
    the states one collection visited meet the whole training vocabulary, never a held-out word."""
    if not 0.0 <= later_steps <= 1.0:
        raise ValueError(f"later_steps must be in [0, 1], got {later_steps}")
    if reword < 0:
        raise ValueError(f"reword must be >= 0, got {reword}")
    rows = []
    for d in data_dirs:
        episodes: dict[str, list[dict]] = {}  # in the order the dataset stores them
        for r in dataset.read_records(d, ["episode_id", "step", "seed", "regime", "instruction", "ascii", "policy_action",
                                          "action", "rejected"], demonstrations=True):
            episodes.setdefault(r["episode_id"], []).append(r)
        for eid, steps in episodes.items():
            steps.sort(key=lambda r: int(r["step"]))
            found = [int(r["step"]) for r in steps]
            if found != list(range(len(steps))):
                raise ValueError(f"{d}: episode {eid} has steps {found}, not 0..n-1: "
                                 "the history of its later steps cannot be rebuilt")
            earlier = [Step(r["ascii"], r["policy_action"]) for r in steps]  # what ran, under a shield too
            scene = generate_scene(int(steps[0]["seed"]), steps[0]["regime"]) if notes or reword else None
            said = episode_notes(scene, [r["policy_action"] for r in steps]) if notes else None
            again = [reword_scene(scene, "train", variant=1 + k + 1000 * seed).instruction for k in range(reword)]
            for i, r in enumerate(steps):
                if keep_row(eid, i, later_steps, seed):
                    label = with_note(said[i], r["action"]) if said else r["action"]
                    rejected = with_note(said[i], r["rejected"]) if said and r["rejected"] else r["rejected"]
                    for text in [r["instruction"], *again]:
                        rows.append({"obs": observe(text, r["ascii"], earlier[:i]), "action": label,
                                     "rejected": rejected})
    return rows


def encode_rows(tok, rows: list[dict], history: str, profile: str, max_length: int = 4096,
                pairs: bool = False) -> list[tuple]:
    """(token ids, number of completion tokens) per row; the completion is the last n tokens. With
    `pairs`, a third item: the rejected action's completion tokens (None for a row without one)."""
    texts = [prompt_text(tok, r["obs"], history, profile) for r in rows]
    comps = [completion_text(tok, r["action"]) for r in rows]
    p_ids = tok(texts, add_special_tokens=False)["input_ids"]
    c_ids = tok(comps, add_special_tokens=False)["input_ids"]
    rejected = [r.get("rejected") if pairs else None for r in rows]
    with_rej = [i for i, a in enumerate(rejected) if a is not None and a != rows[i]["action"]]
    r_ids = dict(zip(with_rej, tok([completion_text(tok, rejected[i]) for i in with_rej],
                                   add_special_tokens=False)["input_ids"])) if with_rej else {}
    out = []
    for i, (p, c) in enumerate(zip(p_ids, c_ids)):
        ids = (p + c)[-max_length:]
        out.append((ids, len(c), r_ids.get(i)) if pairs else (ids, len(c)))
    return out


READING_SPLIT, READING_START = "train", 0  # the reading task's examples: train-split seeds from index 0


def reading_examples(cfg, tok, encoding: str) -> tuple[list[tuple], dict]:
    """The reading task's tokenized examples, (ids as an int32 array, completion length) each, and what
    meta.json records of them: `--reading-examples` states along teacher rollouts on train-split seeds
    (`reading.reading_states`: deterministic, so a resumed run regenerates the same list), their reading
    prompts in `encoding` under the chat template and their ground-truth readings plus end-of-turn as the
    completion (`reading.reading_records`), and the sha256 of those records. An example longer than
    `--max-length` is refused: cutting a reading prompt cuts away part of the image."""
    import hashlib

    import numpy as np

    from ..core.errors import InputError

    n = cfg.reading_examples if cfg.reading_examples is not None else shared.READING_EXAMPLES
    records = reading.reading_records(reading.reading_states(READING_SPLIT, n, READING_START), encoding)
    texts = [loading.chat_prompt(tok, r["prompt"]) for r in records]
    comps = [completion_text(tok, r["completion"][0]["content"]) for r in records]
    p_ids = tok(texts, add_special_tokens=False)["input_ids"]
    c_ids = tok(comps, add_special_tokens=False)["input_ids"]
    long = [len(p) + len(c) for p, c in zip(p_ids, c_ids) if len(p) + len(c) > cfg.max_length]
    if long:
        raise InputError(f"--encoding {encoding}: {len(long)} of {n} reading examples are longer than --max-length "
                         f"{cfg.max_length} (up to {max(long)} tokens); raise --max-length (a cut prompt loses part of "
                         "the image)")
    digest = hashlib.sha256(json.dumps(records, sort_keys=True).encode()).hexdigest()
    examples = [(np.asarray(p + c, dtype=np.int32), len(c)) for p, c in zip(p_ids, c_ids)]
    return examples, {"split": READING_SPLIT, "start": READING_START, "examples": n, "encoding": encoding,
                      "records_sha256": digest}


def first_divergence(chosen, rejected) -> int | None:
    """Index of the first token where two completions differ (None when one is a prefix of the other)."""
    for k, (a, b) in enumerate(zip(chosen, rejected)):
        if int(a) != int(b):
            return k
    return None


def length_grouped_batches(lengths: list[int], batch_size: int, seed: int, group: int = 32,
                           max_tokens: int | None = None) -> list[list[int]]:
    """Shuffled batches of similar-length examples: shuffle, sort within windows of group*batch, cut.

    With `max_tokens`, a batch also stops growing once its padded size (examples x longest) would
    pass it: activations take ~1.3 MB per token for smollm2-135m, so eight of the longest prompts
    (1,200+ tokens) in one batch took 19 GB and got a run OOM-killed."""
    rng = random.Random(seed)
    order = list(range(len(lengths)))
    rng.shuffle(order)
    batches = []
    w = batch_size * group
    for i in range(0, len(order), w):
        win = sorted(order[i:i + w], key=lambda k: lengths[k])
        cur: list[int] = []
        for k in win:
            longest = max(lengths[k], max((lengths[j] for j in cur), default=0))
            if cur and (len(cur) >= batch_size or (max_tokens and (len(cur) + 1) * longest > max_tokens)):
                batches.append(cur)
                cur = []
            cur.append(k)
        if cur:
            batches.append(cur)
    rng.shuffle(batches)
    return batches


def collate(examples: list[tuple], pad_id: int, multiple: int = 32):
    """Right-padded ids, attention mask, and (row, position, target) of every label token.

    The padded length is rounded up to `multiple`: with a new shape at every step the CPU allocator
    and oneDNN's kernel cache grew without bound (a run was OOM-killed at 24 GB); a few dozen shapes
    keep memory flat, and the extra pads cost nothing in exactness (causal, right-padded)."""
    import torch

    n = max(len(e[0]) for e in examples)
    n = -(-n // multiple) * multiple
    ids = torch.full((len(examples), n), pad_id, dtype=torch.long)
    mask = torch.zeros((len(examples), n), dtype=torch.long)
    rows, pos, tgt = [], [], []
    for k, (x, nc, *_) in enumerate(examples):
        ids[k, :len(x)] = torch.as_tensor(x, dtype=torch.long)
        mask[k, :len(x)] = 1
        for j in range(len(x) - nc, len(x)):
            rows.append(k)
            pos.append(j - 1)  # the hidden state at j-1 predicts token j
            tgt.append(int(x[j]))
    return ids, mask, torch.tensor(rows), torch.tensor(pos), torch.tensor(tgt)


def rss_gb() -> float:
    """Resident memory of this process in GiB (Linux), else 0."""
    try:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**30
    except (OSError, ValueError, IndexError):
        return 0.0


def release_memory() -> None:
    """Hand freed heap pages back to the OS (glibc keeps them after large, varied allocations)."""
    import ctypes
    import gc

    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


# --- model ------------------------------------------------------------------------------------------

def label_loss(model, ids, mask, rows, pos, tgt, autocast_dtype):
    """Mean cross-entropy over label tokens, computing logits at those positions only.

    The batch is right-padded, so under causal attention no real token ever sees a pad: the mask can
    be left out, which keeps attention on the fused causal kernel (a padding mask forces a slower
    masked path, ~1.5x on the forward pass here). `mask` only documents the real lengths."""
    import torch
    import torch.nn.functional as F

    body, head = body_and_head(model)
    ctx = torch.autocast(ids.device.type, dtype=autocast_dtype) if autocast_dtype is not None else nullcontext()
    with ctx:
        h = body(input_ids=ids).last_hidden_state
        logits = head(h[rows, pos])
    return F.cross_entropy(logits.float(), tgt)


OBJECTIVES = ("sft", "unlikelihood", "dpo")


def divergence_index(examples: list[tuple]) -> tuple[list[int], list[int], list[int], list[int]]:
    """For the examples with a rejected completion that differs from the label: (example, position of
    the hidden state that predicts the first differing token, the label's token there, the rejected
    one's). The position is one the label loss already reads (the prompt and the shared prefix agree)."""
    rows, pos, good, bad = [], [], [], []
    for k, (x, nc, *rest) in enumerate(examples):
        rej = rest[0] if rest else None
        if rej is None:
            continue
        chosen = x[len(x) - nc:]
        d = first_divergence(chosen, rej)
        if d is None:
            continue
        rows.append(k)
        pos.append(len(x) - nc + d - 1)
        good.append(int(chosen[d]))
        bad.append(int(rej[d]))
    return rows, pos, good, bad


def rejected_examples(examples: list[tuple]) -> tuple[list[int], list[tuple]]:
    """(indices into `examples`, examples whose completion is the rejected action) for every pair."""
    idx, out = [], []
    for k, (x, nc, *rest) in enumerate(examples):
        rej = rest[0] if rest else None
        if rej is None or first_divergence(x[len(x) - nc:], rej) is None:
            continue
        idx.append(k)
        out.append((list(x[:len(x) - nc]) + list(rej), len(rej)))
    return idx, out


def _completion_logps(model, examples: list[tuple], pad_id: int, autocast_dtype, device: str):
    """(log-probability of every completion token, its example's row), in example then position order (one
    forward pass over the batch)."""
    import torch

    ids, mask, rows, pos, tgt = collate(examples, pad_id)
    body, head = body_and_head(model)
    ctx = torch.autocast(ids.device.type, dtype=autocast_dtype) if autocast_dtype is not None else nullcontext()
    with ctx:
        h = body(input_ids=ids.to(device)).last_hidden_state
        logits = head(h[rows, pos])
    return torch.log_softmax(logits.float(), dim=-1).gather(1, tgt.to(device)[:, None])[:, 0], rows


def sequence_logps(model, examples: list[tuple], pad_id: int, autocast_dtype, device: str):
    """Sum of log-probabilities of each example's completion tokens (one forward pass over the batch)."""
    import torch

    lp, rows = _completion_logps(model, examples, pad_id, autocast_dtype, device)
    return torch.zeros(len(examples), device=lp.device).index_add(0, rows.to(lp.device), lp)


def token_logps(model, examples: list[tuple], pad_id: int, autocast_dtype, device: str) -> list[list[float]]:
    """The log-probability of each completion token of each example, in order (no gradients kept)."""
    import torch

    with torch.no_grad():
        lp, rows = _completion_logps(model, examples, pad_id, autocast_dtype, device)
    counts = torch.bincount(rows, minlength=len(examples)).tolist()
    return [part.tolist() for part in torch.split(lp.cpu(), counts)]


def reference_logps(model, examples: list[tuple], pad_id: int, autocast_dtype, device: str,
                    batch_size: int = 8) -> dict[int, tuple[float, float]]:
    """DPO's reference: (log p(label), log p(rejected)) of every pair under the model as it starts, by
    example index, computed once (no gradients) so that no step runs the reference model."""
    import torch

    idx, rej = rejected_examples(examples)
    out: dict[int, tuple[float, float]] = {}
    with torch.no_grad():
        for i in range(0, len(idx), batch_size):
            chunk = idx[i:i + batch_size]
            good = sequence_logps(model, [examples[k] for k in chunk], pad_id, autocast_dtype, device)
            bad = sequence_logps(model, rej[i:i + batch_size], pad_id, autocast_dtype, device)
            for k, g, b in zip(chunk, good.tolist(), bad.tolist()):
                out[k] = (g, b)
    return out


def objective_loss(model, batch: list[tuple], pad_id: int, autocast_dtype, device: str, cfg,
                   ref: list[tuple[float, float] | None] | None = None):
    """The loss of one batch under `cfg.objective`, and what it logs (each term, the margins).

    sft: cross-entropy on the label tokens. unlikelihood: that plus `cfg.ul_weight` x the mean of
    -log(1 - p(rejected token)) at each pair's first differing token. dpo: `cfg.sft_weight` x that
    cross-entropy plus the mean DPO loss -log sigmoid(beta (log-ratio of the label - log-ratio of the
    rejected)) over the pairs, `ref` holding each example's reference log-probs (None: no pair)."""
    import torch
    import torch.nn.functional as F

    ids, mask, rows, pos, tgt = collate(batch, pad_id)
    d_rows, d_pos, d_good, d_bad = divergence_index(batch)
    body, head = body_and_head(model)
    ctx = torch.autocast(ids.device.type, dtype=autocast_dtype) if autocast_dtype is not None else nullcontext()
    n_lab = len(rows)
    with ctx:
        h = body(input_ids=ids.to(device)).last_hidden_state
        logits = head(h[torch.cat([rows, torch.tensor(d_rows, dtype=torch.long)]),
                        torch.cat([pos, torch.tensor(d_pos, dtype=torch.long)])]).float()
    ce = F.cross_entropy(logits[:n_lab], tgt.to(device))
    logs = {"loss_sft": ce.item(), "pairs": len(d_rows)}
    total = ce
    if d_rows:
        lp = torch.log_softmax(logits[n_lab:], dim=-1)
        good, bad = torch.tensor(d_good, device=lp.device), torch.tensor(d_bad, device=lp.device)
        lp_good = lp.gather(1, good[:, None])[:, 0]
        lp_bad = lp.gather(1, bad[:, None])[:, 0]
        logs["margin"] = (lp_good - lp_bad).mean().item()  # the token where label and rejected part
        logs["p_rejected"] = lp_bad.exp().mean().item()
    if cfg.objective == "unlikelihood" and d_rows:
        ul = -torch.log1p(-lp_bad.exp().clamp(max=1 - 1e-6)).mean()
        logs["loss_ul"] = ul.item()
        total = ce + cfg.ul_weight * ul
    elif cfg.objective == "dpo":
        idx, rej = rejected_examples(batch)
        if idx:
            lp_rej = sequence_logps(model, rej, pad_id, autocast_dtype, device)
            lp_lab = torch.zeros(len(batch), device=logits.device).index_add(
                0, rows.to(logits.device), torch.log_softmax(logits[:n_lab], dim=-1).gather(1, tgt.to(device)[:, None])[:, 0])
            refs = torch.tensor([ref[k] for k in idx], device=logits.device)
            z = cfg.dpo_beta * ((lp_lab[idx] - refs[:, 0]) - (lp_rej - refs[:, 1]))
            dpo = -F.logsigmoid(z).mean()
            logs["loss_dpo"] = dpo.item()
            logs["reward_margin"] = (z / cfg.dpo_beta).mean().item()
            logs["pref_acc"] = (z > 0).float().mean().item()
            total = cfg.sft_weight * ce + dpo
        else:
            total = cfg.sft_weight * ce
    return total, logs


# --- probes -----------------------------------------------------------------------------------------

PROFILE_TEACHER = {"ways": "ways", "slots-facts": "via"}  # the teacher whose labels a profile's probe compares with

def probe_states(n: int = 300, start: int = PROBE_START, teacher: str = "astar") -> list[dict]:
    """A fixed set of >= n held-out teacher states: every step of teacher episodes on val seeds (the split every choice is made on),
    regimes in turn (reachable episodes give several states each, unreachable ones one). `teacher`: the
    one whose labels the profile's data holds (`PROFILE_TEACHER`)."""
    from ..acting.policy import teacher_policy
    from ..acting.rollout import EpisodeSpec, run_episodes
    from ..core.splits import split_seed

    regimes = ("simple", "complex", "blocked", "narrow", "undefined")
    states: list[dict] = []
    i = 0
    while len(states) < n:
        specs = [EpisodeSpec(regimes[k % 5], split_seed("val", start + k)) for k in range(i, i + 20)]
        i += 20
        for log in run_episodes(teacher_policy(teacher), specs, batch_size=20):
            states += [{"obs": ob, "action": st.action} for st, ob in zip(log.steps, log.observations())]
    return states[:max(n, 0)] if len(states) > n else states


def reading_probe(n: int, tok, encoding: str, start: int = PROBE_START) -> tuple[list[str], list]:
    """The reading task's probe: the chat-templated reading prompts (in `encoding`) of `n` held-out
    states (`reading.reading_states` on val seeds from index `start`; `asciivla probe-reading --split val
    --start 500000000` reads the same states) and their ground-truth readings."""
    states = reading.reading_states("val", n, start)
    return ([loading.chat_prompt(tok, reading.reading_prompt(s.raster, encoding)) for s in states],
            [reading.truth_reading(s.scene, s.state) for s in states])


READING_RATES = ("entity_share", "near_share", "gripper_share", "objects_share", "targets_share", "colour_accuracy",
                 "obstacle_iou_median", "obstacle_iou_good", "perfect")
READING_COUNTS = ("entities", "found", "near", "missing", "extra", "obstacles", "obstacles_missing", "obstacles_extra")


def reading_probe_metrics(preds: list[str], truths: list) -> dict:
    """The reading probe's log fields: each text parsed (`reading.parse_reading`) and scored against its
    truth (`reading.score_reading`), summed by `reading.aggregate`: probe/n, the rates (entity share within
    one raster cell, per kind, colour accuracy, obstacle IoU median, share of obstacles read to IoU >= 0.8,
    perfect share; None where there was nothing to count) and the counts of misses and made-up entries."""
    a = reading.aggregate([reading.score_reading(reading.parse_reading(p), t) for p, t in zip(preds, truths)])
    return {"probe/n": a["states"], **{f"probe/{k}": None if a[k] is None else round(a[k], 4) for k in READING_RATES},
            **{f"probe/{k}": a[k] for k in READING_COUNTS}}


def probe_metrics(preds: list[str], states: list[dict]) -> dict:
    """Action-type accuracy, MOVE coordinate error (grid cells), grip and UNREACHABLE-subtype accuracy;
    and two closed-loop proxies the per-state scores hide: the share of predicted MOVEs that the
    simulator says would collide from the probe state (states that carry their scene), and false
    UNREACHABLE on first steps of reachable episodes (where an episode's feasibility is judged)."""
    import numpy as np

    from ..core import dsl, sim

    c = Counter()  # counts by name; move_err holds the MOVE coordinate errors
    move_err = []
    for p, s in zip(preds, states):
        want = dsl.parse(s["action"])
        got, _ = dsl.try_parse(p)
        c["invalid"] += got is None
        c["kind_ok"] += got is not None and type(got) is type(want)
        said_unr = isinstance(got, dsl.Unreachable)
        ob = s.get("obs")
        if isinstance(want, dsl.Unreachable):
            c["unr_n"] += 1
            c["unr_ok"] += got == want
            c["detected"] += said_unr
        else:
            c["false_unr"] += said_unr
            if ob is not None and not ob.actions:  # a first step of a reachable episode
                c["first_n"] += 1
                c["first_unr"] += said_unr
        if isinstance(got, dsl.Move) and ob is not None and ob.scene is not None and ob.state is not None:
            c["moves_run"] += 1
            c["moves_hit"] += sim.step(ob.scene, ob.state, got)[1].outcome == sim.Outcome.COLLISION
        if isinstance(want, dsl.Move):
            if isinstance(got, dsl.Move):
                move_err.append(math.hypot(got.x - want.x, got.y - want.y))
            else:
                c["move_nonmove"] += 1
        elif isinstance(want, dsl.Grip):
            c["grip_n"] += 1
            c["grip_ok"] += got == want
    n = len(states)
    e = np.array(move_err) if move_err else np.array([float("nan")])
    nan_none = lambda v: None if v != v else round(float(v), 3)  # noqa: E731 (JSON has no NaN)
    share = lambda k, of: round(c[k] / of, 4) if of else None  # noqa: E731
    return {
        "probe/n": n,
        "probe/type_acc": share("kind_ok", n),
        "probe/invalid": share("invalid", n),
        "probe/move_err_median": nan_none(float(np.median(e))),
        "probe/move_err_p90": nan_none(float(np.percentile(e, 90))),
        "probe/move_within2": round(float((e <= 2).mean()), 4) if move_err else None,
        "probe/move_nonmove": share("move_nonmove", len(move_err) + c["move_nonmove"]),
        "probe/grip_acc": share("grip_ok", c["grip_n"]),
        "probe/unreachable_acc": share("unr_ok", c["unr_n"]),
        "probe/detect": share("detected", c["unr_n"]),
        "probe/false_unreachable": share("false_unr", n - c["unr_n"]),
        "probe/first_false_unreachable": share("first_unr", c["first_n"]),
        "probe/move_collides": share("moves_hit", c["moves_run"]),
    }


def plot_run(out: Path) -> None:
    """loss.png (loss per optimizer step, as the Trainer path draws it), probe.png (probe curves and the loss
    against examples seen) where the run probed (a reading run's: `plot_reading`), preference.png where it
    trained on rejected actions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..core.jsonl import read_jsonl

    rows = read_jsonl(out / "train_log.jsonl")
    steps = [r for r in rows if "loss" in r]
    probes = [r for r in rows if "probe/n" in r]
    pref = [r for r in steps if "margin" in r]
    if pref:
        plot_preference(pref, out / "preference.png")
    if not probes:  # loss.png: loss per optimizer step, drawn as the Trainer path draws it (one x-axis for both)
        shared.plot_losses(out)
        return
    if "probe/entity_share" in probes[-1]:  # a reading run's probe
        plot_reading(steps, probes, out / "probe.png")
        shared.plot_losses(out)
        return
    fig, axes = plt.subplots(1, 3 if probes else 1, figsize=(13 if probes else 6, 3.5), squeeze=False)
    ax = axes[0][0]
    if steps:
        ax.plot([r["examples"] for r in steps], [r["loss"] for r in steps], lw=0.6, alpha=0.5)
        k = 20
        if len(steps) > k:
            sm = [sum(r["loss"] for r in steps[i - k:i]) / k for i in range(k, len(steps) + 1)]
            ax.plot([r["examples"] for r in steps[k - 1:]], sm, lw=1.5)
    ax.set(xlabel="examples seen", ylabel="loss (action tokens)", yscale="log", title="training loss")
    ax.grid(alpha=0.3)
    if probes:
        x = [r["examples"] for r in probes]
        ax = axes[0][1]
        for key, lab in (("probe/move_err_median", "median"), ("probe/move_err_p90", "p90")):
            ax.plot(x, [r[key] if r[key] is not None else float("nan") for r in probes], marker="o", label=lab)
        ax.axhline(2, color="k", lw=0.8, ls="--")
        ax.set(xlabel="examples seen", ylabel="MOVE error (grid cells)", yscale="log", title="held-out MOVE error")
        ax.legend()
        ax.grid(alpha=0.3)
        ax = axes[0][2]
        for key, lab in (("probe/type_acc", "action type"), ("probe/grip_acc", "grip"),
                         ("probe/unreachable_acc", "UNREACHABLE subtype"), ("probe/move_within2", "MOVE within 2 cells"),
                         ("probe/detect", "UNREACHABLE detected"), ("probe/false_unreachable", "false UNREACHABLE"),
                         ("probe/first_false_unreachable", "false UNREACHABLE, first steps"),
                         ("probe/move_collides", "predicted MOVE collides")):
            ax.plot(x, [r[key] if r.get(key) is not None else float("nan") for r in probes], marker="o", label=lab)
        ax.set(xlabel="examples seen", ylabel="accuracy", ylim=(0, 1.02), title="held-out accuracy")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / ("probe.png" if probes else "loss.png"), dpi=100)
    plt.close(fig)
    shared.plot_losses(out)  # loss per optimizer step, as the Trainer path draws it


def plot_reading(steps: list[dict], probes: list[dict], path: Path) -> None:
    """probe.png of a reading run (`--task reading`), the learning curve: the training loss, and the held-out
    reading scores (`reading_probe_metrics`) against examples seen: entities (all, per kind, colour
    accuracy) and obstacles (IoU median, share read to IoU >= 0.8) with the share of perfect readings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.5))
    ax = axes[0]
    ax.plot([r["examples"] for r in steps], [r["loss"] for r in steps], lw=0.8)
    ax.set(xlabel="examples seen", ylabel="loss (reading tokens)", yscale="log", title="training loss")
    x = [r["examples"] for r in probes]
    panels = ((axes[1], "held-out entities (within one raster cell)",
               (("entity_share", "all entities"), ("gripper_share", "gripper"), ("objects_share", "objects"),
                ("targets_share", "targets"), ("colour_accuracy", "colour, where placed right"))),
              (axes[2], "held-out obstacles and readings",
               (("obstacle_iou_median", "obstacle IoU, median"), ("obstacle_iou_good", "obstacles IoU >= 0.8"),
                ("perfect", "perfect readings"))))
    for ax, title, keys in panels:
        for key, lab in keys:
            ax.plot(x, [r.get(f"probe/{key}") if r.get(f"probe/{key}") is not None else float("nan") for r in probes],
                    marker="o", label=lab)
        ax.set(xlabel="examples seen", ylabel="share", ylim=(0, 1.02), title=title)
        ax.legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_preference(rows: list[dict], path: Path, k: int = 10) -> None:
    """preference.png of a run with `--objective unlikelihood|dpo`: each loss term, and the margins
    (label over rejected at their first differing token; DPO's reward margin), smoothed over `k` steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def smooth(key):
        xs = [r["examples"] for r in rows if key in r]
        ys = [r[key] for r in rows if key in r]
        if len(ys) > k:
            return xs[k - 1:], [sum(ys[i - k:i]) / k for i in range(k, len(ys) + 1)]
        return xs, ys

    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    for key in ("loss", "loss_sft", "loss_ul", "loss_dpo"):
        if any(key in r for r in rows):
            axes[0].plot(*smooth(key), label=key)
    axes[0].set(xlabel="examples seen", ylabel="loss", yscale="log", title=f"losses ({k}-step mean)")
    for key, lab in (("margin", "log p(label) - log p(rejected), first differing token"),
                     ("reward_margin", "DPO reward margin (log-ratios, label - rejected)")):
        if any(key in r for r in rows):
            axes[1].plot(*smooth(key), label=lab)
    axes[1].axhline(0, color="k", lw=0.8)
    axes[1].set(xlabel="examples seen", ylabel="nats", title="preference margins")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# --- the loop ---------------------------------------------------------------------------------------

def _adapter_files(model, tok, out: Path, meta: dict) -> None:
    tmp = out.with_name(out.name + ".saving")
    import shutil

    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    model.save_pretrained(str(tmp))
    tok.save_pretrained(str(tmp))
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2, default=str) + "\n")
    for f in tmp.iterdir():
        os.replace(f, out / f.name)
    tmp.rmdir()


def lr_at(cfg, total: int, s: int, restarts: tuple[int, ...] = ()) -> float:
    """The learning rate of optimizer step `s` of `total`: linear warmup, then constant or cosine to 10 %;
    after each of `restarts` (steps where the optimizer began again without its moments, --resume-adapter)
    the same linear warmup again, over that schedule."""
    since = [s - r for r in restarts if r <= s]
    if since and min(since) < cfg.warmup_steps:
        return lr_at(cfg, total, s) * (min(since) + 1) / cfg.warmup_steps
    if s < cfg.warmup_steps:
        return cfg.lr * (s + 1) / cfg.warmup_steps
    if cfg.schedule == "constant":
        return cfg.lr
    frac = (s - cfg.warmup_steps) / max(1, total - cfg.warmup_steps)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, frac))))


def _lora_model(cfg, base_path: str, dtype, device: str):
    """The tokenizer and the base model with its LoRA adapter (`--init-adapter`'s, else a fresh one over
    `--target-modules`); the trainable LoRA weights are fp32 whatever the base dtype."""
    import torch

    model, tok = loading.load_base(base_path, False, dtype)  # the one loader (tokenizer with a pad token)
    model = model.to(device)
    torch.manual_seed(cfg.seed)  # here, not earlier: building a model preset on first use draws random numbers
    model = shared.with_lora(model, cfg)
    for p in model.parameters():
        if p.requires_grad and p.dtype != torch.float32:
            p.data = p.data.float()  # LoRA weights and their optimizer state stay fp32
    return tok, model


def _batches(cfg, tok, data_dirs: list[Path], history: str, profile: str):
    """The tokenized examples (ids as int32 arrays, completion length) and the run's batches of example
    indices: length-grouped, one shuffle per epoch, cut to a fractional `--epochs`."""
    import numpy as np

    rows = read_rows(data_dirs, cfg.later_steps, cfg.seed, notes=getattr(cfg, "notes", False),
                     reword=int(getattr(cfg, "reword", 0) or 0))
    pairs = cfg.objective != "sft"
    if pairs and not any(r["rejected"] for r in rows):
        raise ValueError(f"--objective {cfg.objective} needs rows with a rejected action (the consequence columns of "
                         "`asciivla dagger-collect`); none of the data has one")
    examples = [(np.asarray(e[0], dtype=np.int32), *e[1:]) for e in encode_rows(tok, rows, history, profile, cfg.max_length, pairs)]
    del rows
    release_memory()  # the tokenizer's Python lists were several GB for 64k examples
    return examples, epoch_batches(cfg, examples)


def epoch_batches(cfg, examples: list[tuple]) -> list[list[int]]:
    """The run's batches of example indices: length-grouped, one shuffle per epoch, cut to a fractional `--epochs`."""
    lengths = [len(e[0]) for e in examples]
    epochs = max(1, math.ceil(cfg.epochs))
    batches = []
    for e in range(epochs):
        batches += length_grouped_batches(lengths, cfg.batch_size, cfg.seed + e, max_tokens=cfg.max_batch_tokens or None)
    if cfg.epochs < epochs:
        batches = batches[:int(len(batches) / epochs * cfg.epochs)]
    return batches


def _optimizer_step(model, opt, params, batch, pad_id: int, lr: float, device: str, autocast, cfg=None,
                    ref=None) -> tuple[float, int, dict]:
    """One optimizer step on one batch at learning rate `lr`: (its loss, its unpadded tokens, the
    objective's log terms; none for sft, whose loss is the label loss alone)."""
    import torch

    for g in opt.param_groups:
        g["lr"] = lr
    if cfg is None or cfg.objective == "sft":
        ids, mask, rows, pos, tgt = collate(batch, pad_id)
        loss_t, logs = label_loss(model, ids.to(device), mask.to(device), rows, pos, tgt.to(device), autocast), {}
        tokens = int(mask.sum())
    else:
        loss_t, logs = objective_loss(model, batch, pad_id, autocast, device, cfg, ref)
        tokens = sum(len(e[0]) for e in batch)
    loss_t.backward()
    loss_v = loss_t.item()
    torch.nn.utils.clip_grad_norm_(params, 1.0)
    opt.step()
    opt.zero_grad(set_to_none=True)
    return loss_v, tokens, logs


# What a resumed run must share with the run it continues (a longer --max-steps or --max-minutes may differ)
RESUME_KEYS = ("model", "profile", "history", "objective", "ul_weight", "dpo_beta", "sft_weight", "batch_size", "lr",
               "warmup_steps", "schedule", "seed", "later_steps", "max_length", "max_batch_tokens", "epochs", "lora_r",
               "lora_alpha", "lora_dropout", "target_modules", "init_adapter", "dtype")


def resume_fingerprint(meta: dict) -> str:
    """sha256 over the settings of `RESUME_KEYS` and the manifests of every dataset trained on; for the
    reading task also over its examples (meta.json's `reading`: split, start, count, encoding and the
    sha256 of the generated records), an act run's fingerprint being what it was before the task existed;
    and whether the run writes notes (`--notes`) and re-words its data (`--reword`)."""
    import hashlib

    what = {"data": meta.get("data_manifests"), "config": {k: meta["config"].get(k) for k in RESUME_KEYS}}
    if meta.get("task", "act") != "act":
        what["reading"] = meta.get("reading")
    if meta["config"].get("notes"):  # only where on: a run without notes keeps the fingerprint it had before them
        what["notes"] = True
    if meta["config"].get("reword"):  # likewise
        what["reword"] = int(meta["config"]["reword"])
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()


class _Checkpointer:
    """The run directory's adapter, meta.json and `state.pt` (optimizer, step, examples seen, seconds,
    RNG): `resume` picks a run up where its last save left it, `save` writes all of it atomically."""

    def __init__(self, out: Path, model, tok, opt, meta: dict, n_batches: int, profile: str, keep_state: bool):
        self.out, self.model, self.tok, self.opt, self.meta = out, model, tok, opt, meta
        self.n_batches, self.profile, self.keep_state = n_batches, profile, keep_state
        self.state_path = out / "state.pt"
        self.log_path = out / "train_log.jsonl"

    def resume(self, fresh: bool, from_adapter: bool = False) -> tuple[int, int, float]:
        """(step, examples seen, seconds trained before) of the run in `out`: zeros for a new run (whose
        old log and probe readings are removed); an earlier run over other data or
        another profile is refused. `from_adapter` (--resume-adapter): where there is no state.pt, go on
        from the adapter and meta.json at the step meta.json records, with fresh optimizer moments
        (`restarts` in meta.json lists those steps; the learning rate is warmed up again from each)."""
        import torch

        if from_adapter and not fresh and not self.state_path.exists():
            return self._resume_adapter(self.out / "meta.json")
        if not self.state_path.exists() or fresh:
            for old in (self.log_path, self.out / PROBE_READINGS):
                if old.exists():
                    old.unlink()
            return 0, 0, 0.0
        st = torch.load(self.state_path, weights_only=False)
        if st["n_batches"] != self.n_batches or st["profile"] != self.profile \
                or st.get("objective", "sft") != self.meta["config"].get("objective", "sft") \
                or st.get("fingerprint", resume_fingerprint(self.meta)) != resume_fingerprint(self.meta):
            raise ResumeError(f"{self.out} holds a run over other data or with other settings (the dataset manifests "
                              f"and {', '.join(RESUME_KEYS)} must match); use another --out or --fresh")
        from peft import set_peft_model_state_dict
        from safetensors.torch import load_file

        set_peft_model_state_dict(self.model, load_file(str(self.out / "adapter_model.safetensors")))
        self.opt.load_state_dict(st["optimizer"])
        if "rng" in st:  # LoRA dropout continues the same random stream
            torch.set_rng_state(st["rng"])
        self._keep_restarts()
        shared.trim_log(self.out, st["step"])
        shared.trim_log(self.out, st["step"], PROBE_READINGS)
        print(f"resuming at step {st['step']} ({st['seen']} examples)", flush=True)
        return st["step"], st["seen"], st["seconds"]

    def _resume_adapter(self, old_meta: Path) -> tuple[int, int, float]:
        """--resume-adapter where `out` holds an adapter and meta.json but no optimizer state (a landed run):
        the same settings are required, the adapter and logs are kept, AdamW starts with fresh moments."""
        from peft import set_peft_model_state_dict
        from safetensors.torch import load_file

        adapter = self.out / "adapter_model.safetensors"
        if not adapter.exists() or not old_meta.exists():
            raise ResumeError(f"--resume-adapter: {self.out} holds no adapter_model.safetensors and meta.json to go on from")
        m = json.loads(old_meta.read_text())
        if "examples_seen" not in m or resume_fingerprint(m) != resume_fingerprint(self.meta):
            raise ResumeError(f"--resume-adapter: {self.out} holds a run over other data or with other settings (the "
                              f"dataset manifests and {', '.join(RESUME_KEYS)} must match); use another --out")
        if m["step"] > self.n_batches:
            raise ResumeError(f"--resume-adapter: {self.out} is at step {m['step']}, past this run's {self.n_batches} batches")
        set_peft_model_state_dict(self.model, load_file(str(adapter)))
        shared.trim_log(self.out, m["step"])
        shared.trim_log(self.out, m["step"], PROBE_READINGS)
        self._keep_restarts()
        if m["step"] not in self.meta["restarts"]:
            self.meta["restarts"].append(m["step"])
        print(f"resuming from the adapter at step {m['step']} ({m['examples_seen']} examples) with fresh optimizer "
              f"moments: no state.pt in {self.out}", flush=True)
        return m["step"], m["examples_seen"], m.get("train_seconds", 0.0)

    def _keep_restarts(self) -> None:
        """A resumed run keeps the steps where it went on without optimizer state (meta.json's `restarts`)."""
        old = self.out / "meta.json"
        self.meta["restarts"] = list(json.loads(old.read_text()).get("restarts", [])) if old.exists() else []

    def log(self, row: dict) -> None:
        with open(self.log_path, "a") as f:
            f.write(json.dumps(row) + "\n")

    def save(self, step: int, seen: int, seconds: float, final: bool = False) -> None:
        """The adapter and meta (always), the resume state (unless a finished run keeps none), the plots."""
        import torch

        m = {**self.meta, "step": step, "examples_seen": seen, "train_seconds": round(seconds, 1)}
        _adapter_files(self.model, self.tok, self.out, m)
        if not final or self.keep_state:
            tmp = self.state_path.with_suffix(".tmp")
            torch.save({"step": step, "seen": seen, "optimizer": self.opt.state_dict(), "n_batches": self.n_batches,
                        "profile": self.profile, "seconds": m["train_seconds"], "rng": torch.get_rng_state(),
                        "objective": self.meta["config"].get("objective", "sft"),
                        "fingerprint": resume_fingerprint(self.meta)}, tmp)
            os.replace(tmp, self.state_path)
        elif self.state_path.exists():
            self.state_path.unlink()  # a finished run without --keep-state leaves no resume state behind
        plot_run(self.out)


PROBE_READINGS = "probe_readings.jsonl"  # a reading run's probe readings, every probe's, beside train_log.jsonl


class _Prober:
    """Greedy decoding on the fixed held-out probe prompts (`texts`), up to `max_new_tokens` each, scored by
    `score(texts decoded)` (`probe_metrics` of the act task's states, `reading_probe_metrics` of the reading
    task's truths); each probe is logged and printed once. With `dump` (the reading task's), every probe's
    texts are kept in `probe_readings.jsonl` (`PROBE_READINGS`), one row per state (`dump(texts)`'s rows with
    the step and examples seen): the readings behind every point of the run's curve. A probe at a step that
    the file already holds (a run resumed at its last probe) replaces those rows."""

    def __init__(self, model, tok, texts: list[str], score, autocast, ckpt: _Checkpointer, max_new_tokens: int = 12,
                 dump=None):
        self.model, self.tok, self.texts, self.score = model, tok, texts, score
        self.autocast, self.ckpt, self.max_new_tokens, self.dump = autocast, ckpt, max_new_tokens, dump

    def __bool__(self) -> bool:
        return bool(self.texts)

    def __call__(self, step: int, seen: int) -> None:
        from ..inference.greedy import greedy_texts

        self.model.eval()
        t = time.perf_counter()
        preds = greedy_texts(self.model, self.tok, self.texts, max_new_tokens=self.max_new_tokens,
                             autocast_dtype=self.autocast)
        m = self.score(preds)
        m["probe/seconds"] = round(time.perf_counter() - t, 1)
        if self.dump is not None:
            path = self.ckpt.out / PROBE_READINGS
            earlier = [r for r in read_jsonl(path) if r["step"] != step] if path.exists() else []
            with open(path.with_suffix(".tmp"), "w") as f:
                f.writelines(json.dumps(r) + "\n" for r in earlier)
                for i, row in enumerate(self.dump(preds)):
                    f.write(json.dumps({"step": step, "examples": seen, "i": i, **row}) + "\n")
            os.replace(path.with_suffix(".tmp"), path)
        self.model.train()
        self.ckpt.log({"step": step, "examples": seen, **m})
        print(json.dumps({"step": step, "examples": seen, **m}), flush=True)


def _reference(model, tok, examples, used: list[int], autocast, device: str, out: Path, batch_size: int) -> dict:
    """DPO's reference log-probs by example index: computed with the starting weights and kept in
    `out/reference_logps.json`, so that a resumed run reads them instead of recomputing them from
    weights that have moved."""
    path = out / "reference_logps.json"
    key = zlib.crc32(b"".join(examples[i][0].tobytes() + str(list(examples[i][2] or [])).encode() + str(i).encode()
                              for i in used))
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("examples_crc") == key:
            return {int(k): tuple(v) for k, v in saved["logps"].items()}
    t = time.perf_counter()
    model.eval()
    by_len = sorted(used, key=lambda i: len(examples[i][0]))  # little padding per batch
    sub = reference_logps(model, [examples[i] for i in by_len], tok.pad_token_id, autocast, device, batch_size)
    ref = {by_len[k]: v for k, v in sub.items()}
    model.train()
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"examples_crc": key, "logps": {str(k): v for k, v in ref.items()}}))
    os.replace(tmp, path)
    print(f"reference log-probs of {len(ref)} pairs in {time.perf_counter() - t:.0f} s", flush=True)
    return ref


def train_fast(cfg) -> shared.TrainResult:
    """Run the fast loop for a `train.TrainConfig` (engine fast); returns a `shared.TrainResult`.

    Reads top to bottom: the model and its adapter, the examples and batches, the probe states, the
    checkpointer (resume or start), then the loop: one optimizer step per batch, a log row per step, a
    probe every `--probe-every` steps, a save every `--save-minutes`, a stop at `--max-minutes`."""
    import torch

    if cfg.vision:
        raise ValueError("--engine fast trains text models; use --engine trainer for --vision")
    if cfg.fresh and getattr(cfg, "resume_adapter", False):
        raise ResumeError("--resume-adapter goes on from the adapter in --out, --fresh starts over: give one")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    task = getattr(cfg, "task", "act")
    if task == "reading":  # no dataset: the examples are generated (`reading_examples`)
        data_dirs, history, profile = [], None, None
        encoding = cfg.encoding or shared.READING_ENCODING
        tag = f"reading:{encoding}"  # what state.pt compares on resume, where an act run has its profile
    else:
        data_dirs = [Path(d) for d in ([cfg.data] + list(cfg.extra_data))]
        history = shared.history(cfg.history, dataset.read_manifest(data_dirs[0]))
        profile = tag = prompts.check_profile(cfg.profile)
    hardware.keep_freed_memory()  # no page faults for every large buffer of every step (see its doc)
    dtype = hardware.torch_dtype(cfg.dtype, training=True)  # the one dtype rule (bf16 only with bf16 units)
    base_path = loading.resolve_model(cfg.model)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    tok, model = _lora_model(cfg, base_path, dtype, device)
    autocast = dtype if dtype != torch.float32 else None
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=0.0, betas=(0.9, 0.99))

    t_load = time.perf_counter()
    if task == "reading":
        examples, reading_meta = reading_examples(cfg, tok, encoding)
        batches = epoch_batches(cfg, examples)
    else:
        examples, batches = _batches(cfg, tok, data_dirs, history, profile)
    total = len(batches) if cfg.max_steps < 0 else min(cfg.max_steps, len(batches))
    if cfg.objective not in OBJECTIVES:
        raise ValueError(f"--objective must be one of {', '.join(OBJECTIVES)}, got {cfg.objective!r}")
    n_pairs = sum(1 for e in examples if len(e) > 2 and e[2] is not None)
    what = f"task reading, encoding {encoding}" if task == "reading" else f"profile {profile}"
    print(f"{len(examples)} examples ({sum(len(e[0]) for e in examples) / max(1, len(examples)):.0f} tokens mean), "
          f"objective {cfg.objective}" + (f" ({n_pairs} with a rejected action)" if cfg.objective != "sft" else "") + ", "
          f"{total} steps of {cfg.batch_size}, {what}, {str(dtype).replace('torch.', '')}, "
          f"{sum(p.numel() for p in params) / 1e6:.2f}M trainable; prepared in {time.perf_counter() - t_load:.0f} s", flush=True)

    n_probe = cfg.probe_states if cfg.probe_states is not None else shared.PROBE_STATES[task]
    on = cfg.probe_every > 0 and n_probe > 0
    if task == "reading":
        meta = shared.run_meta(cfg, "fast", base_path, [], None, vision=False, task="reading", encoding=encoding,
                               reading=reading_meta, dtype=str(dtype).replace("torch.", ""),
                               capability=hardware.capability(device).as_dict())
        texts, truths = reading_probe(n_probe, tok, encoding) if on else ([], [])
        score, budget = (lambda preds: reading_probe_metrics(preds, truths)), reading.MAX_NEW_TOKENS

        def dump(preds: list[str]) -> list[dict]:  # the last probe's readings beside their truths
            return [{"truth": reading.format_reading(t), "prediction": p} for p, t in zip(preds, truths)]
    else:
        meta = shared.run_meta(cfg, "fast", base_path, data_dirs, history, vision=False, task="act", profile=profile,
                               notes=bool(getattr(cfg, "notes", False)), dtype=str(dtype).replace("torch.", ""), capability=hardware.capability(device).as_dict())
        states = probe_states(n_probe, teacher=PROFILE_TEACHER.get(profile, "astar")) if on else []
        texts = [prompt_text(tok, s["obs"], history, profile) for s in states]
        budget = 12 + (NOTE_TOKENS if getattr(cfg, "notes", False) else 0)
        score, dump = (lambda preds: probe_metrics(preds, states)), None
    ckpt = _Checkpointer(out, model, tok, opt, meta, len(batches), tag, cfg.keep_state)
    probe = _Prober(model, tok, texts, score, autocast, ckpt, max_new_tokens=budget, dump=dump)
    step, seen, prior_seconds = ckpt.resume(cfg.fresh, getattr(cfg, "resume_adapter", False))
    restarts = tuple(meta.get("restarts", ()))
    ref = None
    if cfg.objective == "dpo":  # only the examples the run's steps will see (a cut run sees part of the data)
        used = sorted({i for b in batches[:total] for i in b})
        ref = _reference(model, tok, examples, used, autocast, device, out, cfg.batch_size)

    t0 = time.perf_counter()
    deadline = t0 + cfg.max_minutes * 60 if cfg.max_minutes else None
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=step, desc="train", unit="step", dynamic_ncols=True)
    model.train()
    t_save = time.perf_counter()
    with shared.StopRequest() as stop:
        if probe and step == 0 and cfg.probe_at_start:
            probe(0, 0)
        while step < total and not stop.asked:
            batch = [examples[i] for i in batches[step]]
            ts = time.perf_counter()
            loss_v, tokens, terms = _optimizer_step(model, opt, params, batch, tok.pad_token_id, lr_at(cfg, total, step, restarts),
                                                    device, autocast, cfg, [ref.get(i) for i in batches[step]] if ref else None)
            step, seen, dt = step + 1, seen + len(batch), time.perf_counter() - ts
            if step % 10 == 0:
                release_memory()
            ckpt.log({"step": step, "examples": seen, "loss": round(loss_v, 5), "lr": lr_at(cfg, total, step - 1, restarts),
                      "seconds": round(dt, 3), "tokens": tokens, "rss_gb": round(rss_gb(), 2),
                      **{k: round(v, 5) if isinstance(v, float) else v for k, v in terms.items()}})
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{loss_v:.3f}", ex_s=f"{len(batch) / dt:.2f}")
            if probe and step % cfg.probe_every == 0:
                probe(step, seen)
            if time.perf_counter() - t_save > cfg.save_minutes * 60:
                ckpt.save(step, seen, prior_seconds + time.perf_counter() - t0)
                t_save = time.perf_counter()
            if deadline is not None and time.perf_counter() > deadline:
                print(f"time budget of {cfg.max_minutes} min reached at step {step}", flush=True)
                break
    if bar is not None:
        bar.close()
    if stop.asked and step < total:  # a whole step saved: the same command resumes here
        ckpt.save(step, seen, prior_seconds + time.perf_counter() - t0)
        print(f"stopped at step {step} ({seen} examples) and saved: the same command resumes here", flush=True)
        raise KeyboardInterrupt
    if probe and step % cfg.probe_every != 0:
        probe(step, seen)
    ckpt.save(step, seen, prior_seconds + time.perf_counter() - t0, final=step >= total)
    return shared.TrainResult(out=out, steps=step, losses=shared.losses(out), seconds=time.perf_counter() - t0)
