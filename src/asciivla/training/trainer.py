"""`asciivla train`: LoRA supervised fine-tuning of an LLM (ASCII prompts) or a VLM (`--vision`, 96x54 image).

The data are the conversational prompt-completion records of `asciivla generate` (Parquet shards, one
row per decision step). The loss covers the assistant action only: each row is tokenized as the chat
template's generation prompt followed by the completion, with the prompt's labels masked, so the
tokens trained on are exactly those the policy generates after the same prompt at inference.
`--task reading` (fast engine) learns the reading task instead, on examples it generates (docs/reading.md);
`check_task` refuses what that task would not use.

Run directory:
    RUN/adapter_model.safetensors, adapter_config.json, tokenizer files    the final LoRA adapter
    RUN/meta.json                  model, data manifest sha256, config, versions (also in each checkpoint)
    RUN/checkpoint-N/              periodic checkpoints (optimizer, scheduler, RNG: exact resume)
    RUN/train_log.jsonl, loss.png  one line per optimizer step: step, loss, lr

Multi-GPU needs no code change: `accelerate launch -m asciivla.cli train ...` or `torchrun` (docs/training.md).
Every rank trains and takes part in the final save (FSDP gathers the full adapter there); rank 0 writes
the run directory's other files. `--device`, `--load-in-4bit` and `--device-map` are checked before
anything loads (`check_gpu_options`): a GPU asked for where torch has none is one line and exit 2.
"""

from __future__ import annotations

import importlib.util
import io
import json
import time
from dataclasses import dataclass
from pathlib import Path

from ..acting import prompts
from ..core.cli_args import given_flags, parse_args
from ..core.errors import InputError
from ..data import dataset as data_mod
from ..inference import hardware, loading
from . import distributed, shared
from .shared import TrainResult, plot_losses, trim_log, with_lora, write_meta


