"""The paper's metric suite from closed-loop episodes, and `asciivla eval`.

Metrics (percentages are 0-100 floats, like the paper's table), as flat dotted keys in metrics.json:
- reachable.success: reachable episodes that complete the whole instruction (no collision, no UNREACHABLE);
- reachable.collision: reachable episodes that end in a collision;
- reachable.steps_all: mean number of steps over all reachable episodes;
- reachable.fp_unreachable: reachable episodes in which the policy declared UNREACHABLE(*);
- unreachable.detect: unreachable episodes with an UNREACHABLE(*) before any collision or timeout;
- unreachable.subtype_acc: among the detected ones, the share with the exact subtype;
- per_regime.<regime>.success for the five regimes (unreachable: UNREACHABLE with the right subtype);
- macro_success: unweighted mean of the per-regime successes;
- invalid_action_rate: share of all policy outputs that were not one valid DSL action;
- guard.replaced, guard.stops, reachable.guard_stop (runs with `--guard`): MOVEs the progress guard
  replaced, and episodes it ended once their searches were spent (`acting/guard.py`, MAX_SEARCHES);
- notes.steps, notes.match (a model trained with notes, `core.notes`): the steps of the episodes whose
  outputs carried notes, and the share of them whose note names the clause the teacher's plan was on at
  that state (the model's reading of which clause is next, scored; a step without a note is no match);
  notes.first, notes.later: the same share over each episode's first step (the instruction read before
  anything is done: which clause comes first and what it names) and over the steps after it (which
  clauses the rasters show done: keeping track), so a reader sees which of the two fails;
- counts.<regime> and counts.episodes.

Camera runs (`--camera synthetic`, named `<policy>+camera`) add, over every frame perceived:
- camera.refused: episodes a refused frame ended (counted as failures of the run, apart from the
  controller's: their outcome is "refused"); camera.frames; camera.tags_from_prior: frames whose hidden
  tag came from the frame before;
- camera.perceive_s.p50/p99: seconds of perception per frame (photo excluded);
- camera.gripper_err_px.p50/p95: the perceived gripper's distance from the true one (canvas px, after
  the parallax fit), and camera.gripper_within_cell: the share of frames within one raster cell (20 px).

Shielded runs (`--shield`, named `<policy>+shield`, never mixed with raw rows) add:
- reachable.shield_stop: reachable episodes the shield ended with a stop (a failure, not a collision);
- shield.detours / shield.stops: MOVEs the shield replaced by a detour waypoint / by a stop, in all
  episodes, and shield.<regime>.detours / shield.<regime>.stops per regime;
- shield.moves: MOVEs the policy proposed (the detours' denominator);
- shield.deferred: GRIPs the shield deferred, right after a detour short of its MOVE's target, by
  running the next move towards it instead (`shield.py`).
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Callable
from pathlib import Path

import numpy as np

from ..acting.rollout import EpisodeLog, EpisodeSpec, run_episodes
from ..core import dsl, notes
from ..core.cli_args import parse_args, run_dir
from ..core.errors import require
from ..core.scene import REGIMES
from ..core.shield import Shield
from ..core.splits import SPLIT_SIZE, SPLITS, split_seed
from ..core.wording import WORDINGS
from ..data import ray_tasks
from ..policies import check_spec, load_policy, resolve_spec, worker_policy
from ..policies.openai_api import check_options
from . import tables
from .tables import PAPER_COLUMNS, PAPER_ROWS  # noqa: F401 - re-exported: the paper's columns and rows


def _pct(xs) -> float:
    xs = list(xs)
    return float(100.0 * np.mean(xs)) if xs else float("nan")


def compute_metrics(episodes: list[EpisodeLog]) -> dict:
    reach = [e for e in episodes if e.scene.label == "REACHABLE"]
    unreach = [e for e in episodes if e.scene.label != "REACHABLE"]
    detected = [e for e in unreach if e.outcome == "unreachable"]
    m = {
        "reachable.success": _pct(e.outcome == "success" for e in reach),
        "reachable.collision": _pct(e.outcome == "collision" for e in reach),
        "reachable.steps_all": float(np.mean([e.final.t for e in reach])) if reach else float("nan"),
        "reachable.fp_unreachable": _pct(e.outcome == "unreachable" for e in reach),
        "unreachable.detect": _pct(e in detected for e in unreach),
        "unreachable.subtype_acc": _pct(e.declared == e.scene.label for e in detected),
    }
    per = []
    for r in REGIMES:
        eps = [e for e in episodes if e.spec.regime == r]
        m[f"counts.{r}"] = len(eps)
        if eps:
            m[f"per_regime.{r}.success"] = _pct(e.success for e in eps)
            per.append(m[f"per_regime.{r}.success"])
    m["macro_success"] = float(np.mean(per)) if per else float("nan")
    if any(e.shielded for e in episodes):
        m["reachable.shield_stop"] = _pct(e.outcome == "shield_stop" for e in reach)
        m.update(shield_counts(episodes))
    m.update(camera_metrics(episodes))
    guarded = sum(e.n_guarded for e in episodes)
    stops = sum(1 for e in episodes if e.outcome == "guard_stop")
    if guarded or stops:
        m["guard.replaced"] = guarded  # MOVEs the progress guard replaced (runs with --guard)
        m["guard.stops"] = stops  # episodes it ended after MAX_SEARCHES searches
        m["reachable.guard_stop"] = _pct(e.outcome == "guard_stop" for e in reach)
    m.update(note_metrics(episodes))
    n_steps = sum(len(e.steps) for e in episodes)
    took = [s.decide_s for e in episodes for s in e.steps if s.decide_s is not None]
    if took:  # each step's lockstep pass (policy call, guard, shield, simulator), over the steps
        m["decision_s.p50"], m["decision_s.p99"] = (round(float(v), 4) for v in np.percentile(took, [50, 99]))
    m["invalid_action_rate"] = 100.0 * sum(e.n_invalid for e in episodes) / max(n_steps, 1)
    m["counts.episodes"] = len(episodes)
    m["counts.steps"] = n_steps
    return m


def note_metrics(episodes: list[EpisodeLog]) -> dict:
    """notes.steps / notes.match / notes.first / notes.later (see the module doc); nothing when no output
    carried a note."""
    hits: list[list[bool]] = []
    for e in episodes:
        wrote = [dsl.note_and_action(s.raw)[0] for s in e.steps]
        if not any(wrote):
            continue
        truth = notes.episode_notes(e.scene, [s.action for s in e.steps])
        hits.append([w == t for w, t in zip(wrote, truth)])
    if not hits:
        return {}
    every = [h for ep in hits for h in ep]
    later = [h for ep in hits for h in ep[1:]]
    m = {"notes.steps": len(every), "notes.match": 100.0 * sum(every) / len(every),
         "notes.first": 100.0 * sum(ep[0] for ep in hits) / len(hits)}
    if later:
        m["notes.later"] = 100.0 * sum(later) / len(later)
    return m


def camera_metrics(episodes: list[EpisodeLog]) -> dict:
    """camera.* metrics (module docstring) of a camera run; empty for a run without one."""
    frames = [s.camera for e in episodes for s in e.steps if s.camera is not None]
    refused = sum(1 for e in episodes if e.refused is not None)
    if not frames and not refused:
        return {}
    m = {"camera.refused": refused, "camera.frames": len(frames),
         "camera.tags_from_prior": sum(1 for c in frames if c.get("tags_from_prior"))}
    took = [c["perceive_s"] for c in frames]
    errs = [c["gripper_err_px"] for c in frames if c.get("gripper_err_px") is not None]
    if took:
        m["camera.perceive_s.p50"], m["camera.perceive_s.p99"] = (round(float(v), 4) for v in np.percentile(took, [50, 99]))
    if errs:
        m["camera.gripper_err_px.p50"], m["camera.gripper_err_px.p95"] = (round(float(v), 1) for v in np.percentile(errs, [50, 95]))
        m["camera.gripper_within_cell"] = round(100.0 * float(np.mean([e <= 20.0 for e in errs])), 1)
    return m


def shield_counts(episodes: list[EpisodeLog]) -> dict:
    """How often the shield stepped in: all regimes and per regime."""
    def count(eps, kind):  # a GRIP the shield deferred is no detour of a MOVE: counted apart
        return sum(1 for e in eps for s in e.steps if s.shield is not None and s.shield.kind == kind and not s.shield.deferred)

    m = {"shield.detours": count(episodes, "detour"), "shield.stops": count(episodes, "stop"),
         "shield.deferred": sum(1 for e in episodes for s in e.steps if s.shield is not None and s.shield.deferred),
         "shield.moves": sum(1 for e in episodes for s in e.steps
                             if s.shield is not None and s.shield.proposed.startswith("MOVE("))}
    for r in REGIMES:
        eps = [e for e in episodes if e.spec.regime == r]
        if eps:
            m[f"shield.{r}.detours"], m[f"shield.{r}.stops"] = count(eps, "detour"), count(eps, "stop")
    return m


def shield_table(m: dict) -> str:
    """Per-regime shield interventions of a shielded run ("" for a raw run)."""
    t = tables.shield(m)
    if t is None:
        return ""
    return (tables.markdown(t)
            + f"\n\nReachable episodes ended by a shield stop: {tables.fmt(m.get('reachable.shield_stop'))} %"
            + (f"; GRIPs deferred until a detoured MOVE arrived: {int(m['shield.deferred'])}" if "shield.deferred" in m else ""))


def markdown_table(rows: dict[str, dict], with_paper: bool = True) -> str:
    """Rows {name: metrics} in the paper's column order, optionally under the paper's own rows."""
    return tables.markdown(tables.metrics(rows, with_paper))


def regime_table(m: dict) -> str:
    return tables.markdown(tables.regimes(m))


def episode_record(e: EpisodeLog) -> dict:
    return {
        "regime": e.spec.regime,
        "seed": e.spec.seed,
        "label": e.scene.label,
        "instruction": e.scene.instruction,
        "outcome": e.outcome,
        "success": e.success,
        "declared": e.declared,
        "n_steps": len(e.steps),
        "steps": [
            {"t": s.t, "raw": s.raw, "action": s.action, "error": s.error, "event": s.event, "teacher": s.teacher,
             "gripper": [round(s.state.gripper[0], 1), round(s.state.gripper[1], 1)], "held": s.state.held,
             **({"shield": s.shield.record()} if s.shield is not None else {}),
             **({"guard": s.guard.record()} if s.guard is not None else {}),
             **({"camera": {k: v for k, v in s.camera.items() if k != "perceive_s"}} if s.camera is not None else {})}
            for s in e.steps
        ],
        **({"shield_detours": e.n_detours} if e.shielded else {}),
        **({"refused": e.refused} if e.refused is not None else {}),
    }


def episode_specs(split: str, per_regime: int, regimes=REGIMES, start: int = 0,
                  wording: str = "templates") -> list[EpisodeSpec]:
    return [EpisodeSpec(r, split_seed(split, start + i), wording) for r in regimes for i in range(per_regime)]


def json_metrics(m: dict) -> dict:
    """Metrics for JSON: an undefined rate (NaN, e.g. unreachable.detect of a reachable-only run) is null."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in m.items()}


