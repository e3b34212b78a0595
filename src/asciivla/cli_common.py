"""What every `asciivla` command shares: parsing its flags, and naming the run directory it makes."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

RUNS = Path("runs")


def parse_args(spec: Any, argv: Sequence[str], command: str) -> Any:
    """The flags of `asciivla <command>` as an instance of `spec` (a dataclass, or a Union of
    subcommands); `--help` prints the usage and exits."""
    import tyro

    return tyro.cli(spec, args=list(argv), prog=f"asciivla {command}")


def run_dir(*parts: object, root: Path = RUNS) -> Path:
    """`root/<part>__<part>__...__<YYYYmmdd-HHMMSS>`, the one naming of the run directories commands
    make up themselves: `runs/demo__<time>`, `runs/eval__<policy>__<split>__<time>`,
    `runs/deploy__<seed>__<time>`, `runs/play/<regime>__<seed>__<n>__<time>`."""
    return Path(root) / "__".join([*map(str, parts), time.strftime("%Y%m%d-%H%M%S")])