@dataclass
class TrainConfig:
    """LoRA fine-tuning of an LLM (or a VLM with --vision) on an asciivla dataset."""

    model: str = loading.SMOLLM2
    """hub ID, local path, or short name: smollm2-135m (embedded), tiny-qwen3, tiny-llama, tiny-qwen2-vl"""
    data: Path = Path("data")
    """dataset directory (from `asciivla generate`, `asciivla dagger` or `asciivla play`); not with --task reading"""
    out: Path = Path("runs/train")
    """run directory (adapter, checkpoints, meta.json, train_log.jsonl, loss.png)"""
    vision: bool = False
    """VLM mode: the 96x54 RGB frame replaces the ASCII raster in the prompt"""
    max_steps: int = -1
    """optimizer steps (-1: train for --epochs)"""
    epochs: float = 1.0
    """passes over the data when --max-steps is -1"""
    batch_size: int = 4
    """examples per device per micro-batch"""
    grad_accum: int = 1
    """micro-batches per optimizer step"""
    lr: float = 2e-4
    """peak learning rate (cosine decay after warmup)"""
    warmup_steps: int = 0
    """linear warmup steps"""
    lora_r: int = 16
    """LoRA rank"""
    lora_alpha: int = 32
    """LoRA scaling numerator"""
    lora_dropout: float = 0.05
    """dropout on the LoRA branch"""
    target_modules: str = "all-linear"
    """modules to adapt: all-linear, or a comma-separated list of names (q_proj,v_proj)"""
    max_length: int = 4096
    """longest tokenized example (longer ones keep their last tokens and a warning is printed)"""
    gradient_checkpointing: bool = False
    """recompute activations in the backward pass (less memory, ~30% slower)"""
    save_steps: int = 500
    """save a checkpoint every N optimizer steps"""
    save_total_limit: int | None = 3
    """keep at most this many checkpoints (None: all)"""
    resume: bool = False
    """continue from the last checkpoint in --out (also automatic when --out already has checkpoints)"""
    history: str | None = None
    """prompt history mode to record for inference (default: the dataset manifest's, else 'actions')"""
    init_adapter: Path | None = None
    """start from this LoRA adapter (a run dir or adapter dir) instead of a fresh one: how DAgger continues"""
    seed: int = 0
    """seed of LoRA init, data order and dropout"""
    progress: bool = True
    """show a progress bar"""
    engine: str = "trainer"
    """trainer: the Hugging Face Trainer (GPUs, accelerate/torchrun, --vision); fast: the lean CPU loop
    (bf16 base where supported, LM head at label positions only, length-grouped batches, probes)"""
    task: str = "act"
    """what is learnt: act (the controller's next action, from the --data rows) or reading (fast engine: the
    raster's entity list, `asciivla probe-reading`'s task, docs/reading.md; the examples are generated from
    train-split seeds, so no --data, --extra-data, --profile, --history, --later-steps or --objective other
    than sft; its probe scores greedy readings of val states; meta.json records the task and --encoding)"""
    encoding: str | None = None
    """--task reading: how the raster is shown to the reader: paper | cells | cells-48 | rulers (default rulers);
    recorded in meta.json, and `probe-reading --policy hf:RUN` reads with it"""
    reading_examples: int | None = None
    """--task reading: training states, every step of teacher rollouts on train-split seeds from index 0, the
    regimes in turn (default 2000; ~40 ms each to generate at the start, and again on resume); --epochs
    passes over them"""
    profile: str = prompts.DEFAULT_PROFILE
    """prompt profile (fast engine): paper (system prompt + the raster, the paper's), ways (the class raster
    and its entity list with way-round points and blocked marks; train it on --teacher ways data) or
    slots-facts (the shipped default's: the entity list, what the rasters show happened, and each entity's
    way or gap verdict; train it on --teacher via data); recorded in meta.json for eval/serve/deploy"""
    notes: bool = False
    """fast engine: the model writes the clause it is working on before each action ("Now: put blue on green
    target", `core.notes`), a chain-of-thought step whose label is the teacher's plan at that step (replayed
    from the dataset's seed and what ran); recorded in meta.json, and the policy then decodes it"""
    reword: int = 0
    """fast engine: K > 0 trains each row K more times, its instruction another training-family wording of
    the episode's plan (its seed's plan is the same whatever the words, and so is the teacher's label), so
    data collected under one wording meets the whole training vocabulary; held-out families never enter.
    Fixed by --seed; recorded in meta.json. 0 (default) keeps the wording each dataset was collected under"""
    extra_data: tuple[Path, ...] = ()
    """more dataset directories trained on together with --data (fast engine), e.g. DAgger stages"""
    later_steps: float = 1.0
    """fast engine: keep this fraction of the rows after an episode's first step (every first step is
    kept: it is where a scene's feasibility is judged, and unreachable episodes have no other); the
    choice is fixed by --seed, so a resumed run trains on the same rows"""
    dtype: str = "auto"
    """the base model's dtype, both engines: auto (bf16 where the CPU/GPU has bf16 units, else fp32; the trainer
    engine on a GPU without bf16: fp16 with loss scaling), bf16, fp32"""
    threads: int = 0
    """fast engine: torch CPU threads (0: torch's default, one per core)"""
    probe_every: int = 0
    """fast engine: score the held-out probe states every N optimizer steps (0: never); --task reading: greedy
    readings scored as probe-reading scores them (entities within one raster cell, colours, obstacle IoU, perfect)"""
    max_batch_tokens: int = 6144
    """fast engine: most padded tokens per batch (long prompts get smaller batches; 0: no limit)"""
    probe_at_start: bool = True
    """fast engine: also probe before the first step (the baseline point of the curve)"""
    probe_states: int | None = None
    """fast engine: number of held-out states (val-split seeds from index 5e8) in the probe: teacher states
    (default 300), or --task reading's reading states (default 60: a reading is ~110 greedy tokens, slow on a CPU)"""
    max_minutes: float | None = None
    """fast engine: stop (and save) after this much training time; rerunning resumes"""
    save_minutes: float = 5.0
    """fast engine: save the adapter and resume state this often"""
    schedule: str = "cosine"
    """fast engine: cosine (to 10% of --lr over the run) or constant after warmup"""
    fresh: bool = False
    """fast engine: ignore a resumable state.pt in --out and start over"""
    keep_state: bool = False
    """fast engine: keep state.pt (optimizer) after the run finishes"""
    resume_adapter: bool = False
    """fast engine: where --out holds no state.pt but an adapter and meta.json of the same settings (a landed
    run: adapter, meta.json, train_log.jsonl, no optimizer state), go on from the step meta.json records with
    fresh AdamW moments, the learning rate warmed up again over --warmup-steps; meta.json's `restarts` lists
    those steps. With a state.pt there, the exact resume is taken"""
    objective: str = "sft"
    """fast engine: sft (the teacher's action), unlikelihood (that, and the rejected action's first differing
    token pushed down) or dpo (DPO against the rejected action, reference log-probs computed once, plus
    --sft-weight x the teacher's cross-entropy); the last two need the consequence columns of dagger-collect"""
    ul_weight: float = 1.0
    """fast engine, --objective unlikelihood: weight of the unlikelihood term"""
    dpo_beta: float = 0.1
    """fast engine, --objective dpo: DPO's beta (how far from the reference the preference may pull)"""
    sft_weight: float = 1.0
    """fast engine, --objective dpo: weight of the teacher's cross-entropy beside the DPO loss"""
    device: str = "auto"
    """trainer engine: auto (the GPU where torch has CUDA, else the CPU, said in one line), cuda (refused
    where torch has no CUDA: never a silent CPU run) or cpu"""
    load_in_4bit: bool = False
    """trainer engine: QLoRA, the base model's layers in 4-bit NF4 (bitsandbytes; a CUDA GPU)"""
    device_map: str | None = None
    """trainer engine: spread the base model over this process's GPUs at load (auto, balanced,
    balanced_low_0, sequential); not in a run of several processes"""


