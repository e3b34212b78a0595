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


def default_policy_spec() -> str:
    """`hf:<shipped adapter>` when it exists and torch is importable, else the teacher."""
    d = shipped_dir()
    if d is not None and importlib.util.find_spec("torch") is not None and importlib.util.find_spec("peft") is not None:
        return f"hf:{d}"
    return "teacher"
