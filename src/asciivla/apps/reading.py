"""`asciivla probe-reading`: what a model reads from the ASCII raster, scored against the simulator.

Each state along teacher rollouts (`reading.reading_states`: val seeds by default, the regimes in turn)
is read by the policy, the text parsed (`reading.parse_reading`) and scored against the ground truth
(`reading.score_reading`): which entities were found within one raster cell with the right colour and
kind, how well each obstacle box was read (IoU), what is missing and what was made up. Policies:

- `hf:RUN_OR_PATH`: the model (loaded by `policies.hf.HFPolicy`, greedy) reads the reading prompt
  (`reading.reading_prompt`) of the raster in `--encoding`: by default the one a reading run
  (`asciivla train --task reading`) was trained on, from its meta.json; another is refused;
- `truth`: the ground truth written back (scores 100 %: a check of the scorer);
- `slots`: the "slots" profile's parser of the raster (`prompts.slot_view`), what the controller's entity
  list shows: the bound a reading model has to meet to replace it.

Writes metrics.json (all states, by regime, by obstacle count) and readings.jsonl (per state: id,
complexity, truth, prediction and its scores; no prompts), and prints the table.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..acting import prompts, reading
from ..core.cli_args import parse_args, run_dir
from ..core.errors import require
from ..core.scene import REGIMES
from ..core.splits import SPLIT_SIZE, SPLITS
from ..evaluation.tables import Table, fmt, markdown

OBSTACLE_BINS = ((0, 0, "0"), (1, 2, "1-2"), (3, 5, "3-5"), (6, 10**6, "6+"))  # scene obstacles per row of the table


@dataclass
class ProbeArgs:
    """Reading probe: entity lists read from rasters, scored against the simulator (metrics.json, readings.jsonl)."""

    policy: str
    """truth (the ground truth written back: 100 %) | slots (the slot parser of the raster, what the controller's
    list shows) | hf:RUN_OR_PATH (the model reads the reading prompt, greedy)"""
    encoding: str | None = None
    """how the raster is shown to an hf: model: paper | cells | cells-48 | rulers (default: the encoding an
    `asciivla train --task reading` run was trained on, from its meta.json, and no other; else cells);
    refused with truth and slots, which read the raster itself"""
    split: str = "val"
    """seed split: train | val | test"""
    states: int = 200
    """states to read (every step of teacher episodes, the regimes in turn)"""
    start: int = 0
    """index of the first episode's seed in the split"""
    out: Path | None = None
    """output directory (default runs/probe-reading__<policy>__<encoding>__<split>__<time>, the encoding hf: only)"""
    batch_size: int = 16
    """hf: prompts decoded together"""
    max_new_tokens: int = reading.MAX_NEW_TOKENS
    """hf: generation budget per reading (a ground-truth reading is 60-164 tokens)"""

    def __post_init__(self):
        """The checks, and the encoding an hf: policy reads with (`run_encoding`, else `DEFAULT_ENCODING`)."""
        require(self.encoding is None or self.encoding in reading.ENCODINGS,
                f"--encoding {self.encoding!r}: choose one of {', '.join(reading.ENCODINGS)}")
        require(self.split in SPLITS, f"--split {self.split!r}: choose one of {', '.join(SPLITS)}")
        require(self.states >= 1, f"--states {self.states}: must be at least 1")
        require(0 <= self.start < SPLIT_SIZE, f"--start {self.start}: seed indices run from 0 to {SPLIT_SIZE - 1}")
        require(self.batch_size >= 1, f"--batch-size {self.batch_size}: must be at least 1")
        require(self.max_new_tokens >= 1, f"--max-new-tokens {self.max_new_tokens}: must be at least 1")
        require(self.policy in ("truth", "slots") or self.policy.startswith("hf:"),
                f"--policy {self.policy!r}: use truth, slots or hf:RUN_OR_PATH")
        if not self.policy.startswith("hf:"):
            require(self.encoding is None, f"--encoding {self.encoding}: --policy {self.policy} reads the raster "
                                           "itself, not an encoding (only hf: does); drop --encoding")
            return
        from ..policies import check_spec

        check_spec(self.policy)
        own = run_encoding(self.policy[3:])
        require(own is None or self.encoding in (None, own),
                f"--encoding {self.encoding}: {self.policy[3:]} was trained to read {own} (its meta.json); drop "
                "--encoding to read with it")
        self.encoding = self.encoding or own or DEFAULT_ENCODING


DEFAULT_ENCODING = "cells"  # what an hf: model that is no reading run reads, without --encoding


def run_encoding(path: str) -> str | None:
    """The encoding a reading run (`asciivla train --task reading`) at `path` was trained on, from its
    meta.json; None for anything else (an act run, an adapter without meta.json, a model name)."""
    meta = Path(path) / "meta.json"
    if not meta.is_file():
        return None
    m = json.loads(meta.read_text())
    return m.get("encoding") if m.get("task") == "reading" else None