# --- examples -------------------------------------------------------------------------------------

def split_prompt_completion(tok, prompt: list[dict], completion: list[dict]) -> tuple[str, str]:
    """(generation-prompt text, completion text) such that prompt + completion is the full chat."""
    p = loading.chat_prompt(tok, prompt)
    full = tok.apply_chat_template(prompt + completion, tokenize=False, **loading.CHAT_KWARGS)
    if not full.startswith(p):
        raise ValueError("the chat template renders the prompt differently with and without the answer")
    return p, full[len(p):]


class TextCollator:
    """Tokenize prompt and completion separately and mask the prompt's labels."""

    def __init__(self, tok, max_length: int):
        self.tok, self.max_length = tok, max_length
        self.truncated = 0

    def encode(self, prompt: list[dict], completion: list[dict]) -> tuple[list[int], list[int]]:
        p, c = split_prompt_completion(self.tok, prompt, completion)
        pi = self.tok(p, add_special_tokens=False)["input_ids"]
        ci = self.tok(c, add_special_tokens=False)["input_ids"]
        ids, labels = pi + ci, [-100] * len(pi) + ci
        if len(ids) > self.max_length:
            self.truncated += 1
            ids, labels = ids[-self.max_length:], labels[-self.max_length:]
        return ids, labels

    def __call__(self, rows: list[dict]) -> dict:
        import torch

        enc = [self.encode(r["prompt"], r["completion"]) for r in rows]
        n = max(len(i) for i, _ in enc)
        pad = self.tok.pad_token_id
        ids = torch.full((len(enc), n), pad, dtype=torch.long)
        labels = torch.full((len(enc), n), -100, dtype=torch.long)
        mask = torch.zeros((len(enc), n), dtype=torch.long)
        for k, (i, l) in enumerate(enc):
            ids[k, :len(i)], labels[k, :len(l)], mask[k, :len(i)] = torch.tensor(i), torch.tensor(l), 1
        return {"input_ids": ids, "attention_mask": mask, "labels": labels}


def png_to_image(data: bytes):
    from PIL import Image

    return Image.open(io.BytesIO(data)).convert("RGB")


