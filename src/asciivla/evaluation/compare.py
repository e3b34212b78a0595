"""`asciivla compare --runs RUN [RUN_B]`: the rates of evaluation runs with 95 % intervals, and whether two
policies differ beyond noise on the same episodes.

Each rate comes with its episode count and a Wilson score interval. Two runs over the same seeds
are compared episode by episode (paired): for every rate, the episodes where exactly one of the two
succeeded (b: only A, c: only B) give an exact two-sided McNemar test (binomial, p = 0.5), and a
difference counts as beyond noise at p < 0.05. Runs are `asciivla eval` (or dagger/demo) output
directories holding `episodes.jsonl`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import InputError
from ..core.jsonl import read_jsonl
from ..core.scene import REGIME_NAMES, REGIMES
from .tables import Table, markdown

Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of k successes in n trials, in % (nan, nan for n = 0)."""
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return 100 * max(0.0, mid - half), 100 * min(1.0, mid + half)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for b and c discordant pairs (1.0 when there are none)."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * tail)


# rate name -> (which episodes count, which of them are a "yes")
RATES = {
    "reachable success": (lambda e: e["label"] == "REACHABLE", lambda e: e["outcome"] == "success"),
    "reachable collision": (lambda e: e["label"] == "REACHABLE", lambda e: e["outcome"] == "collision"),
    "reachable FP unreachable": (lambda e: e["label"] == "REACHABLE", lambda e: e["outcome"] == "unreachable"),
    "unreachable detect": (lambda e: e["label"] != "REACHABLE", lambda e: e["outcome"] == "unreachable"),
    "unreachable detect + subtype": (lambda e: e["label"] != "REACHABLE",
                                     lambda e: e["outcome"] == "unreachable" and e["declared"] == e["label"]),
    **{f"{REGIME_NAMES[r]} success": ((lambda e, r=r: e["regime"] == r), lambda e: bool(e["success"]))
       for r in REGIMES},
    # multi-clause instructions: does the controller keep track of which part is done?
    **{f"reachable success, {n} clause{'s' * (n > 1)}": (
        (lambda e, n=n: e["label"] == "REACHABLE" and clauses(e) == n), lambda e: e["outcome"] == "success")
       for n in (1, 2, 3)},
}


@functools.lru_cache(maxsize=None)
def _plan_length(regime: str, seed: int, instruction: str) -> int | None:
    from ..core.scenes import generate_scene

    scene = generate_scene(seed, regime)
    return len(scene.plan) if scene.instruction == instruction else None


def clauses(episode: dict) -> int | None:
    """The number of clauses of an episode's instruction: the plan of the benchmark scene of its seed
    (None when the episode's instruction is not that scene's, e.g. a scene from elsewhere)."""
    return _plan_length(episode["regime"], int(episode["seed"]), episode.get("instruction", ""))


def read_episodes(run: Path) -> dict[tuple[str, int], dict]:
    """The episodes of a run directory, keyed by (regime, seed)."""
    path = Path(run) / "episodes.jsonl"
    if not path.exists():
        raise InputError(f"{run}: no episodes.jsonl (give an `asciivla eval` output directory)")
    try:
        out = {(e["regime"], int(e["seed"])): e for e in read_jsonl(path)}
    except ValueError as e:
        raise InputError(str(e)) from None
    if not out:
        raise InputError(f"{path}: no episodes")
    return out


@dataclass
class Row:
    rate: str
    k: list[int]
    n: list[int]
    b: int = 0  # episodes where only the first run says yes
    c: int = 0  # only the second
    p: float = float("nan")


def compare(runs: list[dict]) -> list[Row]:
    """One row per rate for one run, or for two runs paired on their common episodes."""
    if len(runs) == 2:
        common = sorted(set(runs[0]) & set(runs[1]))
        if not common:
            raise InputError("the two runs share no (regime, seed) episode: compare runs over the same seeds")
        runs = [{k: r[k] for k in common} for r in runs]
    rows = []
    for name, (counts, yes) in RATES.items():
        keys = [k for k in runs[0] if counts(runs[0][k])]
        if not keys:
            continue
        row = Row(name, [sum(yes(r[k]) for k in keys) for r in runs], [len(keys)] * len(runs))
        if len(runs) == 2:
            row.b = sum(yes(runs[0][k]) and not yes(runs[1][k]) for k in keys)
            row.c = sum(yes(runs[1][k]) and not yes(runs[0][k]) for k in keys)
            row.p = mcnemar_exact(row.b, row.c)
        rows.append(row)
    return rows


def _rate(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.1f} [{lo:.1f}, {hi:.1f}] ({k}/{n})"


def table(rows: list[Row], names: list[str]) -> str:
    """Markdown (`tables.markdown`): each rate with its 95 % Wilson interval, and for two runs the paired test."""
    paired = len(names) == 2
    t = Table(["rate", *(f"{n} (% [95 % CI] (k/n))" for n in names),
               *(["only first / only second", "McNemar p", "verdict"] if paired else [])])
    for r in rows:
        cells = [_rate(k, n) for k, n in zip(r.k, r.n)]
        if paired:
            cells += [f"{r.b} / {r.c}", f"{r.p:.3g}", "beyond noise" if r.p < 0.05 else "within noise"]
        t.add([r.rate, *cells])
    return markdown(t)


@dataclass
class CompareArgs:
    """Rates of one or two evaluation runs with 95 % Wilson intervals; two runs are also compared
    episode by episode on their common seeds (exact McNemar test)."""

    runs: tuple[Path, ...]
    """one or two run directories with episodes.jsonl (from `asciivla eval`)"""
    names: tuple[str, ...] = ()
    """column names (default: the directory names)"""


def cli_main(argv: list[str]) -> int:
    from ..core.cli_args import parse_args

    a = parse_args(CompareArgs, argv, "compare")
    if len(a.runs) not in (1, 2):
        raise InputError(f"give one or two run directories, not {len(a.runs)}")
    if a.names and len(a.names) != len(a.runs):
        raise InputError(f"{len(a.names)} names for {len(a.runs)} runs")
    runs = [read_episodes(r) for r in a.runs]
    names = list(a.names) or [Path(r).name for r in a.runs]
    if len(runs) == 2:
        print(f"{len(set(runs[0]) & set(runs[1]))} common episodes")
    print(table(compare(runs), names))
    return 0