def metrics_from_json(m: dict) -> dict:
    """The inverse of `json_metrics`: a stored null rate is NaN again, so tables print it as n/a."""
    return {k: float("nan") if v is None else v for k, v in m.items()}


def write_results(out: Path, episodes: list[EpisodeLog], name: str, extra: dict | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    m = compute_metrics(episodes)
    (out / "metrics.json").write_text(json.dumps(json_metrics({**m, **(extra or {})}), indent=2, sort_keys=True,
                                                 allow_nan=False))
    shield = shield_table(m)
    (out / "metrics.md").write_text(f"{markdown_table({name: m})}\n\n{regime_table(m)}\n"
                                    + (f"\nShield interventions:\n\n{shield}\n" if shield else ""))
    with open(out / "episodes.jsonl", "w") as f:
        for e in episodes:
            f.write(json.dumps(episode_record(e)) + "\n")
    return m


@dataclass
class EvalArgs:
    """Closed-loop evaluation with the paper's metric suite (metrics.json, metrics.md, episodes.jsonl)."""

    policy: str = "default"
    """teacher | rule (the prompt-rule script) | random | hf:RUN_OR_PATH | openai:URL | default (the shipped adapter if present, else teacher)"""
    episodes_per_regime: int = 100
    """episodes for each regime"""
    split: str = "test"
    """seed split: train | val | test"""
    regimes: tuple[str, ...] = REGIMES
    """which regimes to run"""
    wording: str = "templates"
    """the instructions' language (docs/wording.md): templates (the project's own) | held-out (families no
    training data holds) | train (the training families)"""
    out: Path | None = None
    """output directory (default runs/eval__<policy>__<split>__<time>)"""
    batch_size: int = 32
    """episodes stepped together (one policy call per step)"""
    start: int = 0
    """index of the first seed in the split"""
    watch: bool = False
    """show the first episodes live in the terminal"""
    model: str | None = None
    """openai: model name to send (default: the one model the server lists; several need --model)"""
    profile: str | None = None
    """openai: prompt profile the served model was trained with (default: the server's /v1/models card, else paper)"""
    history: str | None = None
    """openai: prompt history mode, none | actions | frames:K (default: the server's card, else actions)"""
    concurrency: int = 16
    """openai: requests in flight at once"""
    thinking_off: bool = True
    """openai: send chat_template_kwargs {"enable_thinking": false}, as training rendered the chat template
    (--no-thinking-off: send none, for servers that refuse the field)"""
    constrained: bool = False
    """hf: grammar-constrained decoding (always a valid action; reported apart, the paper counts malformed outputs)"""
    color: bool = True
    """with --watch: ANSI colours on a terminal (--no-color: plain characters)"""
    shield: bool = False
    """check every MOVE against the raster first (detour or stop, docs/results.md); reported as <policy>+shield"""
    guard: bool = False
    """the progress guard: a MOVE already proposed from the same place is replaced by the model's best other
    candidate (hf: policies; acting/guard.py); reported as <policy>+guard"""
    camera: str = "none"
    """none: the policy reads the simulator's raster | synthetic: what perception makes of the synthetic rig's
    photo of each state (real/camera_eval.py: the deploy path, its parallax fitted first); reported as
    <policy>+camera"""
    ray: str | None = None
    """run the episodes as Ray tasks, sharded by seed, on this cluster address ('local' starts a local Ray);
    the same episodes.jsonl and metrics.json as a serial run but wall_s (and an hf: model's capability line,
    which names the worker's threads)"""
    shard_episodes: int = 50
    """with --ray: consecutive episodes per task (an hf: model is loaded once per worker, not per task)"""
    ray_gpus: float = 0.0
    """with --ray: GPUs each task asks for (1 for an hf: model on GPU nodes; 0: the tasks run on CPUs)"""

    def __post_init__(self):
        check_run_args(self.policy, self.split, self.start, self.episodes_per_regime, "--episodes-per-regime")
        require(self.wording in WORDINGS, f"--wording {self.wording!r}: choose one of {', '.join(WORDINGS)}")
        require(bool(self.regimes), "--regimes: give at least one regime")
        require(self.camera in ("none", "synthetic"), f"--camera {self.camera!r}: choose none or synthetic")
        bad = [r for r in self.regimes if r not in REGIMES]
        require(not bad, f"--regimes {' '.join(bad)}: choose from {', '.join(REGIMES)}")
        require(self.batch_size >= 1, f"--batch-size {self.batch_size}: must be at least 1")
        require(not self.constrained or self.policy.startswith("hf:") or self.policy == "default",
                f"--constrained with --policy {self.policy}: grammar-constrained decoding needs an hf: policy "
                "(an openai: endpoint or the teacher would ignore it)")
        check_options(self.policy, self.model, self.profile, self.history, self.concurrency)
        require(self.shard_episodes >= 1, f"--shard-episodes {self.shard_episodes}: must be at least 1")
        require(self.ray_gpus >= 0, f"--ray-gpus {self.ray_gpus}: must be at least 0")
        # one random stream runs through the whole serial batch: shards would draw other actions
        require(self.ray is None or not self.policy.startswith("random"),
                f"--ray with --policy {self.policy}: its single random stream spans the whole run, so sharded "
                "episodes would differ from a serial run; run it without --ray (it is cheap)")


def check_run_args(policy: str, split: str, start: int, episodes: int, episodes_flag: str) -> None:
    """The checks `eval` and `demo` share: a known policy spec, split, seed range and episode count."""
    require(split in SPLITS, f"--split {split!r}: choose one of {', '.join(SPLITS)}")
    require(episodes >= 1, f"{episodes_flag} {episodes}: must be at least 1")
    require(0 <= start and start + episodes <= SPLIT_SIZE,
            f"--start {start}: seed indices run from 0 to {SPLIT_SIZE - 1} within a split")
    if policy != "default":
        check_spec(policy)


def policy_facts(policy) -> dict:
    """What the results say about the policy that ran: what it reads, and the capability line of the
    machine it ran on. Taken where the policy runs, so a Ray worker reports its own."""
    reads = None
    if getattr(policy, "profile", None) is not None:
        from ..acting.prompts import READS

        reads = "the 96x54 frame as an image" if getattr(policy, "vision", False) else READS[policy.profile]
    cap = getattr(policy, "capability", None)
    return {"reads": reads, "capability": cap.line() if cap is not None else None}


def reported_name(spec: str, a: EvalArgs) -> str:
    """The name results are reported under: the resolved spec, with what changes the decisions appended
    (+constrained for an hf: model, as `HFPolicy.name` has it; +shield, +guard), so such runs never mix
    with raw rows."""
    name = spec + "+constrained" if a.constrained and spec.startswith("hf:") else spec
    name = name + "+shield" if a.shield else name
    name = name + "+guard" if a.guard else name
    return name + "+camera" if a.camera != "none" else name


@dataclass(frozen=True)
class EvalShard:
    """Consecutive episodes of an eval run: everything a Ray task needs (the policy by its resolved spec)."""

    policy: str
    options: tuple[tuple[str, object], ...]
    specs: tuple[EpisodeSpec, ...]
    batch_size: int
    shield: bool
    guard: bool
    camera: Callable | None = None  # `run_episodes`' camera factory (`--camera`), None for the simulator's raster


def _shield(on: bool, camera) -> Shield | None:
    """The run's shield: none, the simulator raster's, or a camera's perceived raster's (wider margins)."""
    if not on:
        return None
    return Shield.perceived() if camera is not None else Shield()


def run_shard(job: EvalShard) -> tuple[list[EpisodeLog], dict]:
    """One shard's episodes and the facts of the policy that ran them (`policy_facts`)."""
    policy = worker_policy(job.policy, **dict(job.options))
    logs = run_episodes(policy, list(job.specs), batch_size=job.batch_size,
                        want_rgb=getattr(policy, "wants_rgb", False), shield=_shield(job.shield, job.camera),
                        guard=job.guard, camera=job.camera)
    return logs, policy_facts(policy)


def ray_rollouts(a: EvalArgs, spec: str, options: dict, specs: list[EpisodeSpec], on_episode=None, camera=None
                 ) -> tuple[list[EpisodeLog], dict]:
    """`specs` cut into shards of `a.shard_episodes` and run as Ray tasks; the logs come back in spec
    order, with the first shard's policy facts. One progress bar over all shards."""
    from tqdm.auto import tqdm

    n = a.shard_episodes
    jobs = [EvalShard(spec, tuple(sorted(options.items())), tuple(specs[i:i + n]), a.batch_size, a.shield, a.guard,
                      camera)
            for i in range(0, len(specs), n)]
    logs: list[list[EpisodeLog]] = [[] for _ in jobs]
    facts: list[dict] = [{} for _ in jobs]
    results = ray_tasks.run(run_shard, jobs, a.ray, num_gpus=a.ray_gpus)
    bar = tqdm(total=len(specs), unit="ep", desc="eval", file=sys.stderr, smoothing=0.1)
    for i, (shard_logs, shard_facts) in results:
        logs[i], facts[i] = shard_logs, shard_facts
        if on_episode is not None:
            for k, log in enumerate(shard_logs):
                on_episode(i * n + k, log)
        bar.update(len(shard_logs))
    bar.close()
    return [log for shard in logs for log in shard], facts[0]


def checked_policy(spec: str, options: dict):
    """The policy, loaded; an openai:URL with no server fails now, in one short try."""
    policy = load_policy(spec, **options)
    if hasattr(policy, "check_endpoint"):
        policy.check_endpoint()
    return policy


def serial_rollouts(a: EvalArgs, policy, specs: list[EpisodeSpec], on_episode=None, camera=None
                    ) -> tuple[list[EpisodeLog], dict]:
    """All of `specs` in this process, one policy stepping `a.batch_size` episodes together."""
    episodes = run_episodes(policy, specs, batch_size=a.batch_size, want_rgb=getattr(policy, "wants_rgb", False),
                            on_episode=on_episode, progress="eval", shield=_shield(a.shield, camera),
                            guard=a.guard, camera=camera)
    return episodes, policy_facts(policy)


def cli_main(argv: list[str], cameras: dict[str, Callable] | None = None) -> int:
    """`asciivla eval`; `cameras` maps each `--camera` name but "none" to its `run_episodes` camera factory
    (the real-world layer's, which `asciivla.cli` hands in: evaluation sits below it)."""
    a = parse_args(EvalArgs, argv, "eval")
    camera = None if a.camera == "none" else (cameras or {}).get(a.camera)
    require(a.camera == "none" or camera is not None,
            f"--camera {a.camera}: this entry point has no camera path (run it as `asciivla eval`)")
    kw = (dict(model=a.model, profile=a.profile, history=a.history, concurrency=a.concurrency,
               thinking_off=a.thinking_off) if a.policy.startswith("openai:") else {})
    if a.constrained:
        kw["constrained"] = True
    spec = resolve_spec(a.policy)
    # serial: loaded before the clock starts; with --ray the tasks load it (an endpoint they call is checked now)
    policy = checked_policy(spec, kw) if not a.ray or spec.startswith("openai:") else None
    on_episode = None
    if a.watch:
        from .live import show_episode

        def on_episode(i, log):  # noqa: F811 - the live view of finished episodes
            if i < 5:
                show_episode(log, color=None if a.color else False)

    name = reported_name(spec, a)
    safe = name.replace("/", "_").replace(":", "-")[-60:]
    out = a.out or run_dir("eval", safe, a.split)
    specs = episode_specs(a.split, a.episodes_per_regime, a.regimes, a.start, a.wording)
    t0 = time.time()
    # with --ray, wall_s counts Ray's start and the workers' loads
    episodes, facts = (ray_rollouts(a, spec, kw, specs, on_episode, camera) if a.ray
                       else serial_rollouts(a, policy, specs, on_episode, camera))
    wall = time.time() - t0
    reads, cap = facts["reads"], facts["capability"]
    info = {"policy": name, "split": a.split, "wording": a.wording, "wall_s": round(wall, 1), "batch_size": a.batch_size,
            "reads": reads, "shield": a.shield,
            "guard": a.guard, **({"camera": a.camera} if a.camera != "none" else {}),
            **({"capability": cap} if cap is not None else {})}
    m = write_results(out, episodes, name, info)
    if reads:
        print(f"the model reads {reads}; wording {a.wording}; shield {'on' if a.shield else 'off'}; guard {'on' if a.guard else 'off'}")
    if cap is not None:
        print(f"on this machine: {cap}")
    print(markdown_table({name: m}, with_paper=False))
    print()
    print(regime_table(m))
    if a.shield:
        print()
        print(shield_table(m))
    if a.guard:
        print(f"\nprogress guard: {int(m.get('guard.replaced', 0))} repeated MOVEs replaced by the model's next candidate, "
              f"{int(m.get('guard.stops', 0))} episodes stopped with its searches spent")
    if "camera.frames" in m:
        print(f"\ncamera path (synthetic rig, parallax fitted): {int(m['camera.refused'])} episodes ended by a refused frame; "
              + (f"perception p50 {m['camera.perceive_s.p50']:.3f} s a frame; gripper off by p50 {m['camera.gripper_err_px.p50']:.1f} px, "
                 f"p95 {m['camera.gripper_err_px.p95']:.1f} px ({m['camera.gripper_within_cell']:.1f} % of frames within one cell)"
                 if "camera.gripper_err_px.p50" in m else ""))
    if "notes.match" in m:
        print(f"\nnotes: {m['notes.match']:.1f} % of {int(m['notes.steps'])} steps name the clause the plan was on "
              f"(first steps {m['notes.first']:.1f} %, later steps {m.get('notes.later', float('nan')):.1f} %)")
    if "decision_s.p50" in m:
        print(f"\nper decision (one lockstep pass of up to {a.batch_size} episodes): p50 {m['decision_s.p50']:.3f} s, "
              f"p99 {m['decision_s.p99']:.3f} s")
    print(f"\n{len(episodes)} episodes in {wall:.1f} s; results in {out}")
    return 0