class VisionCollator:
    """Chat with an image part in place of the raster; the processor expands the image tokens."""

    def __init__(self, processor, max_length: int):
        self.proc, self.max_length = processor, max_length
        self.proc.tokenizer.padding_side = "right"

    def __call__(self, rows: list[dict]) -> dict:
        images = [png_to_image(r["rgb96_png"]) for r in rows]
        texts, prompt_lens = [], []
        for r, img in zip(rows, images):
            prompt = prompts.vision_messages(r["prompt"])
            p, c = split_prompt_completion(self.proc, prompt, r["completion"])
            texts.append(p + c)
            prompt_lens.append(int(self.proc(text=[p], images=[img], return_tensors="pt")["input_ids"].shape[1]))
        enc = self.proc(text=texts, images=images, padding=True, return_tensors="pt")
        labels = enc["input_ids"].clone()
        labels[enc["attention_mask"] == 0] = -100
        for k, n in enumerate(prompt_lens):
            labels[k, :n] = -100
        enc["labels"] = labels
        if enc["input_ids"].shape[1] > self.max_length:
            raise ValueError(f"a vision example has {enc['input_ids'].shape[1]} tokens > --max-length {self.max_length}")
        return dict(enc)


# --- run directory (the files both engines write are in shared.py) ---------------------------

def last_checkpoint(out: Path) -> Path | None:
    ckpts = sorted(Path(out).glob("checkpoint-*"), key=lambda p: int(p.name.split("-")[1]) if p.name.split("-")[1].isdigit() else -1)
    return ckpts[-1] if ckpts else None


def _callback(out: Path, meta: dict):
    from transformers import TrainerCallback

    class RunFiles(TrainerCallback):
        """train_log.jsonl on each log, meta.json + loss.png beside each checkpoint."""

        def on_log(self, args, state, control, logs=None, **kw):
            if state.is_world_process_zero and logs and "loss" in logs:
                row = {"step": state.global_step, "loss": float(logs["loss"]), "lr": float(logs.get("learning_rate", 0.0))}
                with open(out / "train_log.jsonl", "a") as f:
                    f.write(json.dumps(row) + "\n")

        def on_save(self, args, state, control, **kw):
            if state.is_world_process_zero:
                write_meta(out / f"checkpoint-{state.global_step}", meta, state.global_step)
                plot_losses(out)

    return RunFiles()


def _stop_callback(stop: shared.StopRequest):
    """A Ctrl-C or SIGTERM (`shared.StopRequest`) ends the Trainer's run after the step it is in, with a
    checkpoint of that step, so that the same command resumes there."""
    from transformers import TrainerCallback

    class StopAfterStep(TrainerCallback):
        def on_step_end(self, args, state, control, **kw):
            if stop.asked:
                control.should_save = control.should_training_stop = True

    return StopAfterStep()


# --- training -------------------------------------------------------------------------------------

def _checkpointing_args(on: bool) -> dict:
    """Activation checkpointing, under whichever name this transformers version uses."""
    import inspect

    from transformers import TrainingArguments

    if not on:
        return {}
    name = "activation_checkpointing" if "activation_checkpointing" in inspect.signature(TrainingArguments).parameters \
        else "gradient_checkpointing"
    return {name: True, f"{name}_kwargs": {"use_reentrant": False}}


DEVICE_MAPS = ("auto", "balanced", "balanced_low_0", "sequential")


def check_gpu_options(cfg: TrainConfig) -> str:
    """The device the trainer engine trains on (`hardware.train_device`), after refusing, before
    anything loads, the large-model options where they cannot run: --load-in-4bit without a CUDA GPU
    or bitsandbytes (looked up, not imported), --device-map without a CUDA GPU or under several
    processes (each would spread its copy over all the GPUs the others use)."""
    device = hardware.train_device(cfg.device)
    if cfg.device_map is not None and cfg.device_map not in DEVICE_MAPS:
        raise InputError(f"--device-map {cfg.device_map!r}: use {', '.join(DEVICE_MAPS)}")
    asked = [f for f, on in (("--load-in-4bit", cfg.load_in_4bit), ("--device-map", cfg.device_map is not None)) if on]
    if asked and device != "cuda":
        why = hardware.cuda_missing() or "--device cpu was asked for"
        raise InputError(f"{' and '.join(asked)} need{'s' if len(asked) == 1 else ''} a CUDA GPU: {why}")
    if cfg.load_in_4bit and importlib.util.find_spec("bitsandbytes") is None:
        raise InputError("--load-in-4bit needs bitsandbytes (QLoRA): pip install 'asciivla[qlora]'")
    if cfg.device_map is not None and distributed.ranks().world_size > 1:
        raise InputError("--device-map spreads one model over this process's GPUs: leave it out under "
                         "torchrun/accelerate with several processes (each trains its own copy on its own GPU)")
    return device


