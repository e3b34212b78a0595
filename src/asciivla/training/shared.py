"""A training run's directory, written alike by both engines (`trainer.py`'s Trainer, `fast.py`).

    RUN/meta.json          model, base path, prompt history, data manifest sha256, config, versions
    RUN/train_log.jsonl    one line per optimizer step: step, loss, lr (the fast engine adds probe lines)
    RUN/loss.png           the loss per optimizer step
"""

from __future__ import annotations

import json
import platform
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path

from ..acting import prompts
from ..core.jsonl import read_jsonl
from ..data.dataset import manifest_sha256

META_VERSION = 1

# The reading task's defaults (`asciivla train --task reading`, docs/reading.md)
READING_ENCODING = "rulers"  # how the raster is shown to the reader when --encoding is not given
READING_EXAMPLES = 2000  # states along teacher rollouts on train-split seeds (~40 ms each to generate)
PROBE_STATES = {"act": 300, "reading": 60}  # held-out probe states when --probe-states is not given
PROBE_START = 500_000_000  # probe states: val seeds far from those a val evaluation uses (which start at 0)


@dataclass
class TrainResult:
    out: Path
    steps: int
    losses: list[float]
    seconds: float
    trainer: object = field(default=None, repr=False)


def release(result: TrainResult | None = None) -> None:
    """Free what a finished training run holds before the next one loads a model (DAgger's stages):
    the Trainer's model, optimizer and accelerator references are dropped, cycles collected, and
    torch's CUDA cache handed back, so stage k+1 (and the evaluation between) does not start on a
    GPU still filled by stage k."""
    import gc

    import torch

    trainer = result.trainer if result is not None else None
    if trainer is not None:
        accelerator = getattr(trainer, "accelerator", None)
        if accelerator is not None:
            accelerator.free_memory()  # the accelerator's own lists of prepared models and optimizers
        result.trainer = None
        del trainer, accelerator
    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()


def history(requested: str | None, manifest: dict) -> str:
    """The prompt history a run trains with and records: the one asked for, else the dataset's."""
    h = requested or manifest.get("history") or manifest.get("config", {}).get("history") or prompts.DEFAULT_HISTORY
    prompts.HistorySpec.parse(h)
    return h


def with_lora(model, cfg):
    """`model` with the run's LoRA adapter, for both engines: `--init-adapter`'s (its own rank and
    targets win, so a later stage continues the same weights), else a fresh one of `--lora-r`,
    `--lora-alpha`, `--lora-dropout` over `--target-modules` (comma-separated, or all-linear)."""
    from peft import LoraConfig, PeftModel, get_peft_model

    if cfg.init_adapter is not None:
        return PeftModel.from_pretrained(model, str(cfg.init_adapter), is_trainable=True)
    targets = cfg.target_modules if cfg.target_modules == "all-linear" else cfg.target_modules.split(",")
    return get_peft_model(model, LoraConfig(r=cfg.lora_r, lora_alpha=cfg.lora_alpha, lora_dropout=cfg.lora_dropout,
                                            target_modules=targets, task_type="CAUSAL_LM"))


def versions() -> dict:
    import peft
    import torch
    import transformers

    return {"python": platform.python_version(), "torch": torch.__version__,
            "transformers": transformers.__version__, "peft": peft.__version__}


def run_meta(cfg, engine: str, base_path: str, data_dirs: list[Path], history: str | None, **extra) -> dict:
    """What a run's meta.json records, either engine: eval, serve, play and deploy read the model,
    the base path, the prompt history and (fast engine) the profile from it; `extra` adds an engine's own
    (the fast engine: the task; a reading run, which has no dataset and no history, its encoding)."""
    return {"format_version": META_VERSION, "engine": engine, "model": cfg.model, "base_path": base_path,
            "history": history, "prompt_version": prompts.PROMPT_VERSION, "data": [str(d) for d in data_dirs],
            "data_manifest_sha256": manifest_sha256(data_dirs[0]) if data_dirs else None,
            "data_manifests": {str(d): manifest_sha256(d) for d in data_dirs},  # every directory trained on
            "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(cfg).items()},
            "versions": versions(), **extra}


def write_meta(path: Path, meta: dict, step: int) -> None:
    path.mkdir(parents=True, exist_ok=True)
    (path / "meta.json").write_text(json.dumps({**meta, "step": step}, indent=2, default=str) + "\n")


def log_rows(out: Path) -> list[dict]:
    """The lines of `train_log.jsonl` (none when there is no log yet)."""
    return read_jsonl(Path(out) / "train_log.jsonl")


def losses(out: Path) -> list[float]:
    """The logged loss of every optimizer step (the fast engine's probe lines have none)."""
    return [r["loss"] for r in log_rows(out) if "loss" in r]


def trim_log(out: Path, step: int, name: str = "train_log.jsonl") -> None:
    """On resume, drop the rows of log `name` past the checkpoint (they are about to be trained again)."""
    log = Path(out) / name
    if log.exists():
        keep = [r for r in read_jsonl(log) if r["step"] <= step]
        log.write_text("".join(json.dumps(r) + "\n" for r in keep))


def plot_losses(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in log_rows(out) if "loss" in r]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot([r["step"] for r in rows], [r["loss"] for r in rows], lw=1)
    ax.set(xlabel="optimizer step", ylabel="train/loss (action tokens)", yscale="log")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(Path(out) / "loss.png", dpi=100)
    plt.close(fig)


class StopRequest:
    """Ctrl-C or SIGTERM (a scheduler's stop) during a training loop, either engine's: the first asks the loop
    to stop after the step it is in, so that it saves a whole step and the same command resumes there with
    nothing lost; a second Ctrl-C stops at once. Outside the main thread (where signals cannot be caught), or
    not `enabled` (a run of several processes, whose ranks could see the signal at different steps), it does
    nothing."""

    def __init__(self, enabled: bool = True):
        self.asked, self._old, self.enabled = False, {}, enabled

    def __enter__(self):
        if self.enabled and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._ask)
        return self

    def _ask(self, signum, frame):
        if self.asked and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.asked = True
        print("\nstopping after this step, then saving (Ctrl-C again: stop now, losing the step)", flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)
        return False
