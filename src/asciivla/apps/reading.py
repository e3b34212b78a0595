"""`asciivla probe-reading`: what a model reads from the ASCII raster, scored against the simulator.

Each state along teacher rollouts (`reading.reading_states`: val seeds by default, the regimes in turn)
is read by the policy, the text parsed (`reading.parse_reading`) and scored against the ground truth
(`reading.score_reading`): which entities were found within one raster cell with the right colour and
kind, how well each obstacle box was read (IoU), what is missing and what was made up. Policies:

- `hf:RUN_OR_PATH`: the model (loaded by `policies.hf.HFPolicy`, greedy) reads the reading prompt
  (`reading.reading_prompt`) of the raster in `--encoding`: by default the one a reading run
  (`asciivla train --task reading`) was trained on, from its meta.json; another is refused;
- `truth`: the ground truth written back (scores 100 %: a check of the scorer);
- `slots`: the entity lines' parser of the raster (`prompts.slot_view`), what the controller's entity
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

from tyro.conf import Positional

from ..acting import prompts, reading
from ..core.cli_args import parse_args, run_dir
from ..core.errors import require
from ..core.jsonl import read_jsonl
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
    picture_loss: bool = False
    """hf: also score each true reading teacher-forced (its tokens' mean loss, as training scores them) with its
    own picture and with another scene's: a model that reads the picture finds the truth likelier with its own
    (in all, per section of the reading, and per digit place: a coordinate's leading digits and its last)"""
    readings: bool = True
    """hf: generate the readings and score them (--no-readings with --picture-loss: the loss alone)"""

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
            require(not self.picture_loss and self.readings, f"--policy {self.policy}: --picture-loss and "
                                                              "--no-readings need an hf: model")
            require(self.encoding is None, f"--encoding {self.encoding}: --policy {self.policy} reads the raster "
                                           "itself, not an encoding (only hf: does); drop --encoding")
            return
        from ..policies import check_spec

        require(self.readings or self.picture_loss, "--no-readings leaves nothing to measure: add --picture-loss")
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


def other_scene(truths: list[reading.Reading]) -> list[int]:
    """For each state, the index of another scene's: the next state (cyclically) that has no entity where this
    one has one (an episode's steps share their scene, and the probe's regimes share seeds, so their
    entities), else the next state."""
    def places(r: reading.Reading) -> set[tuple[int, int]]:
        return {*([r.gripper] if r.gripper else []), *((x, y) for _, x, y in r.objects + r.targets)}

    where = [places(t) for t in truths]
    out = []
    for i in range(len(truths)):
        later = [(i + k) % len(truths) for k in range(1, len(truths))]
        out.append(next((j for j in later if not where[j] & where[i]), later[0] if later else i))
    return out


def picture_loss(policy, states: list[reading.ReadingState], encoding: str, batch_size: int = 4) -> dict:
    """Each state's true reading scored teacher-forced, as training scores it (mean loss per completion token:
    the reading and the end-of-turn token), after its own picture and after another scene's (`other_scene`).
    A model that reads the picture finds its reading likelier with its own; one that ignores it, alike.

    Returns own and other (mean loss per token over the states), own_lower (states whose own picture gives
    the lower loss) and n, with the two-sided sign-test p-value of own_lower against n / 2 (the exact
    McNemar test, `compare.mcnemar_exact`, on own_lower against the rest); and the same per section of the
    reading (`sections`: Gripper, Objects, Targets, Obstacles, and the end-of-turn token as "end"), which
    says what part of the picture the model uses; and per digit place (`places`, `place_labels`): a
    coordinate's leading digits (its tens of grid cells, where on the picture to within five raster cells),
    its last digit, and the words and marks around them, which says whether the model takes rough places
    from the picture before exact ones."""
    import numpy as np

    from ..evaluation.compare import mcnemar_exact
    from ..inference import loading
    from ..training.fast import completion_text, token_logps

    tok, model = policy.tok, policy.model
    truths = [reading.truth_reading(s.scene, s.state) for s in states]
    partner = other_scene(truths)
    comps = tok([completion_text(tok, reading.reading_target(s.scene, s.state)) for s in states],
                add_special_tokens=False)["input_ids"]
    prompts_ = tok([loading.chat_prompt(tok, reading.reading_prompt(s.raster, encoding)) for s in states],
                   add_special_tokens=False)["input_ids"]
    pad = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
    labels = [section_labels(tok, c) for c in comps]
    places = [place_labels(tok, c) for c in comps]

    def token_losses(pictures: list[int]) -> list[np.ndarray]:
        ex = [(np.asarray(prompts_[j] + comps[i], dtype=np.int32), len(comps[i])) for i, j in enumerate(pictures)]
        out = []
        for k in range(0, len(ex), batch_size):
            out += [-np.asarray(v) for v in token_logps(model, ex[k:k + batch_size], pad, None, policy.device)]
        return out

    own_t, other_t = token_losses(list(range(len(states)))), token_losses(partner)

    def compare(pick) -> dict:  # mean loss per token of the tokens `pick(i)` selects, own against other
        own = np.asarray([own_t[i][pick(i)].mean() for i in range(len(states))])
        other = np.asarray([other_t[i][pick(i)].mean() for i in range(len(states))])
        k = int((own < other).sum())
        return {"own": float(own.mean()), "other": float(other.mean()), "own_lower": k, "n": len(states),
                "sign_p": mcnemar_exact(k, len(states) - k), "pairs": list(zip(own, other))}

    def by_label(per_state: list[list[str]]) -> dict:  # compare() per label that every reading has
        out = {}
        for name in dict.fromkeys(n for lab in per_state for n in lab):
            if all(name in lab for lab in per_state):
                c = compare(lambda i, name=name: np.asarray(per_state[i]) == name)
                out[name] = {k: v for k, v in c.items() if k != "pairs"}
        return out

    every = compare(lambda i: slice(None))
    pairs = every.pop("pairs")
    return {**every, "per_state": [[round(float(a), 4), round(float(b), 4)] for a, b in pairs],
            "sections": by_label(labels), "places": by_label(places)}


def section_labels(tok, ids: list[int]) -> list[str]:
    """The reading section of each completion token: the key of the line it starts in ("Gripper",
    "Objects", "Targets", "Obstacles"), and "end" for the closing end-of-turn token."""
    keys = [line.split(":", 1)[0].strip() for line in tok.decode(ids).split("\n")]
    return ["end" if k == len(ids) - 1 and t == tok.eos_token_id else keys[tok.decode(ids[:k]).count("\n")]
            for k, t in enumerate(ids)]


def place_labels(tok, ids: list[int]) -> list[str]:
    """The digit place of each completion token: "leading digits" for a digit that another digit of the same
    number follows (a coordinate's tens and hundreds of grid cells), "last digit" for a number's last, and
    "words and marks" for the rest (keys, colours, "none", punctuation, the end-of-turn token). SmolLM2's and
    Qwen3's tokenizers write one digit per token; a token of several characters takes the place of its first
    digit."""
    pieces = [tok.decode([t]) for t in ids]
    text = "".join(pieces)
    out, at = [], 0
    for piece in pieces:
        first = next((at + k for k, c in enumerate(piece) if c in "0123456789"), None)
        out.append("words and marks" if first is None else
                   "leading digits" if first + 1 < len(text) and text[first + 1] in "0123456789" else "last digit")
        at += len(piece)
    return out


def read_states(cfg: ProbeArgs, states: list[reading.ReadingState], policy=None) -> tuple[list[str], dict]:
    """The policy's reading text of each state, and token counts (hf: only, by `policy`; else empty)."""
    if cfg.policy == "truth":
        return [reading.reading_target(s.scene, s.state) for s in states], {}
    if cfg.policy == "slots":
        return [prompts.slot_view(s.raster) for s in states], {}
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
    t = Table(["Group", "States", "Entities (%)", "Within 4 cells (%)", "Gripper (%)", "Objects (%)", "Targets (%)",
               "Colour (%)", "Obstacle IoU (median)", "IoU>=0.8 (%)", "Missing", "Extra", "Obst. missing",
               "Obst. extra", "Perfect (%)"])
    rows = [("all", m["all"])] + [(r, a) for r, a in m["by_regime"].items()] + \
           [(f"{k} obstacles", a) for k, a in m["by_obstacles"].items()]
    for name, a in rows:
        iou = a["obstacle_iou_median"]
        t.add([name, a["states"], _pct(a["entity_share"]), _pct(a["near_share"]), _pct(a["gripper_share"]),
               _pct(a["objects_share"]), _pct(a["targets_share"]), _pct(a["colour_accuracy"]),
               f"{iou:.2f}" if iou is not None else "n/a", _pct(a["obstacle_iou_good"]), a["missing"], a["extra"], a["obstacles_missing"],
               a["obstacles_extra"], _pct(a["perfect"])])
    return t


def probe(cfg: ProbeArgs) -> Path:
    """Run the probe; returns the output directory."""
    safe = cfg.policy.replace("/", "_").replace(":", "-")[-60:]
    out = cfg.out or run_dir("probe-reading", safe, *([cfg.encoding] if cfg.encoding else []), cfg.split)
    t0 = time.perf_counter()
    states = reading.reading_states(cfg.split, cfg.states, cfg.start)
    truths = [reading.truth_reading(s.scene, s.state) for s in states]
    policy = None
    if cfg.policy.startswith("hf:"):
        from ..policies import load_policy

        policy = load_policy(cfg.policy, max_new_tokens=cfg.max_new_tokens, batch_size=cfg.batch_size)
    texts, tokens = read_states(cfg, states, policy) if cfg.readings else ([], {})
    scores = [reading.score_reading(reading.parse_reading(x), t) for x, t in zip(texts, truths)]
    loss = picture_loss(policy, states, cfg.encoding) if cfg.picture_loss else None
    m = {"policy": cfg.policy, "encoding": cfg.encoding if cfg.policy.startswith("hf:") else None,
         "split": cfg.split, "start": cfg.start, "tolerance_cells": reading.TOLERANCE, "iou_good": reading.IOU_GOOD,
         "states": len(states), **(grouped(states, scores) if cfg.readings else {}), "tokens": tokens or None,
         "picture_loss": loss, "wall_s": round(time.perf_counter() - t0, 1)}
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(m, indent=1) + "\n")
    shown = f"{cfg.policy} ({cfg.encoding})" if cfg.policy.startswith("hf:") else cfg.policy
    print(f"reading by {shown}: {len(states)} {cfg.split} states -> {out}")
    if cfg.readings:
        with open(out / "readings.jsonl", "w") as f:
            for s, t, x, sc in zip(states, truths, texts, scores):
                f.write(json.dumps({"id": s.id, "regime": s.regime, "seed": s.seed, "t": s.t,
                                    "obstacles": s.n_obstacles, "truth": reading.format_reading(t), "prediction": x,
                                    "scores": sc}) + "\n")
        print(markdown(table(m)))
    if tokens:
        print(f"tokens: prompt mean {tokens['prompt_mean']:.0f} max {tokens['prompt_max']}, completion mean "
              f"{tokens['completion_mean']:.0f} max {tokens['completion_max']} ({tokens['hit_budget']} hit the budget)")
    if loss:
        print(f"picture loss (mean per reading token, teacher-forced): own picture {loss['own']:.4f}, another "
              f"scene's {loss['other']:.4f}; own lower in {loss['own_lower']} of {loss['n']} states "
              f"(sign test p = {loss['sign_p']:.2g})")
        for name, c in [*loss["sections"].items(), *loss["places"].items()]:
            print(f"  {name}: own {c['own']:.4f}, another scene's {c['other']:.4f}, own lower in {c['own_lower']} "
                  f"of {c['n']} (p = {c['sign_p']:.2g})")
    sys.stdout.flush()
    return out


def cli_main(argv: list[str]) -> int:
    probe(parse_args(ProbeArgs, argv, "probe-reading"))
    return 0


# ---- `asciivla reading-curves`: reading runs side by side ---------------------------------------------


@dataclass
class CurvesArgs:
    """Reading runs side by side: each `asciivla train --task reading` run's held-out probe (its train_log.jsonl)
    against examples seen, in one table and one plot (curves.md, curves.json, curves.png)."""

    runs: Positional[list[Path]]
    """reading run directories (meta.json with task reading and the encoding, train_log.jsonl with probe rows)"""
    out: Path | None = None
    """output directory (default runs/reading-curves__<time>)"""
    at: int | None = None
    """examples seen at which the runs are compared (default: the most that a probe of every run reached)"""

    def __post_init__(self):
        require(len(self.runs) >= 1, "give at least one reading run directory")
        for r in self.runs:
            require((r / "meta.json").is_file(), f"{r}: no meta.json (not a training run directory)")
            require(run_encoding(str(r)) is not None, f"{r}: not a reading run (its meta.json says no task reading)")
            require(any("probe/entity_share" in row for row in read_jsonl(r / "train_log.jsonl")),
                    f"{r}: no probe rows in its train_log.jsonl yet")
        require(self.at is None or self.at >= 1, f"--at {self.at}: must be at least 1")


def run_curve(path: Path) -> dict:
    """One reading run's curve: its encoding, the probe rows (examples seen and the rates), the readings the
    probes kept and how far off they are at each probe (`reading_errors`), the loss per step, the examples
    seen where it went on without optimizer state (meta.json's restarts, --resume-adapter), training
    seconds per example and the CPU it ran on (meta.json's capability)."""
    meta = json.loads((path / "meta.json").read_text())
    rows = read_jsonl(path / "train_log.jsonl")
    by_step: dict[int, dict] = {}
    for r in rows:  # a resumed run may log a probe twice at one step: the last one stands
        if "probe/entity_share" in r:
            by_step[r["step"]] = r
    steps = [r for r in rows if "loss" in r]
    cap = meta.get("capability") or {}
    seconds = sum(r.get("seconds", 0.0) for r in steps)
    seen = max((r["examples"] for r in steps), default=0)
    kept = read_jsonl(path / "probe_readings.jsonl")
    restarted = set(meta.get("restarts", []))
    restarts = [r["examples"] for r in steps if r["step"] in restarted]
    at: dict[int, list[dict]] = {}
    for r in kept:
        at.setdefault(r["examples"], []).append(r)
    return {"run": str(path), "encoding": meta["encoding"], "probes": [by_step[k] for k in sorted(by_step)],
            "readings": kept, "errors": [{"examples": k, **reading_errors(at[k])} for k in sorted(at)],
            "loss": [(r["examples"], r["loss"]) for r in steps], "restarts": restarts,
            "seconds_per_example": seconds / seen if seen else None,
            "cpu": f"{cap.get('cpu', '?')} [{'/'.join(cap.get('isa') or [])}], {meta.get('dtype', '?')}"}


def _probe_entities(n: int) -> int:
    """True entities in the fast engine's reading probe of `n` states (for runs logged before the probe
    wrote `probe/entities`): the same states (`reading.reading_states("val", n, PROBE_START)`), counted."""
    from ..training.shared import PROBE_START

    truths = [reading.truth_reading(s.scene, s.state) for s in reading.reading_states("val", n, PROBE_START)]
    return sum(reading.score_reading(t, t)["entities"] for t in truths)


def _entities(probe: dict, counts: dict[int, int]) -> int:
    """True entities of a probe row: its own count, or for runs logged before the probe counted them, the
    probe states' count (`_probe_entities`, once per probe size in `counts`)."""
    n = probe.get("probe/entities")
    return n if n is not None else counts.setdefault(probe["probe/n"], _probe_entities(probe["probe/n"]))


def reading_errors(rows: list[dict]) -> dict:
    """How far off kept readings are (rows with "truth" and "prediction" texts, as `probe_readings.jsonl` and
    `probe-reading`'s readings.jsonl hold them): the median |dx| and |dy| in raster cells from each true
    entity to the nearest predicted one of its kind and colour (`reading.position_errors`), the share of
    true entities that have one at all, the share read within four raster cells (`score_reading`'s near),
    how many distinct gripper cells the readings name against the truths' (a reader that writes one
    place whatever the picture shows names one), and the mean best overlap of each true obstacle box's x
    span and y span with a predicted box's (`reading.span_overlaps`; None without obstacles)."""
    import numpy as np

    errs, n, near, said, true, spans = [], 0, 0, set(), set(), []
    for r in rows:
        truth, pred = reading.parse_reading(r["truth"]), reading.parse_reading(r["prediction"])
        sc = reading.score_reading(pred, truth)
        n, near = n + sc["entities"], near + sc["near"]
        errs += reading.position_errors(pred, truth)
        spans += reading.span_overlaps(pred, truth)
        said.add(pred.gripper)
        true.add(truth.gripper)

    def median_cells(axis: int) -> float | None:  # grid cells -> raster cells
        return float(np.median([e[axis] for e in errs])) / 2 if errs else None

    return {"x_error_median": median_cells(1), "y_error_median": median_cells(2),
            "with_a_guess": len(errs) / n if n else None, "near_share": near / n if n else None,
            "grippers_read": len(said - {None}), "grippers_true": len(true - {None}),
            "box_x_overlap": float(np.mean([s[0] for s in spans])) if spans else None,
            "box_y_overlap": float(np.mean([s[1] for s in spans])) if spans else None}


def shuffled_truths(rows: list[dict]) -> list[dict]:
    """The null reader: each state "read" as the truth of another scene (`other_scene`): a reading that knows
    what scenes look like and nothing of this one. A reader no better than this reads nothing."""
    partner = other_scene([reading.parse_reading(r["truth"]) for r in rows])
    return [{"truth": r["truth"], "prediction": rows[j]["truth"]} for r, j in zip(rows, partner)]


def central_guess(rows: list[dict]) -> list[dict]:
    """The central reader: each state "read" as its own entities (kinds and colours) all written at one cell,
    the median of every true entity's cell over `rows`, and no obstacles: what a reader that knows which
    entities a scene has and where they tend to be, and nothing of where they are, gets. A central guess
    beats another scene's truth (`shuffled_truths`) on the median errors, so a reader must beat both before
    its errors say it reads; neither is a strict bound (another fixed cell can beat the median on one axis)."""
    import numpy as np

    truths = [reading.parse_reading(r["truth"]) for r in rows]
    cells = [e[1:] for t in truths for e in (*t.objects, *t.targets)] + [t.gripper for t in truths if t.gripper]
    if not cells:
        return [{"truth": r["truth"], "prediction": r["truth"]} for r in rows]
    x, y = (int(np.median([c[k] for c in cells])) for k in (0, 1))
    guess = [reading.Reading(gripper=(x, y) if t.gripper else None, objects=tuple((c, x, y) for c, _, _ in t.objects),
                             targets=tuple((c, x, y) for c, _, _ in t.targets)) for t in truths]
    return [{"truth": r["truth"], "prediction": reading.format_reading(g)} for r, g in zip(rows, guess)]


# The picture-blind readers beside every curve: (table row name, curves.json name, plot label, plot colour, reader)
BLIND_READERS = (("another state's truth (reads nothing)", "shuffled truths", "another scene's truth", "grey",
                  shuffled_truths),
                 ("one central cell for all (reads nothing)", "central guess", "central guess", "black", central_guess))


def curves_table(curves: list[dict], at: int) -> tuple[Table, list[dict]]:
    """Each run's probe at `at` examples seen (the last probe at or before it): entity share with its 95 %
    Wilson interval over the probe's entities, the other rates, and where the run kept that probe's
    readings, how far off its entities are (`reading_errors`). Below them the null reader
    (`shuffled_truths`) on the same states."""
    from ..evaluation.compare import wilson

    t = Table(["Encoding", "Examples seen", "Probe states", "Entities (%)", "95 % interval", "Within 4 cells (%)",
               "Gripper (%)", "Objects (%)", "Targets (%)", "Colour (%)", "Obstacle IoU (median)", "IoU>=0.8 (%)",
               "Perfect (%)", "x error (cells)", "y error (cells)", "Gripper cells read / true",
               "Box span overlap x / y", "Train s/example", "CPU"])
    picked, counts = [], {}
    for c in curves:
        row = [p for p in c["probes"] if p["examples"] <= at][-1:] or c["probes"][:1]
        p = row[0]
        n = _entities(p, counts)
        k = round(p["probe/entity_share"] * n)
        lo, hi = wilson(k, n)
        spe = c["seconds_per_example"]
        e = next(({k: v for k, v in x.items() if k != "examples"} for x in c["errors"]  # this probe's kept readings
                  if x["examples"] == p["examples"]), {})
        rates = {key[len("probe/"):]: v for key, v in p.items() if key.startswith("probe/")}
        rates.setdefault("near_share", e.get("near_share"))  # runs logged before the probe counted near ones
        t.add(_curve_row(c["name"], p["examples"], p["probe/n"], rates, (lo, hi), e,
                         f"{spe:.1f}" if spe is not None else "n/a", c["cpu"]))
        picked.append({"encoding": c["encoding"], "run": c["run"], "examples": p["examples"], "entities": n,
                       "found": k, "interval": [round(lo, 1), round(hi, 1)], **e,
                       **{k2: v for k2, v in p.items() if k2.startswith("probe/")}})
    kept = _last_probe(next((c["readings"] for c in curves if c["readings"]), []))
    for name, what, _, _, blind in BLIND_READERS if kept else ():
        null = blind(kept)  # a picture-blind reader on the probe's own states
        a = reading.aggregate([reading.score_reading(reading.parse_reading(r["prediction"]),
                                                     reading.parse_reading(r["truth"])) for r in null])
        e = reading_errors(null)
        lo, hi = wilson(a["found"], a["entities"])
        t.add(_curve_row(name, "-", a["states"], a, (lo, hi), e, "-", "-"))
        picked.append({"encoding": None, "null": what, "entities": a["entities"], "found": a["found"],
                       "interval": [round(lo, 1), round(hi, 1)], **e,
                       **{f"probe/{k}": a[k] for k in ("entity_share", "near_share", "obstacle_iou_good", "perfect")}})
    return t, picked


def points_table(curves: list[dict]) -> Table:
    """Every probe of every run, one row each: the learning curves in numbers (entity share and its 95 %
    Wilson interval, within four cells, obstacles IoU >= 0.8, and where the probe kept its readings, the
    median position errors and the gripper cells named)."""
    from ..evaluation.compare import wilson

    t = Table(["Encoding", "Examples seen", "Entities (%)", "95 % interval", "Within 4 cells (%)", "IoU>=0.8 (%)",
               "x error (cells)", "y error (cells)", "Gripper cells read / true", "Box span overlap x / y"])
    counts: dict[int, int] = {}
    for c in curves:
        errors = {e["examples"]: e for e in c.get("errors", [])}
        for p in c["probes"]:
            n = _entities(p, counts)
            lo, hi = wilson(round(p["probe/entity_share"] * n), n)
            e = errors.get(p["examples"], {})
            t.add([c["name"], p["examples"], _pct(p["probe/entity_share"]), f"{lo:.1f}-{hi:.1f}",
                   _pct(p.get("probe/near_share", e.get("near_share"))), _pct(p["probe/obstacle_iou_good"]),
                   _cells(e.get("x_error_median")), _cells(e.get("y_error_median")),
                   f"{e['grippers_read']} / {e['grippers_true']}" if e else "n/a", _spans(e)])
    return t


def _spans(e: dict) -> str:
    x, y = e.get("box_x_overlap"), e.get("box_y_overlap")
    return f"{x:.2f} / {y:.2f}" if x is not None and y is not None else "n/a"


def _last_probe(rows: list[dict]) -> list[dict]:
    """The kept readings of the last probe among `rows` (every probe reads the same states)."""
    last = max((r["step"] for r in rows), default=None)
    return [r for r in rows if r["step"] == last]


def _curve_row(name: str, examples, states: int, a: dict, interval: tuple[float, float], e: dict, spe: str,
               cpu: str) -> list:
    """One row of the curves table: rates `a` (`reading.aggregate`'s names), the entity share's interval,
    position errors `e` (`reading_errors`; empty where no readings were kept)."""
    iou = a.get("obstacle_iou_median")
    return [name, examples, states, _pct(a["entity_share"]), f"{interval[0]:.1f}-{interval[1]:.1f}",
            _pct(a.get("near_share")), _pct(a["gripper_share"]), _pct(a["objects_share"]), _pct(a["targets_share"]),
            _pct(a["colour_accuracy"]), f"{iou:.2f}" if iou is not None else "n/a", _pct(a["obstacle_iou_good"]),
            _pct(a["perfect"]), _cells(e.get("x_error_median")), _cells(e.get("y_error_median")),
            f"{e['grippers_read']} / {e['grippers_true']}" if e else "n/a", _spans(e), spe, cpu]


def _cells(v) -> str:
    return f"{v:.1f}" if v is not None else "n/a"


def plot_curves(curves: list[dict], path: Path) -> None:
    """curves.png: entity share (within one raster cell, and within four), obstacles read to IoU >= 0.8,
    the median position error (x and y, where the probes kept their readings, beside the two picture-blind
    readers': another scene's truth and the central guess) and the training loss, each against examples seen,
    one line per run, a dotted line where a run's optimizer began again (its restarts)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(17, 3.6))
    kept = _last_probe(next((c["readings"] for c in curves if c["readings"]), []))
    for _, _, what, colour, blind in BLIND_READERS if kept else ():
        null = reading_errors(blind(kept))
        for key, ls in (("x_error_median", "-"), ("y_error_median", "--")):
            if null.get(key) is not None:
                axes[2].axhline(null[key], color=colour, ls=ls, lw=1, label=f"{what}: {key[0]}")
    for i, c in enumerate(curves):
        colour = f"C{i}"
        x = [p["examples"] for p in c["probes"]]

        def ys(key):
            return [p.get(f"probe/{key}") if p.get(f"probe/{key}") is not None else float("nan") for p in c["probes"]]

        axes[0].plot(x, ys("entity_share"), marker="o", color=colour, label=f"{c['name']}: within 1 cell")
        if any(p.get("probe/near_share") is not None for p in c["probes"]):
            axes[0].plot(x, ys("near_share"), marker=".", ls="--", color=colour, label=f"{c['name']}: within 4")
        axes[1].plot(x, ys("obstacle_iou_good"), marker="o", color=colour, label=c["name"])
        for key, ls in (("x_error_median", "-"), ("y_error_median", "--")):
            pts = [(e["examples"], e[key]) for e in c.get("errors", []) if e[key] is not None]
            if pts:
                axes[2].plot(*zip(*pts), marker="o", ls=ls, color=colour, label=f"{c['name']}: {key[0]}")
        k = 10
        lx, ly = [e for e, _ in c["loss"]], [v for _, v in c["loss"]]
        if len(ly) > k:
            lx, ly = lx[k - 1:], [sum(ly[j - k:j]) / k for j in range(k, len(ly) + 1)]
        axes[3].plot(lx, ly, color=colour, lw=1, label=c["name"])
        for r in c.get("restarts", []):  # where the optimizer began again without its moments (--resume-adapter)
            for ax in axes:
                ax.axvline(r, color=colour, ls=":", lw=1)
    axes[0].set(title="held-out entities read", ylabel="share of entities", ylim=(0, 1.02))
    axes[1].set(title="held-out obstacles read (IoU >= 0.8)", ylabel="share of obstacles", ylim=(0, 1.02))
    axes[2].set(title="median position error", ylabel="raster cells", ylim=(0, None))
    axes[3].set(title="training loss (reading tokens, mean of 10 steps)", yscale="log")
    for ax in axes:
        ax.set_xlabel("examples seen")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def curves(cfg: CurvesArgs) -> Path:
    """Write curves.md, curves.json and curves.png; returns the output directory."""
    runs = [run_curve(r) for r in cfg.runs]
    shared_encoding = [c["encoding"] for c in runs]
    for c in runs:  # runs of one encoding are told apart by their directory's name
        c["name"] = c["encoding"] if shared_encoding.count(c["encoding"]) == 1 else \
            f"{c['encoding']} ({Path(c['run']).name})"
    at = cfg.at or min(c["probes"][-1]["examples"] for c in runs)
    out = cfg.out or run_dir("reading-curves")
    out.mkdir(parents=True, exist_ok=True)
    t, picked = curves_table(runs, at)
    text = markdown(t)
    points = markdown(points_table(runs))
    restarted = "".join(f"\n{c['name']} went on without its optimizer state (--resume-adapter) at "
                        f"{', '.join(str(r) for r in c['restarts'])} examples." for c in runs if c["restarts"])
    (out / "curves.md").write_text(f"Reading probe at {at} examples seen (or the last probe before it)\n\n{text}\n\n"
                                   f"Every probe of every run\n\n{points}\n{restarted}\n")
    (out / "curves.json").write_text(json.dumps({"at": at, "runs": picked, "curves": runs}, indent=1) + "\n")
    plot_curves(runs, out / "curves.png")
    print(f"{len(runs)} reading runs at {at} examples seen -> {out}")
    print(text)
    return out


def curves_main(argv: list[str]) -> int:
    curves(parse_args(CurvesArgs, argv, "reading-curves"))
    return 0