def pick_device(cfg: TrainConfig) -> str:
    """`check_gpu_options`'s device, said in one line where --device auto lands on the CPU: the run
    goes on, but nobody should find out from its speed that there was no GPU."""
    device = check_gpu_options(cfg)
    if cfg.device == "auto" and device == "cpu":
        print(f"--device auto: training on the CPU ({hardware.cuda_missing()})")
    return device


def load_kwargs(cfg: TrainConfig, precision: hardware.Precision, ranks: distributed.Ranks) -> dict:
    """What `from_pretrained` gets beyond the dtype: --device-map, and for --load-in-4bit the QLoRA
    quantization (NF4, double quantization, computing in the run's autocast dtype) on this rank's GPU
    (a 4-bit model is placed while it loads; it cannot be moved afterwards)."""
    kw: dict = {}
    if cfg.device_map is not None:
        kw["device_map"] = cfg.device_map
    if cfg.load_in_4bit:
        import torch
        from transformers import BitsAndBytesConfig

        compute = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(precision.amp, torch.float32)
        kw["quantization_config"] = BitsAndBytesConfig(load_in_4bit=True, bnb_4bit_quant_type="nf4",
                                                       bnb_4bit_use_double_quant=True, bnb_4bit_compute_dtype=compute)
        kw.setdefault("device_map", {"": ranks.local_rank})
    return kw


def training_args(cfg: TrainConfig, out: Path, device: str, precision: hardware.Precision) -> dict:
    """The TrainingArguments of a run: the device (use_cpu), the mixed precision of the one dtype rule
    (`hardware.train_precision`: bf16, or fp16 with loss scaling on a GPU without bf16), the memory
    settings (--batch-size, --grad-accum, --gradient-checkpointing) and the schedule."""
    return dict(
        output_dir=str(out), max_steps=cfg.max_steps, num_train_epochs=cfg.epochs,
        per_device_train_batch_size=cfg.batch_size, gradient_accumulation_steps=cfg.grad_accum,
        learning_rate=cfg.lr, lr_scheduler_type="cosine", warmup_steps=cfg.warmup_steps,
        logging_steps=1, save_strategy="steps", save_steps=cfg.save_steps, save_total_limit=cfg.save_total_limit,
        bf16=precision.amp == "bf16", fp16=precision.amp == "fp16", use_cpu=device == "cpu",
        **_checkpointing_args(cfg.gradient_checkpointing),
        remove_unused_columns=False, report_to="none", seed=cfg.seed, data_seed=cfg.seed,
        disable_tqdm=not cfg.progress, dataloader_num_workers=0,
    )


def save_final(trainer, proc, out: Path, meta: dict, step: int) -> None:
    """The final adapter. `save_model` runs on every rank: under FSDP it gathers the shards (a
    collective: called on rank 0 alone it waits forever), and with the full state dict asked for first,
    since with a sharded one the Trainer writes no adapter at all. The Trainer writes on rank 0 only;
    the tokenizer, meta.json and loss.png are rank 0's too."""
    if trainer.is_fsdp_enabled:
        trainer.accelerator.state.fsdp_plugin.set_state_dict_type("FULL_STATE_DICT")
    trainer.save_model(str(out))
    if trainer.is_world_process_zero():
        proc.save_pretrained(str(out))
        write_meta(out, meta, step)
        plot_losses(out)


