"""`asciivla demo`: a few closed-loop episodes across the five regimes, shown in the terminal.

The policy is the shipped LLM controller when the checkout has one (models/), else the A* teacher.
Every step's frame (PNG) and raster (text) is saved under the run directory.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from . import ascii as ascii_mod
from .rollout import EpisodeLog, EpisodeSpec, run_episodes
from .scene import REGIME_NAMES, REGIMES


@dataclass
class DemoArgs:
    """Closed-loop episodes across the regimes, shown step by step in the terminal."""

    policy: str = "default"
    """teacher | random | hf:RUN_OR_PATH | openai:URL | default (shipped adapter if present, else teacher)"""
    episodes: int = 1
    """episodes per regime"""
    split: str = "test"
    """seed split"""
    start: int = 0
    """first seed index in the split"""
    out: Path | None = None
    """run directory (default runs/demo__<time>)"""
    no_color: bool = False
    """plain characters, no ANSI colours"""
    delay: float = 0.0
    """seconds to pause after each shown step (e.g. 0.5 to watch)"""
    frames: bool = True
    """save every step's RGB frame as PNG"""


def _print_step(raster: str, header: str, color: bool, stream=sys.stdout) -> None:
    stream.write(header + "\n")
    stream.write((ascii_mod.colorize_ansi(raster) if color else raster) + "\n")
    stream.flush()


def show_episode(log: EpisodeLog, color: bool | None = None, delay: float = 0.0, stream=sys.stdout) -> None:
    """Print an episode: instruction, then each step's raster, raw output, parsed action and event."""
    color = stream.isatty() if color is None else color
    stream.write(f"\n=== {REGIME_NAMES[log.spec.regime]}  seed {log.spec.seed}  label {log.scene.label}\n")
    stream.write(f"instruction: {log.scene.instruction}\n")
    for s in log.steps:
        act = s.action if s.action is not None else f"INVALID ({s.error})"
        _print_step(s.raster, f"--- step {s.t}: output {s.raw!r} -> {act}  [{s.event}]", color, stream)
        if delay:
            time.sleep(delay)
    verdict = "SUCCESS" if log.success else "FAILURE"
    stream.write(f"=== outcome: {log.outcome} ({verdict}) after {len(log.steps)} steps\n")
    stream.flush()


def save_episode(log: EpisodeLog, out: Path, frames: bool = True) -> None:
    from . import render

    d = out / f"{log.spec.regime}_{log.spec.seed}"
    d.mkdir(parents=True, exist_ok=True)
    for s in log.steps:
        (d / f"step{s.t:02d}.txt").write_text(s.raster + "\n")
        if frames:
            import cv2

            cv2.imwrite(str(d / f"step{s.t:02d}.png"), render.render(log.scene, s.state, scale=0.5)[..., ::-1])
    (d / "episode.json").write_text(json.dumps({
        "regime": log.spec.regime, "seed": log.spec.seed, "instruction": log.scene.instruction, "label": log.scene.label,
        "outcome": log.outcome, "success": log.success, "actions": [s.raw for s in log.steps]}, indent=2))


def cli_main(argv: list[str]) -> int:
    import tyro

    from .evaluate import resolve_policy

    a = tyro.cli(DemoArgs, args=argv, prog="asciivla demo")
    spec, policy = resolve_policy(a.policy)
    out = a.out or Path("runs") / f"demo__{time.strftime('%Y%m%d-%H%M%S')}"
    out.mkdir(parents=True, exist_ok=True)
    from .generate import split_seed

    specs = [EpisodeSpec(r, split_seed(a.split, a.start + i)) for r in REGIMES for i in range(a.episodes)]
    print(f"asciivla demo: policy {spec}, {len(specs)} episodes ({a.episodes} per regime), run dir {out}")
    logs = run_episodes(policy, specs, batch_size=len(specs), want_rgb=getattr(policy, "wants_rgb", False))
    color = (not a.no_color) and sys.stdout.isatty()
    wins = 0
    for log in logs:
        show_episode(log, color=color, delay=a.delay)
        save_episode(log, out, a.frames)
        wins += log.success
    print(f"\n{wins}/{len(logs)} episodes succeeded with policy {spec}. Frames and rasters: {out}")
    return 0
