"""LoRA training on tiny random models: losses logged, LoRA weights move, base weights stay, exact resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
pytest.importorskip("torch")
pytest.importorskip("peft")

from asciivla.acting.policy import TeacherPolicy  # noqa: E402
from asciivla.acting.rollout import EpisodeSpec, run_episodes  # noqa: E402


def make_dataset(out: Path, seeds=(0, 1, 2), regimes=("simple", "blocked"), rgb: bool = False, max_steps: int = 4) -> Path:
    """The first `max_steps` records of teacher rollouts as one dataset shard (+ 96x54 PNG frames)."""
    from asciivla.data import dataset

    logs = run_episodes(TeacherPolicy(), [EpisodeSpec(r, s) for r in regimes for s in seeds], want_rgb=rgb)
    for log in logs:
        log.steps = log.steps[:max_steps]
    dataset.write_dataset(out, logs, rgb=rgb, shard_episodes=len(logs))
    return out


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """Tiny presets are built once per module in a private cache (smollm2 keeps the shared one)."""
    d = tmp_path_factory.mktemp("cache")
    old = os.environ.get("ASCIIVLA_CACHE")
    os.environ["ASCIIVLA_CACHE"] = str(d)
    yield d
    if old is None:
        os.environ.pop("ASCIIVLA_CACHE", None)
    else:
        os.environ["ASCIIVLA_CACHE"] = old


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("data"))


def _split_params(model):
    lora = {n: p.detach().clone() for n, p in model.named_parameters() if "lora_" in n}
    base = {n: p.detach().clone() for n, p in model.named_parameters() if "lora_" not in n}
    return lora, base


@pytest.mark.parametrize("preset", ["tiny-qwen3", "tiny-llama"])
def test_lora_trains_only_adapter(preset, cache, data, tmp_path):
    import torch

    from asciivla.inference import hardware, loading
    from asciivla.training.trainer import TrainConfig, train

    base_model, _ = loading.load_base(loading.resolve_model(preset), False, hardware.torch_dtype())
    base_before = {n: p.detach().clone() for n, p in base_model.named_parameters()}
    cfg = TrainConfig(model=preset, data=data, out=tmp_path / "run", max_steps=3, batch_size=2, lr=5e-3,
                      save_steps=100, progress=False)
    res = train(cfg)
    assert res.steps == 3 and len(res.losses) == 3
    assert all(0 < x < 20 for x in res.losses)
    model = res.trainer.model
    lora, base = _split_params(model)
    assert lora, "no LoRA parameters"
    # lora_B starts at zero: training must have moved it.
    assert max(float(p.abs().max()) for n, p in lora.items() if "lora_B" in n) > 1e-4
    for n, p in base.items():
        key = n.replace("base_model.model.", "").replace(".base_layer", "")
        assert torch.equal(p, base_before[key]), f"base weight {n} changed"
    run = tmp_path / "run"
    meta = json.loads((run / "meta.json").read_text())
    assert meta["model"] == preset and meta["history"] == "actions" and meta["step"] == 3
    assert len(meta["data_manifest_sha256"]) == 64
    assert (run / "adapter_model.safetensors").exists() and (run / "loss.png").stat().st_size > 1000
    log = [json.loads(x) for x in (run / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3] and all("lr" in r for r in log)


def test_loss_masks_prompt(cache, data):
    """Only the action (and the end-of-turn token) carry labels."""
    import datasets

    from asciivla.inference import loading
    from asciivla.training.trainer import TextCollator

    tok = loading.load_tokenizer(loading.resolve_model("tiny-qwen3"))
    row = datasets.load_dataset("parquet", data_dir=str(data), split="train")[0]
    batch = TextCollator(tok, 4096)([row])
    labelled = batch["labels"][0][batch["labels"][0] != -100].tolist()
    assert tok.decode(labelled).strip() == row["completion"][0]["content"] + "<|im_end|>"
    assert batch["input_ids"].shape[1] > 300  # the raster is in the prompt


def test_exact_resume(cache, data, tmp_path):
    from asciivla.training.trainer import TrainConfig, train

    full = train(TrainConfig(model="tiny-qwen3", data=data, out=tmp_path / "a", max_steps=4, batch_size=2,
                             lr=5e-3, save_steps=2, save_total_limit=None, progress=False))
    assert (tmp_path / "a" / "checkpoint-2" / "meta.json").exists()
    # A run that was stopped after its step-2 checkpoint: same dir, later checkpoints gone.
    import shutil

    part = tmp_path / "b"
    shutil.copytree(tmp_path / "a" / "checkpoint-2", part / "checkpoint-2")
    lines = (tmp_path / "a" / "train_log.jsonl").read_text().splitlines()[:3]  # one line past the checkpoint
    (part / "train_log.jsonl").write_text("\n".join(lines) + "\n")
    resumed = train(TrainConfig(model="tiny-qwen3", data=data, out=part, max_steps=4, batch_size=2, lr=5e-3,
                                save_steps=2, save_total_limit=None, resume=True, progress=False))
    assert resumed.steps == 4
    assert len(resumed.losses) == 4
    assert resumed.losses == pytest.approx(full.losses, rel=1e-5, abs=1e-6)


def test_a_stop_signal_ends_a_trainer_run_with_a_checkpoint_of_its_step(cache, data, tmp_path, monkeypatch):
    """Ctrl-C (or SIGTERM) during a Trainer step: the step finishes, is checkpointed and logged, the run raises
    KeyboardInterrupt, and the same command resumes there with the straight run's losses."""
    import signal

    from transformers import Trainer

    from asciivla.training.trainer import TrainConfig, train

    def cfg(out):
        return TrainConfig(model="tiny-qwen3", data=data, out=out, max_steps=4, batch_size=2, lr=5e-3, save_steps=100,
                           progress=False)

    full = train(cfg(tmp_path / "a"))
    real, calls = Trainer.training_step, []

    def step_then_signal(self, *a, **k):  # Ctrl-C arrives during the second step
        calls.append(1)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return real(self, *a, **k)

    monkeypatch.setattr(Trainer, "training_step", step_then_signal)
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        train(cfg(tmp_path / "b"))
    assert signal.getsignal(signal.SIGINT) is before
    assert (tmp_path / "b" / "checkpoint-2").is_dir() and not (tmp_path / "b" / "checkpoint-3").exists()
    monkeypatch.setattr(Trainer, "training_step", real)
    rest = train(cfg(tmp_path / "b"))
    assert [json.loads(x)["step"] for x in (tmp_path / "b" / "train_log.jsonl").read_text().splitlines()] == [1, 2, 3, 4]
    assert rest.losses == pytest.approx(full.losses, rel=1e-5, abs=1e-6)