def train(cfg: TrainConfig) -> TrainResult:
    """Fine-tune a LoRA adapter; returns the run directory, steps and the logged losses."""
    check_task(cfg)
    if cfg.engine == "fast":
        from .fast import train_fast

        return train_fast(cfg)
    if cfg.engine != "trainer":
        raise ValueError(f"--engine must be trainer or fast, got {cfg.engine!r}")
    if cfg.objective != "sft":
        raise ValueError(f"--objective {cfg.objective} runs in the fast engine only (--engine fast)")
    if cfg.profile != "paper":
        raise ValueError("--engine trainer reads the prompts stored in the dataset (profile paper); use --engine fast for other profiles")
    from transformers import Trainer, TrainingArguments, set_seed

    device = pick_device(cfg)
    ranks = distributed.ranks()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    manifest = data_mod.read_manifest(cfg.data)
    history = shared.history(cfg.history, manifest)
    stored = shared.history(None, manifest)
    if history != stored:  # the Trainer path trains on the prompts stored in the rows
        raise InputError(f"--history {history}: the trainer engine trains on the dataset's stored prompts (history "
                         f"{stored}); use --engine fast to rebuild them with another history")
    base_path = loading.resolve_model(cfg.model)
    vision = cfg.vision
    if vision != loading.is_vision_model(base_path):
        raise ValueError(f"{cfg.model} is {'a VLM: add' if not vision else 'not a VLM: drop'} --vision")
    precision = hardware.train_precision(cfg.dtype, device)  # the one dtype rule (bf16, fp16 + loss scaling, fp32)
    meta = shared.run_meta(cfg, "trainer", base_path, [Path(cfg.data)], history, vision=vision,
                           dtype=str(precision.torch_dtype).replace("torch.", ""), amp=precision.amp, device=device,
                           data_shards=[Path(s["file"]).name for s in manifest["shards"]])

    set_seed(cfg.seed)
    model, proc = loading.load_base(base_path, vision, precision.torch_dtype, **load_kwargs(cfg, precision, ranks))
    if cfg.load_in_4bit:
        from peft import prepare_model_for_kbit_training

        model = prepare_model_for_kbit_training(model, use_gradient_checkpointing=cfg.gradient_checkpointing,
                                                gradient_checkpointing_kwargs={"use_reentrant": False})
    model = with_lora(model, cfg)
    records = data_mod.load_records(cfg.data, ["prompt", "completion"] + (["rgb96_png"] if vision else []),
                                    demonstrations=True)
    collator = VisionCollator(proc, cfg.max_length) if vision else TextCollator(proc, cfg.max_length)

    args = TrainingArguments(**training_args(cfg, out, device, precision))
    stop = shared.StopRequest(enabled=ranks.world_size == 1)  # one process: Ctrl-C saves the step it is in
    trainer = Trainer(model=model, args=args, train_dataset=records, data_collator=collator, processing_class=proc,
                      callbacks=[_callback(out, meta), _stop_callback(stop)])
    resume = last_checkpoint(out)
    if cfg.resume and resume is None:
        raise FileNotFoundError(f"--resume: no checkpoint-* in {out}")
    if resume is not None:
        if ranks.main:  # the log is rank 0's file
            trim_log(out, int(resume.name.split("-")[1]))
        print(f"resuming from {resume}")
    elif ranks.main:
        (out / "train_log.jsonl").unlink(missing_ok=True)
    t0 = time.perf_counter()
    with stop:
        trainer.train(resume_from_checkpoint=str(resume) if resume else None)
    seconds = time.perf_counter() - t0
    if stop.asked and trainer.state.global_step < trainer.state.max_steps:
        print(f"stopped at step {trainer.state.global_step} and saved checkpoint-{trainer.state.global_step}: "
              f"the same command resumes there", flush=True)
        raise KeyboardInterrupt
    if getattr(collator, "truncated", 0):
        print(f"warning: {collator.truncated} examples were longer than --max-length {cfg.max_length} and were cut")
    step = trainer.state.global_step
    save_final(trainer, proc, out, {**meta, "train_seconds": seconds}, step)
    return TrainResult(out=out, steps=step, losses=shared.losses(out), seconds=seconds, trainer=trainer)


# The flags each engine reads alone: the other engine refuses them (one line, exit 2) rather than ignore them.
# (--resume is not refused by fast: it resumes from its state.pt on its own; --profile other than paper and
# --vision with fast are refused by the engines themselves.)
FAST_ONLY = ("extra_data", "later_steps", "threads", "probe_every", "max_batch_tokens", "probe_at_start",
             "probe_states", "max_minutes", "save_minutes", "schedule", "fresh", "keep_state", "resume_adapter",
             "objective", "ul_weight", "dpo_beta", "sft_weight")
TRAINER_ONLY = ("grad_accum", "gradient_checkpointing", "save_steps", "save_total_limit", "device", "load_in_4bit",
                "device_map")


