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


def default_policy() -> tuple[str, str | None]:
    """(`hf:<shipped adapter>`, None) when it can run here, else ("teacher", why not)."""
    d = shipped_dir()
    if d is None:
        return "teacher", f"no trained controller in models/{SHIPPED_NAME}/"
    missing = [m for m in ("torch", "transformers", "peft") if importlib.util.find_spec(m) is None]
    if missing:
        return "teacher", f"the shipped controller needs {', '.join(missing)} (pip install 'asciivla[train]')"
    return f"hf:{d}", None


def default_policy_spec() -> str:
    """`hf:<shipped adapter>` when it exists and torch is importable, else the teacher."""
    return default_policy()[0]
