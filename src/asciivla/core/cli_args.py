"""What every `asciivla` command shares: parsing its flags, and naming the run directory it makes."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Sequence

RUNS = Path("runs")


class ArgumentsChecked(Exception):
    """Raised by `parse_args` under `asciivla --check <command> ...`: the flags parsed and passed the
    command's own checks, and nothing is run."""


CHECK_ONLY = False  # set by `asciivla --check`


def parse_args(spec: Any, argv: Sequence[str], command: str) -> Any:
    """The flags of `asciivla <command>` as an instance of `spec` (a dataclass, or a Union of
    subcommands); `--help` prints the usage and exits. A value the dataclass's own check
    (`__post_init__`) refuses is an `InputError` (one line, exit 2), not tyro's boxed report."""
    import dataclasses

    import tyro

    from .errors import InputError

    check = getattr(spec, "__post_init__", None) if dataclasses.is_dataclass(spec) else None
    if check is None:
        parsed = tyro.cli(spec, args=list(argv), prog=f"asciivla {command}")
        if CHECK_ONLY:
            raise ArgumentsChecked(command)
        return parsed
    spec.__post_init__ = lambda self: None  # parse first, check after: tyro boxes errors raised inside it
    try:
        raw = tyro.cli(spec, args=list(argv), prog=f"asciivla {command}")
    finally:
        spec.__post_init__ = check
    try:
        check(raw)
    except ValueError as e:
        raise InputError(str(e)) from None
    if CHECK_ONLY:
        raise ArgumentsChecked(command)
    return raw


def given_flags(argv: Sequence[str]) -> set[str]:
    """The field names set on a command line (`--later-steps 0.3` and `--no-fresh` give later_steps, fresh)."""
    return {a[2:].split("=")[0].replace("-", "_").removeprefix("no_") for a in argv if a.startswith("--")}


def run_dir(*parts: object, root: Path = RUNS) -> Path:
    """`root/<part>__<part>__...__<YYYYmmdd-HHMMSS>`, the one naming of the run directories commands
    make up themselves: `runs/demo__<time>`, `runs/eval__<policy>__<split>__<time>`,
    `runs/deploy__<seed>__<time>`, `runs/play/<regime>__<seed>__<n>__<time>`."""
    return Path(root) / "__".join([*map(str, parts), time.strftime("%Y%m%d-%H%M%S")])