TASKS = ("act", "reading")
# What --task reading does not use (its examples are generated, its prompt is the reading prompt), and what only it uses
READING_UNUSED = ("data", "extra_data", "profile", "history", "later_steps", "ul_weight", "dpo_beta", "sft_weight")
READING_ONLY = ("encoding", "reading_examples")


def _flags(names) -> list[str]:
    return [f"--{k.replace('_', '-')}" for k in names]


def check_task(cfg: TrainConfig, given: set[str] | None = None) -> None:
    """Refuse a --task, or a flag the task would not use, in one line (`given`: the field names set on
    the command line; None: those that differ from their defaults, for a config built in code)."""
    import dataclasses

    from ..acting import reading

    if given is None:
        given = {f.name for f in dataclasses.fields(cfg) if getattr(cfg, f.name) !=
                 (f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default)}
    if cfg.task not in TASKS:
        raise InputError(f"--task {cfg.task!r}: choose one of {', '.join(TASKS)}")
    if cfg.task == "act":
        bad = _flags(k for k in READING_ONLY if k in given)
        if bad:
            raise InputError(f"--task act does not use {', '.join(bad)} (only --task reading does): drop "
                             f"{'it' if len(bad) == 1 else 'them'} or add --task reading")
        return
    if cfg.engine != "fast":
        raise InputError("--task reading runs in the fast engine only: add --engine fast")
    bad = _flags(k for k in READING_UNUSED if k in given) + (["--vision"] if cfg.vision else []) \
        + ([f"--objective {cfg.objective}"] if cfg.objective != "sft" else [])
    if bad:
        raise InputError(f"--task reading does not use {', '.join(bad)} (its examples are generated from train-split "
                         f"seeds and shown in the reading prompt): drop {'it' if len(bad) == 1 else 'them'}")
    if cfg.encoding is not None and cfg.encoding not in reading.ENCODINGS:
        raise InputError(f"--encoding {cfg.encoding!r}: choose one of {', '.join(reading.ENCODINGS)}")
    if cfg.reading_examples is not None and cfg.reading_examples < 1:
        raise InputError(f"--reading-examples {cfg.reading_examples}: must be at least 1")


def check_engine_flags(cfg: TrainConfig, given: set[str]) -> None:
    """Refuse a flag the chosen engine would not use (`given`: the field names set on the command line)."""
    unused = {"fast": TRAINER_ONLY, "trainer": FAST_ONLY}.get(cfg.engine)
    if unused is None:
        raise InputError(f"--engine must be trainer or fast, got {cfg.engine!r}")
    from .fast import OBJECTIVES

    if cfg.objective not in OBJECTIVES:
        raise InputError(f"--objective {cfg.objective!r}: choose one of {', '.join(OBJECTIVES)}")
    if cfg.objective != "sft" and cfg.engine != "fast":
        raise InputError(f"--objective {cfg.objective} runs in the fast engine only: add --engine fast")
    other = "trainer" if cfg.engine == "fast" else "fast"
    bad = [f"--{k.replace('_', '-')}" for k in unused if k in given]
    if bad:
        raise InputError(f"--engine {cfg.engine} does not use {', '.join(bad)} (only --engine {other} does): "
                         f"drop {'it' if len(bad) == 1 else 'them'} or use --engine {other}")
    if cfg.engine == "fast" and distributed.ranks().world_size > 1:  # every rank would write the same run directory
        raise InputError("--engine fast trains in one process: under torchrun/accelerate use --engine trainer")


def cli_main(argv: list[str]) -> int:
    cfg = parse_args(TrainConfig, argv, "train")
    given = given_flags(argv)
    check_task(cfg, given)  # first: --task reading without --engine fast is said as that
    check_engine_flags(cfg, given)
    if cfg.engine == "trainer":
        check_gpu_options(cfg)  # before the datasets are read: a GPU that is not there is the first thing said
    for d in (cfg.data, *cfg.extra_data) if cfg.task == "act" else ():  # a damaged or foreign dataset is refused
        data_mod.verify(d)  # before a model loads, either engine
    res = train(cfg)
    print(f"{res.steps} steps in {res.seconds:.1f} s, final loss {res.losses[-1] if res.losses else float('nan'):.4f}: {res.out}")
    return 0
