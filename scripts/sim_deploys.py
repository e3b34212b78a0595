"""`asciivla deploy --robot sim --camera synthetic` over a range of seeds, the policy loaded once.

    python scripts/sim_deploys.py --policy hf:models/smollm2-135m-ascii --regimes simple complex --seeds 1-16

Each run is exactly what `asciivla deploy --robot sim --camera synthetic --seed S --regime R` does (its
synthetic rig posed by the seed, the parallax fitted first, shield and guard on); one line per run, then
the successes and the refused frames per regime, and a JSON summary with `--out`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="default")
    ap.add_argument("--regimes", nargs="+", default=["simple"])
    ap.add_argument("--seeds", default="1-11", help="a range, e.g. 1-16")
    ap.add_argument("--out", type=Path, default=None, help="JSON summary")
    a = ap.parse_args(argv)
    from asciivla.policies import load_policy, resolve_spec
    from asciivla.real.deploy import DeployConfig, run_deploy

    policy = load_policy(resolve_spec(a.policy))
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for regime in a.regimes:
            for seed in _seeds(a.seeds):
                cfg = DeployConfig(robot="sim", camera="synthetic", policy=a.policy, seed=seed, regime=regime,
                                   log_dir=Path(tmp) / f"{regime}_{seed}", save_frames=False)
                res = run_deploy(cfg, policy=policy, log=lambda *_: None)
                runs.append({"regime": regime, "seed": seed, "stop": res.stop, "outcome": res.outcome,
                             "steps": res.steps, "actions": res.actions})
                print(f"{regime:8s} seed {seed:3d}: {res.stop:18s} {res.outcome or '-':10s} {res.steps:2d} steps", flush=True)
    for regime in a.regimes:
        mine = [r for r in runs if r["regime"] == regime]
        ok = sum(r["outcome"] == "success" for r in mine)
        refused = [r["seed"] for r in mine if r["stop"] == "perception_failure"]
        print(f"{regime}: {ok} of {len(mine)} succeeded; refused frames: {refused or 'none'}")
    if a.out:
        a.out.write_text(json.dumps({"policy": a.policy, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