def read_states(cfg: ProbeArgs, states: list[reading.ReadingState]) -> tuple[list[str], dict]:
    """The policy's reading text of each state, and token counts (hf: only; else empty)."""
    if cfg.policy == "truth":
        return [reading.reading_target(s.scene, s.state) for s in states], {}
    if cfg.policy == "slots":
        return [prompts.slot_view(s.raster) for s in states], {}
    from ..policies import load_policy

    policy = load_policy(cfg.policy, max_new_tokens=cfg.max_new_tokens, batch_size=cfg.batch_size)
    outs = policy.generate([reading.reading_prompt(s.raster, cfg.encoding) for s in states])
    p, c = [n for _, n, _ in outs], [n for _, _, n in outs]
    tokens = {"prompt_mean": sum(p) / len(p), "prompt_max": max(p), "completion_mean": sum(c) / len(c),
              "completion_max": max(c), "hit_budget": sum(n >= cfg.max_new_tokens for n in c)}
    return [text for text, _, _ in outs], tokens


def grouped(states: list[reading.ReadingState], scores: list[dict]) -> dict:
    """Aggregates of all states, of each regime, and of each `OBSTACLE_BINS` bin (empty groups left out)."""
    out = {"all": reading.aggregate(scores), "by_regime": {}, "by_obstacles": {}}
    for r in REGIMES:
        part = [sc for s, sc in zip(states, scores) if s.regime == r]
        if part:
            out["by_regime"][r] = reading.aggregate(part)
    for lo, hi, name in OBSTACLE_BINS:
        part = [sc for s, sc in zip(states, scores) if lo <= s.n_obstacles <= hi]
        if part:
            out["by_obstacles"][name] = reading.aggregate(part)
    return out


def _pct(v) -> str:
    return fmt(v * 100 if v is not None else None)


def table(m: dict) -> Table:
    """The reading table: every state, then by regime, then by obstacle count."""
    t = Table(["Group", "States", "Entities (%)", "Gripper (%)", "Objects (%)", "Targets (%)", "Colour (%)",
               "Obstacle IoU (median)", "IoU>=0.8 (%)", "Missing", "Extra", "Obst. missing", "Obst. extra",
               "Perfect (%)"])
    rows = [("all", m["all"])] + [(r, a) for r, a in m["by_regime"].items()] + \
           [(f"{k} obstacles", a) for k, a in m["by_obstacles"].items()]
    for name, a in rows:
        iou = a["obstacle_iou_median"]
        t.add([name, a["states"], _pct(a["entity_share"]), _pct(a["gripper_share"]), _pct(a["objects_share"]),
               _pct(a["targets_share"]), _pct(a["colour_accuracy"]), f"{iou:.2f}" if iou is not None else "n/a",
               _pct(a["obstacle_iou_good"]), a["missing"], a["extra"], a["obstacles_missing"],
               a["obstacles_extra"], _pct(a["perfect"])])
    return t


def probe(cfg: ProbeArgs) -> Path:
    """Run the probe; returns the output directory."""
    safe = cfg.policy.replace("/", "_").replace(":", "-")[-60:]
    out = cfg.out or run_dir("probe-reading", safe, *([cfg.encoding] if cfg.encoding else []), cfg.split)
    t0 = time.perf_counter()
    states = reading.reading_states(cfg.split, cfg.states, cfg.start)
    truths = [reading.truth_reading(s.scene, s.state) for s in states]
    texts, tokens = read_states(cfg, states)
    scores = [reading.score_reading(reading.parse_reading(x), t) for x, t in zip(texts, truths)]
    m = {"policy": cfg.policy, "encoding": cfg.encoding if cfg.policy.startswith("hf:") else None,
         "split": cfg.split, "start": cfg.start, "tolerance_cells": reading.TOLERANCE, "iou_good": reading.IOU_GOOD,
         **grouped(states, scores), "tokens": tokens or None, "wall_s": round(time.perf_counter() - t0, 1)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(m, indent=1) + "\n")
    with open(out / "readings.jsonl", "w") as f:
        for s, t, x, sc in zip(states, truths, texts, scores):
            f.write(json.dumps({"id": s.id, "regime": s.regime, "seed": s.seed, "t": s.t, "obstacles": s.n_obstacles,
                                "truth": reading.format_reading(t), "prediction": x, "scores": sc}) + "\n")
    shown = f"{cfg.policy} ({cfg.encoding})" if cfg.policy.startswith("hf:") else cfg.policy
    print(f"reading by {shown}: {len(states)} {cfg.split} states -> {out}")
    print(markdown(table(m)))
    if tokens:
        print(f"tokens: prompt mean {tokens['prompt_mean']:.0f} max {tokens['prompt_max']}, completion mean "
              f"{tokens['completion_mean']:.0f} max {tokens['completion_max']} ({tokens['hit_budget']} hit the budget)")
    sys.stdout.flush()
    return out


def cli_main(argv: list[str]) -> int:
    probe(parse_args(ProbeArgs, argv, "probe-reading"))
    return 0
