"""The one reader of the project's JSONL files (episodes.jsonl, train_log.jsonl, ledger.jsonl, steps.jsonl).

Blank lines are skipped. A last line that does not parse is skipped too: a run that is still writing
(an eval in progress, a training step being logged) or was killed mid-line leaves one. Any other line
that does not parse is an error naming the file and line, so a damaged ledger or log is not read as a
shorter one.
"""

from __future__ import annotations

import json
from pathlib import Path


def read_jsonl(path: str | Path, *, missing_ok: bool = True) -> list[dict]:
    """The records of a JSONL file, in order; [] for a missing file unless `missing_ok` is False."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        if missing_ok:
            return []
        raise
    lines = text.split("\n")
    last = max((i for i, line in enumerate(lines) if line.strip()), default=-1)
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except ValueError as e:
            if i == last:
                break  # being written (or cut short by a kill): not a record yet
            raise ValueError(f"{path}:{i + 1}: not a JSON line ({e})") from None
    return out
