"""The GPU training path's decisions, on a CPU: torch's CUDA queries and the launcher's rank variables
are mocked, and no model is built (the device, dtype and argument plumbing are what is tested)."""

from __future__ import annotations

import importlib.util
import inspect
import json
import weakref

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from asciivla.apps import dagger  # noqa: E402
from asciivla.apps.dagger import DaggerConfig  # noqa: E402
from asciivla.core.cli_args import parse_args  # noqa: E402
from asciivla.core.errors import InputError  # noqa: E402
from asciivla.inference import hardware  # noqa: E402
from asciivla.training import distributed, shared  # noqa: E402
from asciivla.training import trainer as trainer_mod  # noqa: E402
from asciivla.training.trainer import TrainConfig  # noqa: E402

RANK_VARS = ("RANK", "LOCAL_RANK", "WORLD_SIZE")


@pytest.fixture(autouse=True)
def one_process(monkeypatch):
    """Every test starts as a plain single-process run, whatever launched pytest."""
    for v in RANK_VARS:
        monkeypatch.delenv(v, raising=False)


def gpu(monkeypatch, available: bool, native_bf16: bool = True, cuda_build: str | None = "12.4"):
    """Mock torch's CUDA queries: a GPU (Ampere+ with `native_bf16`, else a T4-like one that can hold
    bf16 tensors but not compute in them) or none; `cuda_build` None is a CPU-only wheel."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: available)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported",
                        lambda including_emulation=True: available and (native_bf16 or including_emulation))
    monkeypatch.setattr(torch.version, "cuda", cuda_build)


def bitsandbytes(monkeypatch, installed: bool):
    """Mock whether bitsandbytes is installed, as the trainer looks it up (find_spec, never an import)."""
    real = importlib.util.find_spec

    def find_spec(name, *a):
        if name == "bitsandbytes":
            return real("json") if installed else None
        return real(name, *a)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


def one_line_exit_2(capsys, argv: list[str]) -> str:
    from asciivla.cli import main

    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in captured.err, captured.err
    return err


# --- --device -----------------------------------------------------------------------------------

@pytest.mark.parametrize("cuda_build, why", [(None, "is a CPU-only build"), ("12.4", "finds no CUDA device")])
def test_device_cuda_without_cuda_is_refused_in_one_line(monkeypatch, capsys, tmp_path, cuda_build, why):
    gpu(monkeypatch, False, cuda_build=cuda_build)
    err = one_line_exit_2(capsys, ["train", "--device", "cuda", "--data", str(tmp_path / "none"),
                                   "--out", str(tmp_path / "run")])
    assert err.startswith("asciivla train: --device cuda: torch ") and why in err and "--device cpu" in err
    assert not (tmp_path / "run").exists()  # refused before anything was read or made


def test_device_auto_without_cuda_trains_on_the_cpu_and_says_so(monkeypatch, capsys, tmp_path):
    gpu(monkeypatch, False, cuda_build=None)
    cfg = TrainConfig(out=tmp_path)
    assert trainer_mod.pick_device(cfg) == "cpu"
    out = capsys.readouterr().out
    assert out.splitlines() == [f"--device auto: training on the CPU (torch {torch.__version__} is a CPU-only build)"]
    args = trainer_mod.training_args(cfg, tmp_path, "cpu", hardware.train_precision("fp32", "cpu"))
    assert (args["use_cpu"], args["bf16"], args["fp16"]) == (True, False, False)


def test_device_auto_and_cpu_with_a_gpu(monkeypatch, capsys, tmp_path):
    gpu(monkeypatch, True)
    assert trainer_mod.pick_device(TrainConfig(out=tmp_path)) == "cuda"
    assert trainer_mod.pick_device(TrainConfig(out=tmp_path, device="cuda")) == "cuda"
    assert trainer_mod.pick_device(TrainConfig(out=tmp_path, device="cpu")) == "cpu"  # asked for: no GPU used
    assert capsys.readouterr().out == ""
    with pytest.raises(InputError, match="--device 'gpu'"):
        hardware.train_device("gpu")


# --- the dtype rule -------------------------------------------------------------------------------

@pytest.mark.parametrize("native_bf16, dtype, load, amp", [
    (True, "auto", "bf16", "bf16"),   # Ampere and later
    (False, "auto", "fp16", "fp16"),  # pre-Ampere: fp16 with the Trainer's loss scaling
    (True, "fp32", "fp32", "none"),
    (False, "fp32", "fp32", "none"),
])
def test_gpu_precision_and_the_trainer_arguments_it_gives(monkeypatch, tmp_path, native_bf16, dtype, load, amp):
    gpu(monkeypatch, True, native_bf16=native_bf16)
    p = hardware.train_precision(dtype, "cuda")
    assert (p.load, p.amp) == (load, amp)
    assert p.torch_dtype == {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32}[load]
    args = trainer_mod.training_args(TrainConfig(dtype=dtype), tmp_path, "cuda", p)
    assert (args["bf16"], args["fp16"], args["use_cpu"]) == (amp == "bf16", amp == "fp16", False)
    # the fast engine has no loss scaler: on a pre-Ampere GPU it stays fp32
    assert hardware.torch_dtype(dtype, "cuda", training=True) == (torch.bfloat16 if load == "bf16" else torch.float32)


def test_emulated_bf16_is_not_bf16(monkeypatch):
    """A T4 or V100 can hold bf16 tensors (torch's default is_bf16_supported() says True) but not compute in them."""
    gpu(monkeypatch, True, native_bf16=False)
    assert torch.cuda.is_bf16_supported() and not hardware.cuda_bf16()
    assert hardware.capability("cuda").dtype == "fp32"  # inference on such a GPU agrees
    with pytest.raises(InputError, match="--dtype bf16: this GPU has no native bf16"):
        hardware.train_precision("bf16", "cuda")


def test_cpu_precision_never_autocasts(monkeypatch, tmp_path):
    gpu(monkeypatch, True)  # a GPU is there, --device cpu was asked for
    p = hardware.train_precision("fp32", "cpu")
    assert (p.load, p.amp) == ("fp32", "none")
    args = trainer_mod.training_args(TrainConfig(), tmp_path, "cpu", hardware.train_precision("auto", "cpu"))
    assert (args["bf16"], args["fp16"], args["use_cpu"]) == (False, False, True)
    with pytest.raises(InputError, match="dtype 'fp16'"):
        hardware.train_precision("fp16", "cpu")


def test_memory_settings_reach_the_trainer_arguments(tmp_path):
    from transformers import TrainingArguments

    cfg = TrainConfig(batch_size=2, grad_accum=8, gradient_checkpointing=True)
    args = trainer_mod.training_args(cfg, tmp_path, "cpu", hardware.train_precision("fp32", "cpu"))
    assert (args["per_device_train_batch_size"], args["gradient_accumulation_steps"]) == (2, 8)
    name = "activation_checkpointing" if "activation_checkpointing" in args else "gradient_checkpointing"
    assert args[name] is True and args[f"{name}_kwargs"] == {"use_reentrant": False}
    assert set(args) <= set(inspect.signature(TrainingArguments).parameters)  # every key is one it takes


# --- --load-in-4bit and --device-map -------------------------------------------------------------

@pytest.mark.parametrize("flags", [["--load-in-4bit"], ["--device-map", "auto"]])
def test_large_model_options_need_a_gpu(monkeypatch, capsys, tmp_path, flags):
    gpu(monkeypatch, False, cuda_build=None)
    bitsandbytes(monkeypatch, True)
    err = one_line_exit_2(capsys, ["train", *flags, "--data", str(tmp_path / "none"), "--out", str(tmp_path / "run")])
    assert err == f"asciivla train: {flags[0]} needs a CUDA GPU: torch {torch.__version__} is a CPU-only build"
    gpu(monkeypatch, True)
    with pytest.raises(InputError, match="needs a CUDA GPU: --device cpu was asked for"):
        trainer_mod.check_gpu_options(parse_args(TrainConfig, [*flags, "--device", "cpu"], "train"))


def test_4bit_without_bitsandbytes_is_refused_in_one_line(monkeypatch, capsys, tmp_path):
    gpu(monkeypatch, True)
    bitsandbytes(monkeypatch, False)
    err = one_line_exit_2(capsys, ["train", "--load-in-4bit", "--data", str(tmp_path / "none"),
                                   "--out", str(tmp_path / "run")])
    assert err == "asciivla train: --load-in-4bit needs bitsandbytes (QLoRA): pip install 'asciivla[qlora]'"


@pytest.mark.parametrize("native_bf16, compute", [(True, torch.bfloat16), (False, torch.float16)])
def test_4bit_loads_nf4_on_this_ranks_gpu(monkeypatch, native_bf16, compute):
    gpu(monkeypatch, True, native_bf16=native_bf16)
    bitsandbytes(monkeypatch, True)
    monkeypatch.setenv("LOCAL_RANK", "3")
    cfg = TrainConfig(load_in_4bit=True)
    assert trainer_mod.check_gpu_options(cfg) == "cuda"
    kw = trainer_mod.load_kwargs(cfg, hardware.train_precision("auto", "cuda"), distributed.ranks())
    q = kw["quantization_config"]
    assert kw["device_map"] == {"": 3}
    assert (q.load_in_4bit, q.bnb_4bit_quant_type, q.bnb_4bit_use_double_quant, q.bnb_4bit_compute_dtype) == \
        (True, "nf4", True, compute)


def test_device_map_alone_and_under_several_processes(monkeypatch, capsys, tmp_path):
    gpu(monkeypatch, True)
    cfg = TrainConfig(device_map="auto")
    assert trainer_mod.check_gpu_options(cfg) == "cuda"
    precision = hardware.train_precision("auto", "cuda")
    assert trainer_mod.load_kwargs(cfg, precision, distributed.ranks()) == {"device_map": "auto"}
    assert trainer_mod.load_kwargs(TrainConfig(), precision, distributed.ranks()) == {}
    with pytest.raises(InputError, match="--device-map 'everywhere'"):
        trainer_mod.check_gpu_options(TrainConfig(device_map="everywhere"))
    monkeypatch.setenv("WORLD_SIZE", "2")
    err = one_line_exit_2(capsys, ["train", "--device-map", "auto", "--data", str(tmp_path / "none"),
                                   "--out", str(tmp_path / "run")])
    assert "--device-map spreads one model over this process's GPUs" in err


@pytest.mark.parametrize("flags", [["--load-in-4bit"], ["--device-map", "auto"], ["--device", "cuda"]])
def test_the_fast_engine_refuses_the_gpu_options(capsys, tmp_path, flags):
    err = one_line_exit_2(capsys, ["train", "--engine", "fast", *flags, "--data", str(tmp_path / "none"),
                                   "--out", str(tmp_path / "run")])
    assert f"--engine fast does not use {flags[0]} (only --engine trainer does)" in err


def test_the_fast_engine_refuses_several_processes(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(InputError, match="--engine fast trains in one process"):
        trainer_mod.check_engine_flags(TrainConfig(engine="fast"), set())
    trainer_mod.check_engine_flags(TrainConfig(engine="trainer"), set())


# --- the final save -------------------------------------------------------------------------------

class FakeTrainer:
    """What `save_final` touches of a Trainer, recording the calls in `events`."""

    def __init__(self, events: list, fsdp: bool, main: bool):
        self.events, self.is_fsdp_enabled, self.main = events, fsdp, main
        plugin = type("Plugin", (), {"set_state_dict_type": lambda _, t: events.append(t)})()
        self.accelerator = type("Acc", (), {"state": type("State", (), {"fsdp_plugin": plugin})(),
                                            "free_memory": lambda _: events.append("free_memory")})()

    def save_model(self, out):
        self.events.append("save_model")

    def is_world_process_zero(self):
        return self.main


class FakeProc:
    def __init__(self, events):
        self.events = events

    def save_pretrained(self, out):
        self.events.append("tokenizer")


@pytest.mark.parametrize("fsdp", [True, False])
@pytest.mark.parametrize("main", [True, False])
def test_final_save_runs_on_every_rank_with_the_full_state_dict(monkeypatch, tmp_path, fsdp, main):
    events: list = []
    monkeypatch.setattr(trainer_mod, "plot_losses", lambda out: events.append("plot"))
    trainer_mod.save_final(FakeTrainer(events, fsdp, main), FakeProc(events), tmp_path, {"model": "m"}, 7)
    expected = (["FULL_STATE_DICT"] if fsdp else []) + ["save_model"] + (["tokenizer", "plot"] if main else [])
    assert events == expected
    assert (tmp_path / "meta.json").exists() == main
    if main:
        assert json.loads((tmp_path / "meta.json").read_text()) == {"model": "m", "step": 7}


# --- ranks ----------------------------------------------------------------------------------------

def test_ranks_from_the_launchers_environment():
    assert distributed.ranks({}) == distributed.Ranks(0, 0, 1) and distributed.ranks({}).main
    r = distributed.ranks({"RANK": "5", "LOCAL_RANK": "1", "WORLD_SIZE": "8"})
    assert (r.rank, r.local_rank, r.world_size, r.main) == (5, 1, 8, False)


# --- DAgger's stage loop --------------------------------------------------------------------------

def stub_stages(monkeypatch, events: list, alive: list):
    """The stage loop with its work replaced by records: data, collection, training (a fake trainer
    whose liveness is checked when the next stage trains), evaluation, barriers and the CUDA cache."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "empty_cache", lambda: events.append("empty_cache"))
    monkeypatch.setattr(torch.distributed, "is_initialized", lambda: True)  # the launcher's group exists
    monkeypatch.setattr(torch.distributed, "barrier", lambda *a, **k: events.append("barrier"))
    monkeypatch.setattr(dagger, "generate", lambda gc: events.append("generate"))
    monkeypatch.setattr(dagger.data_mod, "read_manifest", lambda d: {"totals": {"rows": 7}})
    monkeypatch.setattr(dagger, "collect", lambda ref, out, *a, **k: events.append(f"collect {ref}"))
    monkeypatch.setattr(dagger, "build_mixture", lambda out, *a: {"config": {"mixture": {"dagger_rows": 1}}})
    monkeypatch.setattr(dagger, "_summaries", lambda cfg, stages: (cfg.out / "stages.md").write_text("table\n"))
    refs: list = []

    def train(cfg, data_dir, out, init_adapter):
        alive.append([w() is not None for w in refs])  # the earlier stages' trainers, when this one starts
        events.append(f"train {out.parent.name}")
        t = FakeTrainer(events, fsdp=False, main=True)
        refs.append(weakref.ref(t))
        return shared.TrainResult(out=out, steps=3, losses=[0.5], seconds=0.0, trainer=t)

    monkeypatch.setattr(dagger, "_train", train)
    monkeypatch.setattr(dagger, "_evaluate", lambda cfg, adapter, sd: events.append(f"eval {sd.name}") or
                        {"train": {"macro_success": 50.0}, "val": {"macro_success": 40.0}})


def test_stages_release_the_trainer_and_the_cuda_cache(monkeypatch, tmp_path):
    events, alive = [], []
    stub_stages(monkeypatch, events, alive)
    stages = dagger.run(DaggerConfig(out=tmp_path, model="tiny-qwen3", stages=1))
    assert [s["stage"] for s in stages] == [0, 1] and stages[1]["train_steps"] == 3
    assert alive == [[], [False]]  # stage 0's trainer does not live into stage 1
    per_stage = ["free_memory", "empty_cache", "eval", "empty_cache"]  # after training, and after evaluating
    assert [e.split()[0] for e in events if not e.startswith(("barrier", "generate", "collect"))] == \
        ["train"] + per_stage + ["train"] + per_stage


@pytest.mark.parametrize("rank", [0, 1])
def test_only_rank_0_collects_evaluates_and_writes(monkeypatch, tmp_path, capsys, rank):
    monkeypatch.setenv("RANK", str(rank))
    monkeypatch.setenv("LOCAL_RANK", str(rank))
    monkeypatch.setenv("WORLD_SIZE", "2")
    events, alive = [], []
    stub_stages(monkeypatch, events, alive)
    assert dagger.cli_main(["--out", str(tmp_path), "--model", "tiny-qwen3", "--stages", "1"]) == 0
    steps = [e for e in events if e.split()[0] in ("generate", "collect", "barrier", "train", "eval")]
    if rank == 0:
        assert steps == ["generate", "barrier", "train stage00", "eval stage00", "barrier",
                         f"collect hf:{tmp_path / 'stage00' / 'adapter'}", "barrier", "train stage01",
                         "eval stage01", "barrier"]
        assert (tmp_path / "config.json").exists() and (tmp_path / "stage01" / "done.json").exists()
    else:  # trains every stage, waits while rank 0 makes the data and evaluates, writes nothing, prints nothing
        assert steps == ["barrier", "train stage00", "barrier", "barrier", "train stage01", "barrier"]
        assert not (tmp_path / "config.json").exists() and not list(tmp_path.glob("stage*/done.json"))
        assert capsys.readouterr().out == ""


def test_memory_settings_reach_every_stage(tmp_path):
    cfg = parse_args(DaggerConfig, ["--out", str(tmp_path), "--batch-size", "2", "--grad-accum", "8",
                                    "--gradient-checkpointing"], "dagger")
    tcs = [dagger._train_config(cfg, tmp_path / f"d{k}", tmp_path / f"s{k}", None) for k in range(2)]
    assert [(t.batch_size, t.grad_accum, t.gradient_checkpointing) for t in tcs] == [(2, 8, True)] * 2
    assert dagger._train_config(DaggerConfig(), tmp_path, tmp_path, None).grad_accum == 1


def test_dagger_fast_engine_refuses_the_trainer_memory_flags(capsys, tmp_path):
    err = one_line_exit_2(capsys, ["dagger", "--engine", "fast", "--gradient-checkpointing",
                                   "--out", str(tmp_path / "run")])
    assert "--engine fast does not use --gradient-checkpointing" in err
    assert not (tmp_path / "run").exists()


def test_resume_accepts_an_older_config_and_a_change_of_checkpointing(tmp_path):
    cfg = DaggerConfig(out=tmp_path)
    dagger._check_config(cfg)
    old = json.loads((tmp_path / "config.json").read_text())
    for k in ("grad_accum", "gradient_checkpointing", "teacher"):  # a run started before these settings existed
        del old[k]
    (tmp_path / "config.json").write_text(json.dumps(old))
    dagger._check_config(cfg)
    dagger._check_config(DaggerConfig(out=tmp_path, gradient_checkpointing=True))  # e.g. to resume after an OOM
    with pytest.raises(ValueError, match=r"other settings \(grad_accum\)"):
        dagger._check_config(DaggerConfig(out=tmp_path, grad_accum=4))
