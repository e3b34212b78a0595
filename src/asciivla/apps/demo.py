"""`asciivla demo`: a few closed-loop episodes across the five regimes, shown in the terminal.

The policy is the shipped LLM controller when the checkout has one (models/), else the A* teacher.
It runs what `asciivla deploy` runs: the progress guard (a MOVE already proposed from the same place is
replaced by the model's next candidate) and every MOVE past the safety shield; `--no-shield --no-guard`:
the raw controller. The guard is on by default since increment 16: on val it added 3 of 100 shielded
reachable episodes and lost none (docs/results.md). The header line says which, and each step the guard
changed says so.
Every step's frame (PNG) and raster (text) is saved under the run directory. On a terminal each
episode animates in place; piped or logged, each step is one line (`--full-frames` prints whole frames).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..acting.rollout import EpisodeLog, run_episodes
from ..core import dsl
from ..core.cli_args import parse_args, run_dir
from ..core.scene import REGIME_NAMES, REGIMES
from ..core.shield import Shield
from ..evaluation.evaluate import check_run_args, episode_specs
from ..evaluation.live import show_episode, shown_action, verdict_line
from ..policies import resolve_policy


@dataclass
class DemoArgs:
    """Closed-loop episodes across the regimes, shown step by step in the terminal."""

    policy: str = "default"
    """teacher | rule (the prompt-rule script) | random | hf:RUN_OR_PATH | openai:URL | default (shipped adapter if present, else teacher)"""
    episodes: int = 1
    """episodes per regime"""
    split: str = "test"
    """seed split"""
    start: int = 0
    """first seed index in the split"""
    out: Path | None = None
    """run directory (default runs/demo__<time>)"""
    color: bool = True
    """ANSI colours on a terminal (--no-color: plain characters)"""
    delay: float | None = None
    """seconds to pause after each step (default: 0.4 on a terminal, 0 when piped)"""
    frames: bool = True
    """save every step's RGB frame as PNG"""
    full_frames: bool = False
    """when stdout is not a terminal, print every step's whole frame (default there: one line per step)"""
    shield: bool = True
    """check every MOVE against the raster first (detour or stop), as `deploy` does; the policy is shown as
    <policy>+shield (--no-shield: the policy's MOVEs run unchecked)"""
    guard: bool = True
    """the progress guard, as `deploy` runs it: a MOVE the controller already proposed from the same place is
    replaced by its next candidate (hf: policies); shown as <policy>+guard (--no-guard: off)"""

    def __post_init__(self):
        check_run_args(self.policy, self.split, self.start, self.episodes, "--episodes")


def _guard_note(g) -> str:
    if g.stop:
        return f"  (guard: {g.proposed} again from here, its searches spent: stopped)"
    return f"  (guard: {g.proposed} again from here, ran its next candidate)"


def print_steps(log: EpisodeLog, stream=None) -> None:
    """An episode as one line per step (for logs and pipes), then its verdict line."""
    out = sys.stdout if stream is None else stream
    head = f"{REGIME_NAMES[log.spec.regime]} seed {log.spec.seed}"
    out.write(f"--- {head}: {log.scene.instruction}\n")
    for s in log.steps:
        note, raw = dsl.note_and_action(s.raw)  # the note shown apart, in brackets
        raw = raw.replace("\n", "\\n")
        action, event = shown_action(s)
        action = action if action is not None else f"INVALID ({s.error or 'did not parse'})"
        out.write(f"step {s.t:>2}  " + (f"[{note[len(dsl.NOTE_PREFIX):]}] " if note else "")
                  + f"{raw[:40]!r} -> {action}  [{event}]  {s.outcome}" + (_guard_note(s.guard) if s.guard else "") + "\n")
    out.write(verdict_line(log))
    out.flush()


def save_episode(log: EpisodeLog, out: Path, frames: bool = True) -> None:
    from ..core import render

    d = out / f"{log.spec.regime}_{log.spec.seed}"
    d.mkdir(parents=True, exist_ok=True)
    for s in log.steps:
        (d / f"step{s.t:02d}.txt").write_text(s.raster + "\n")
        if frames:
            import cv2

            cv2.imwrite(str(d / f"step{s.t:02d}.png"), render.render(log.scene, s.state, scale=0.5)[..., ::-1])
    (d / "episode.json").write_text(json.dumps({
        "regime": log.spec.regime, "seed": log.spec.seed, "instruction": log.scene.instruction, "label": log.scene.label,
        "outcome": log.outcome, "success": log.success, "actions": [s.raw for s in log.steps],
        **({"shield": [s.shield.record() for s in log.steps]} if log.shielded else {}),
        **({"guard": [s.guard.record() if s.guard else None for s in log.steps]}
           if any(s.guard for s in log.steps) else {})}, indent=2))


def cli_main(argv: list[str]) -> int:
    a = parse_args(DemoArgs, argv, "demo")
    spec, policy = resolve_policy(a.policy)
    shield = Shield() if a.shield else None
    name = spec + ("+shield" if a.shield else "") + ("+guard" if a.guard else "")
    out = a.out or run_dir("demo")
    out.mkdir(parents=True, exist_ok=True)
    specs = episode_specs(a.split, a.episodes, REGIMES, a.start)
    print(f"asciivla demo: policy {name}, shield {'on, as deploy runs it' if a.shield else 'off (--no-shield)'}, "
          f"progress guard {'on, as deploy runs it' if a.guard else 'off (--no-guard)'}, "
          f"{len(specs)} episodes ({a.episodes} per regime), run dir {out}")
    if spec.startswith("hf:"):
        from ..acting.prompts import READS

        profile = getattr(policy, "profile", "paper")
        print(f"  an LLM reads {READS[profile]} ({profile} prompt profile) and writes "
              "one DSL action per step; all episodes step together in one batch "
              "(`asciivla demo --policy teacher` shows the A* expert)")
        if getattr(policy, "capability", None) is not None:
            print(f"  on this machine: {policy.capability.line()}")
        from ..policies.shipped import shipped_dir, summary

        if shipped_dir() is not None and spec == f"hf:{shipped_dir()}" and summary():
            print(f"  {summary()}")
    t0 = time.perf_counter()
    logs = run_episodes(policy, specs, batch_size=len(specs), want_rgb=getattr(policy, "wants_rgb", False),
                        progress="demo episodes" if not spec == "teacher" else False, shield=shield, guard=a.guard)
    wall = time.perf_counter() - t0
    n_steps = sum(len(log.steps) for log in logs)
    if spec.startswith("hf:"):
        print(f"  {n_steps} decisions in {wall:.1f} s: {wall / max(1, n_steps):.2f} s per decision "
              f"({len(specs)} episodes batched), rendering and simulation included")
    tty = sys.stdout.isatty()
    color = a.color and tty
    delay = a.delay if a.delay is not None else (0.4 if tty else 0.0)
    wins = 0
    for log in logs:
        if tty or a.full_frames:
            show_episode(log, color=color, delay=delay)
        else:  # a pipe or a log file: whole frames would be thousands of lines
            print_steps(log)
        save_episode(log, out, a.frames)
        wins += log.success
    if shield is not None:
        print(f"shield: {sum(log.n_detours for log in logs)} detours, "
              f"{sum(log.outcome == 'shield_stop' for log in logs)} stops")
    if a.guard:
        print(f"progress guard: {sum(log.n_guarded for log in logs)} repeated MOVEs replaced by the model's next candidate")
    print(f"\n{wins}/{len(logs)} episodes succeeded with policy {name}. Frames and rasters: {out}")
    return 0
