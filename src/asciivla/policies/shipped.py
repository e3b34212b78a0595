"""The controller shipped with the package (models/<name>/), used by `asciivla demo` and `eval`."""

from __future__ import annotations

import importlib.util
from pathlib import Path

SHIPPED_NAME = "smollm2-135m-ascii"


def shipped_dir() -> Path | None:
    """Directory of the shipped LoRA adapter run, if this checkout or install has one."""
    here = Path(__file__).resolve()
    for base in (here.parents[3] / "models", here.parents[1] / "models"):
        d = base / SHIPPED_NAME
        if (d / "meta.json").exists():
            return d
    return None


# The first bar of the cpu-controller issue: below it the adapter is shipped (the next training
# increment continues from it) but not made the default, so `asciivla demo` shows something that works.
# Lower bounds, then upper bounds (per cent): the first bar, false positives under the random
# policy's 41.0 % on the same held-out test episodes (docs/results.md), and at most 2 % invalid outputs.
READY = {"reachable.success": 30.0, "unreachable.detect": 80.0}
READY_AT_MOST = {"reachable.fp_unreachable": 41.0, "invalid_action_rate": 2.0}


def missed_bars(closed_loop: dict) -> list[str]:
    """The keys of READY / READY_AT_MOST that a ledger row's closed-loop metrics miss (or lack)."""
    c = closed_loop
    return ([k for k, v in READY.items() if c.get(k) is None or c[k] < v]
            + [k for k, v in READY_AT_MOST.items() if c.get(k) is None or c[k] >= v])


def shipped_only(rows: list[dict]) -> list[dict]:
    """The ledger rows whose adapter was shipped: a row with "shipped": false was measured (on val)
    and kept as history while the adapter stayed the one before it."""
    return [r for r in rows if r.get("shipped", True)]


def shipped_rows(ledger: Path) -> list[dict]:
    """`shipped_only` of a ledger.jsonl's rows."""
    from ..core.jsonl import read_jsonl

    return shipped_only(read_jsonl(ledger))


def not_ready(d: Path) -> str | None:
    """Why the adapter in `d` is not the default yet (its latest held-out eval is below READY), or None."""
    rows = shipped_rows(d / "ledger.jsonl")
    if not rows:
        return None  # an adapter shipped without a ledger: trust it
    c = rows[-1].get("closed_loop", {})
    bars = {**{k: f"< {v:.0f}%" for k, v in READY.items()}, **{k: f">= {v:.0f}%" for k, v in READY_AT_MOST.items()}}
    short = [f"{k} not measured" if c.get(k) is None else f"{k} {c[k]:.0f}% {bars[k]}" for k in missed_bars(c)]
    if not short:
        return None
    return (f"the shipped controller (increment {rows[-1]['increment']}, {rows[-1]['examples_total']:,} examples) is below "
            f"the bar for the default: {', '.join(short)}; watch it with --policy hf:{d}")


def default_policy() -> tuple[str, str | None]:
    """(`hf:<shipped adapter>`, None) when it can run here and is good enough, else ("teacher", why not)."""
    d = shipped_dir()
    if d is None:
        return "teacher", f"no trained controller in models/{SHIPPED_NAME}/"
    missing = [m for m in ("torch", "transformers", "peft") if importlib.util.find_spec(m) is None]
    if missing:
        return "teacher", f"the shipped controller needs {', '.join(missing)} (pip install 'asciivla[train]')"
    why = not_ready(d)
    if why:
        return "teacher", why
    return f"hf:{d}", None


def default_policy_spec() -> str:
    """`hf:<shipped adapter>` when it exists and torch is importable, else the teacher."""
    return default_policy()[0]


def summary(d: Path | None = None) -> str | None:
    """One line on the shipped controller's training and held-out raw results (its ledger's last shipped row: the
    model alone; the demo says beside it whether a shield runs)."""
    d = d or shipped_dir()
    ledger = d / "ledger.jsonl" if d is not None else None
    if ledger is None or not ledger.exists():
        return None
    rows = shipped_rows(ledger)
    if not rows:
        return None
    r, c = rows[-1], rows[-1].get("closed_loop", {})

    def pct(k: str) -> str:
        return "-" if c.get(k) is None else f"{c[k]:.0f}%"

    return (f"shipped controller: increment {r['increment']}, {r['examples_total']:,} training examples; on "
            f"{c.get('episodes', '?')} held-out episodes with instructions in {c.get('wording', 'templates')} wording (docs/wording.md), "
            f"the model alone (no shield): reachable success {pct('reachable.success')}, "
            f"collisions {pct('reachable.collision')}, UNREACHABLE detected {pct('unreachable.detect')} "
            f"(details: {d / 'README.md'})")
