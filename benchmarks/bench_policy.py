"""Closed-loop policy speed on CPU: batched lockstep rollouts against one observation at a time, same run.

    python benchmarks/bench_policy.py [--policy hf:smollm2-135m] [--episodes 8] [--batch 8] [--constrained]

Both modes roll the same episodes out with `rollout.run_episodes` (render -> ASCII -> prompt ->
greedy generate -> simulator step); greedy decoding is batch-invariant, so both take the same steps.
Prints policy steps/s for each mode and their ratio. The untuned embedded model mostly writes
malformed actions (one-step episodes); `--constrained` keeps every action valid, so episodes run longer.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from asciivla.acting.rollout import EpisodeSpec, run_episodes  # noqa: E402
from asciivla.core.scene import REGIMES  # noqa: E402
from asciivla.policies import load_policy  # noqa: E402


def timed(policy, specs, batch: int) -> tuple[int, float, list[str]]:
    t0 = time.perf_counter()
    logs = run_episodes(policy, specs, batch_size=batch)
    dt = time.perf_counter() - t0
    return sum(len(e.steps) for e in logs), dt, [s.raw for e in logs for s in e.steps]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="hf:smollm2-135m")
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--constrained", action="store_true")
    a = ap.parse_args()
    import torch

    t0 = time.perf_counter()
    policy = load_policy(a.policy, constrained=a.constrained)
    print(f"policy {a.policy} (constrained={a.constrained}) loaded in {time.perf_counter() - t0:.1f} s; "
          f"torch threads {torch.get_num_threads()}")
    specs = [EpisodeSpec(REGIMES[i % len(REGIMES)], 2_000_000_000 + i) for i in range(a.episodes)]
    timed(policy, specs[:1], 1)  # warm-up
    n1, t1, raw1 = timed(policy, specs, 1)
    nb, tb, rawb = timed(policy, specs, a.batch)
    print(f"one at a time: {n1} steps in {t1:.1f} s = {n1 / t1:.2f} policy steps/s")
    print(f"batched x{a.batch}: {nb} steps in {tb:.1f} s = {nb / tb:.2f} policy steps/s")
    print(f"ratio batched/single: {(nb / tb) / (n1 / t1):.2f}x; identical actions: {raw1 == rawb}")


if __name__ == "__main__":
    main()
