"""The metric tables of an eval, built once and rendered as Markdown (`asciivla eval`, metrics.md,
the model card) or HTML (`asciivla report`).

Each builder returns a `Table`: a header, rows of cells (already formatted), and per row a class
(HTML only: "run" / "paper"). `markdown(t)` and `html_table(t, cls)` render it.
"""

from __future__ import annotations

import html as _html
from dataclasses import dataclass, field

from ..core.scene import REGIME_NAMES, REGIMES

PAPER_COLUMNS = (
    ("reachable.success", "Reachable Success (%) ↑"),
    ("reachable.collision", "Reachable Collision (%) ↓"),
    ("reachable.steps_all", "Reachable Steps (all) ↓"),
    ("unreachable.detect", "Unreach. Detect (%) ↑"),
    ("unreachable.subtype_acc", "Unreach. Subtype Acc. (%) ↑"),
    ("reachable.fp_unreachable", "Reachable FP Unreach. (%) ↓"),
)

# Stage-20 test rows of the paper's table, for side-by-side reading.
PAPER_ROWS = {
    "Qwen3-0.6B": (77.4, 13.1, 8.43, 94.9, 93.9, 5.7),
    "Qwen3-4B": (80.9, 13.1, 7.72, 97.4, 97.3, 5.4),
    "Qwen3-14B": (81.2, 12.3, 7.68, 97.8, 96.7, 6.2),
    "Qwen3-VL-4B-Instruct": (83.6, 8.6, 8.51, 97.4, 99.2, 6.0),
    "Llama-3.2-1B-Instruct": (63.9, 21.0, 7.81, 97.0, 93.6, 12.8),
    "Llama-3.2-3B-Instruct": (73.0, 18.1, 8.07, 97.9, 95.4, 5.8),
}


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]] = field(default_factory=list)
    classes: list[str] = field(default_factory=list)  # per row, "" for none

    def add(self, cells: list, cls: str = "") -> None:
        self.rows.append([str(c) for c in cells])
        self.classes.append(cls)


def fmt(v, key: str = "") -> str:
    """A rate with one decimal, a step count with two; n/a for a missing value or NaN."""
    if not isinstance(v, (int, float)) or v != v:
        return "n/a"
    return f"{v:.2f}" if key.endswith("steps_all") else f"{v:.1f}"


def metrics(rows: dict[str, dict], with_paper: bool = True, paper_label: str = "paper: ") -> Table:
    """Rows {name: metrics} in the paper's column order, optionally above the paper's own rows."""
    t = Table(["Model", *(c for _, c in PAPER_COLUMNS)])
    for name, m in rows.items():
        t.add([name, *(fmt(m.get(k), k) for k, _ in PAPER_COLUMNS)], "run")
    if with_paper:
        for name, vals in PAPER_ROWS.items():
            t.add([paper_label + name, *(fmt(v, k) for (k, _), v in zip(PAPER_COLUMNS, vals))], "paper")
    return t


def regimes(m: dict) -> Table:
    """Episodes and success per regime, then the macro average."""
    t = Table(["Regime", "Episodes", "Success (%)"])
    for r in REGIMES:
        if f"per_regime.{r}.success" in m:
            t.add([REGIME_NAMES[r], int(m.get(f"counts.{r}", 0)), fmt(m[f"per_regime.{r}.success"])])
    if "macro_success" in m:
        t.add(["macro", int(m.get("counts.episodes", 0)), fmt(m["macro_success"])])
    return t


def shield(m: dict) -> Table | None:
    """Per-regime detours and stops of a shielded run; None for a raw run."""
    if "shield.detours" not in m:
        return None
    t = Table(["Regime", "Detours", "Stops"])
    for r in REGIMES:
        if f"shield.{r}.detours" in m:
            t.add([REGIME_NAMES[r], int(m[f"shield.{r}.detours"]), int(m[f"shield.{r}.stops"])])
    t.add(["all", f"{int(m['shield.detours'])} of {int(m.get('shield.moves', 0))} MOVEs", int(m["shield.stops"])])
    return t


def markdown(t: Table) -> str:
    lines = ["| " + " | ".join(t.header) + " |", "|" + "---|" * len(t.header)]
    lines += ["| " + " | ".join(r) + " |" for r in t.rows]
    return "\n".join(lines)


def html_table(t: Table, cls: str) -> str:
    head = "<tr>" + "".join(f"<th>{_html.escape(c)}</th>" for c in t.header) + "</tr>"
    body = "".join((f"<tr class={c}>" if c else "<tr>") + "".join(f"<td>{_html.escape(x)}</td>" for x in r) + "</tr>"
                   for r, c in zip(t.rows, t.classes))
    return f"<table class={cls}>{head}{body}</table>"
