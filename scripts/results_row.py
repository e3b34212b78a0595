"""Print the docs/results.md first-table row of an eval's metrics.json (the docs test checks it).

    python scripts/results_row.py "NAME" docs/metrics/FILE.json "HARDWARE"

The row links its metrics file, so `tests/test_docs.py` reads the figures back from it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from asciivla.evaluation.compare import wilson
from asciivla.evaluation.tables import PAPER_COLUMNS, fmt


def row(name: str, path: Path, hardware: str) -> str:
    m = json.loads(path.read_text())
    n = int(m["counts.simple"] + m["counts.complex"])
    lo, hi = wilson(round(m["reachable.success"] * n / 100), n)
    per = int(m["counts.episodes"] // 5) if all(m.get(f"counts.{r}") == m["counts.episodes"] // 5
                                                for r in ("simple", "complex", "blocked", "narrow", "undefined")) else None
    link = Path("metrics") / path.name
    cells = [f"{name} ([metrics]({link}))", f"{m['reachable.success']:.1f} [{lo:.1f}, {hi:.1f}]",
             *(fmt(m[k], k) for k, _ in PAPER_COLUMNS[1:]),
             f"{m['counts.episodes']} ({per}/regime)" if per else f"{m['counts.episodes']} ()", hardware]
    return "| " + " | ".join(cells) + " |"


if __name__ == "__main__":
    if len(sys.argv) != 4:
        print(__doc__, file=sys.stderr)
        raise SystemExit(2)
    print(row(sys.argv[1], Path(sys.argv[2]), sys.argv[3]))