def test_vision_trains_a_step(cache, tmp_path):
    from asciivla.training.trainer import TrainConfig, train

    data = make_dataset(tmp_path / "vdata", seeds=(0,), regimes=("simple",), rgb=True, max_steps=2)
    res = train(TrainConfig(model="tiny-qwen2-vl", data=data, out=tmp_path / "vrun", vision=True, max_steps=1,
                            batch_size=2, save_steps=100, progress=False))
    assert res.steps == 1 and len(res.losses) == 1 and res.losses[0] > 0
    meta = json.loads((tmp_path / "vrun" / "meta.json").read_text())
    assert meta["vision"] is True


def test_vision_flag_must_match_model(cache, data, tmp_path):
    from asciivla.training.trainer import TrainConfig, train

    with pytest.raises(ValueError, match="--vision"):
        train(TrainConfig(model="tiny-qwen3", data=data, out=tmp_path / "x", vision=True, max_steps=1))


def test_cli_help_and_smoke(cache, data, tmp_path, capsys):
    from asciivla.training.trainer import cli_main

    with pytest.raises(SystemExit):
        cli_main(["--help"])
    assert "--gradient-checkpointing" in capsys.readouterr().out
    assert cli_main(["--model", "tiny-llama", "--data", str(data), "--out", str(tmp_path / "c"), "--max-steps", "2",
                     "--batch-size", "1", "--gradient-checkpointing", "--no-progress"]) == 0
    assert json.loads((tmp_path / "c" / "meta.json").read_text())["config"]["gradient_checkpointing"] is True


def test_init_adapter_continues_the_same_weights(cache, data, tmp_path):
    """DAgger's continued training: stage k starts from stage k-1's adapter, not a fresh one."""
    from safetensors.torch import load_file

    from asciivla.training.trainer import TrainConfig, train

    first = train(TrainConfig(model="tiny-qwen3", data=data, out=tmp_path / "a", max_steps=2, batch_size=2, lr=5e-3,
                              save_steps=100, progress=False))
    a = load_file(str(first.out / "adapter_model.safetensors"))
    # lr 0: the continued run must save exactly the weights it started from
    same = train(TrainConfig(model="tiny-qwen3", data=data, out=tmp_path / "b", max_steps=1, batch_size=2, lr=0.0,
                             init_adapter=first.out, save_steps=100, progress=False))
    b = load_file(str(same.out / "adapter_model.safetensors"))
    assert a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)
    moved = train(TrainConfig(model="tiny-qwen3", data=data, out=tmp_path / "c", max_steps=1, batch_size=2, lr=5e-3,
                              init_adapter=first.out, save_steps=100, progress=False))
    c = load_file(str(moved.out / "adapter_model.safetensors"))
    assert any(not bool((a[k] == c[k]).all()) for k in a)
    # and it did not start from scratch: lora_B is non-zero from the first step on
    assert moved.losses[0] < first.losses[0]


@pytest.mark.parametrize("engine, flag, value", [
    ("fast", "--grad-accum", "4"), ("fast", "--save-steps", "10"), ("fast", "--gradient-checkpointing", None),
    ("trainer", "--later-steps", "0.3"), ("trainer", "--extra-data", "data"), ("trainer", "--max-minutes", "5"),
    ("trainer", "--no-probe-at-start", None),
])
def test_each_engine_refuses_the_flags_it_would_ignore(tmp_path, capsys, engine, flag, value):
    from asciivla.cli import main

    argv = ["train", "--engine", engine, "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run"), flag]
    assert main(argv + ([value] if value is not None else [])) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"--engine {engine} does not use --{flag.removeprefix('--').removeprefix('no-')}" in err
    assert not (tmp_path / "run").exists()
