"""`asciivla dagger`: the paper's staged training, Stage 0 (teacher demonstrations) then DAgger.

Stage 0: generate teacher data with the per-stage mixture, LoRA-train the model, evaluate.
Stage k >= 1: roll the current policy out on fresh training seeds (same mixture); the teacher labels
every state the learner visits until the episode ends; the stage's training set holds all DAgger
rows of stages 1..k plus a deterministic sample of the teacher rows, sized so that DAgger rows are
`dagger_fraction` of it (0.25 by default, the paper's choice; 0.5 for Gemma); the adapter keeps
training from the previous stage's weights; then train and val seeds are evaluated (val: the
split stages are compared and chosen on; test seeds are left for the row a shipped stage reports).

Run layout (resumable at stage granularity, and inside a stage through data and training resume):

    RUN/config.json
    RUN/stage00/data/          teacher dataset (asciivla generate)
    RUN/stage00/adapter/       LoRA run dir (meta.json, checkpoints, loss.png)
    RUN/stage00/eval_train/    metrics.json, metrics.md, episodes.jsonl
    RUN/stage00/eval_val/
    RUN/stage00/done.json      written last: the stage's summary
    RUN/stageKK/dagger_data/   learner rollouts relabelled by the teacher
    RUN/stageKK/mix/           the stage's training mixture
    RUN/stages.json, RUN/stages.md, RUN/stages.png

Under torchrun / `accelerate launch` every rank trains each stage (the Trainer shards it); rank 0 alone
makes the stage's data, evaluates and writes the run directory, the other ranks waiting at a barrier
(`training.distributed`). Between stages the trainer, its model and torch's CUDA cache are released.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import MISSING, asdict, dataclass, fields, replace
from pathlib import Path

from ..acting.rollout import EpisodeSpec, run_episodes
from ..core.cli_args import given_flags, parse_args
from ..core.consequences import judge_log
from ..core.errors import InputError
from ..core.scene import REGIME_NAMES, REGIMES
from ..core.shield import Shield
from ..core.splits import episode_seed, split_seed
from ..data import dataset as data_mod
from ..data.generate import DEFAULT_MIX, GenerateConfig, check_teacher, generate, parse_mix
from ..evaluation.evaluate import compute_metrics, json_metrics, markdown_table, metrics_from_json, write_results
from ..training import distributed, shared

PRESETS = {
    # 20 stages of 16,000 episodes, as in the paper
    "paper": dict(stages=20, mix=DEFAULT_MIX, eval_episodes=200, epochs=1.0, batch_size=16, lr=2e-4),
    # stage 0 plus two DAgger stages of smollm2-135m in about 10 minutes on one H100
    "gpu-small": dict(stages=2, mix="simple=800,complex=200,blocked=200,narrow=200,undefined=200",
                      eval_episodes=50, epochs=1.0, batch_size=32, lr=3e-4),
    # a tiny model, a few minutes on a laptop CPU: what the tests run
    "cpu-smoke": dict(model="tiny-qwen3", stages=1, mix="simple=4,complex=2,blocked=2,narrow=2,undefined=2",
                      eval_episodes=2, max_steps=3, batch_size=4, lr=1e-3, workers=1, rgb=False),
}


@dataclass
class DaggerConfig:
    """Stage 0 (teacher data + LoRA SFT) then K DAgger stages, each evaluated on train and val seeds."""

    out: Path = Path("runs/dagger")
    """run directory (re-running the same command resumes it)"""
    model: str = "smollm2-135m"
    """base model: hub ID, local path, or short name (smollm2-135m, tiny-qwen3, ...)"""
    preset: str | None = None
    """paper | gpu-small | cpu-smoke: sets the fields below (explicit flags still win)"""
    stages: int = 2
    """DAgger stages after stage 0"""
    mix: str = DEFAULT_MIX
    """episodes per regime and stage"""
    dagger_fraction: float = 0.25
    """share of DAgger-labelled rows in each stage's training mixture (paper: 0.25; 0.5 for Gemma)"""
    eval_episodes: int = 50
    """evaluation episodes per regime and split after every stage"""
    epochs: float = 1.0
    """passes over each stage's training mixture"""
    max_steps: int = -1
    """optimizer steps per stage (-1: use --epochs)"""
    batch_size: int = 8
    """training examples per micro-batch (per GPU under torchrun/accelerate)"""
    grad_accum: int = 1
    """micro-batches per optimizer step (engine trainer): a smaller --batch-size at the same effective batch"""
    gradient_checkpointing: bool = False
    """recompute activations in the backward pass (engine trainer): less GPU memory, ~30% slower"""
    lr: float = 2e-4
    """learning rate"""
    rollout_batch: int = 64
    """episodes stepped together when the learner acts"""
    workers: int = 0
    """processes for teacher data (0: one per core)"""
    ray: str | None = None
    """Ray address ('local' starts a local Ray) for the teacher data, the learner's rollouts and the stage
    evaluations: each sharded by seed into Ray tasks, the same files as a serial run"""
    ray_gpus: float = 0.0
    """with --ray: GPUs each rollout or evaluation task asks for (1 for a learner on GPU nodes)"""
    history: str = "actions"
    """prompt history: none | actions | frames:K"""
    rgb: bool = True
    """store the 96x54 frames (needed for --vision models)"""
    vision: bool = False
    """train a VLM on the frames instead of the raster"""
    seed: int = 0
    """seed for training and the mixture sampling"""
    engine: str = "trainer"
    """training engine of each stage: trainer (HF Trainer; GPUs, --vision) or fast (the lean CPU loop)"""
    profile: str = "paper"
    """prompt profile with --engine fast (`asciivla train --help` lists them; the learner's rollouts use the same)"""
    init_adapter: Path | None = None
    """continue this LoRA adapter in stage 0 instead of starting a fresh one (e.g. models/smollm2-135m-ascii)"""
    teacher: str = "astar"
    """which teacher makes stage 0's data and labels the rollouts: astar, ways (detours through the way points of --profile ways) or via (detours through the via points of the Ways line of --profile slots-facts)"""

    def __post_init__(self):
        self.out = Path(self.out)
        if not 0 < self.dagger_fraction < 1:
            raise ValueError("--dagger-fraction must lie strictly between 0 and 1")
        parse_mix(self.mix)
        check_teacher(self.teacher)


def apply_preset(cfg: DaggerConfig, given: set[str]) -> DaggerConfig:
    """Fill the preset's values into every field the user did not set explicitly."""
    if cfg.preset is None:
        return cfg
    if cfg.preset not in PRESETS:
        raise ValueError(f"unknown preset {cfg.preset!r}: {', '.join(PRESETS)}")
    vals = {k: v for k, v in PRESETS[cfg.preset].items() if k not in given}
    return replace(cfg, **vals)


def _stage_dir(cfg: DaggerConfig, k: int) -> Path:
    return cfg.out / f"stage{k:02d}"


def _train_config(cfg: DaggerConfig, data_dir: Path, out: Path, init_adapter: Path | None):
    """A stage's `asciivla train` settings: the run's model, schedule and memory settings (--batch-size,
    --grad-accum, --gradient-checkpointing), continuing `init_adapter` (the previous stage's)."""
    from ..training.trainer import TrainConfig

    return TrainConfig(model=cfg.model, data=data_dir, out=out, vision=cfg.vision, max_steps=cfg.max_steps,
                       epochs=cfg.epochs, batch_size=cfg.batch_size, grad_accum=cfg.grad_accum,
                       gradient_checkpointing=cfg.gradient_checkpointing, lr=cfg.lr, seed=cfg.seed, history=cfg.history,
                       init_adapter=init_adapter if init_adapter is not None else cfg.init_adapter, save_steps=200,
                       engine=cfg.engine, profile=cfg.profile)


def _train(cfg: DaggerConfig, data_dir: Path, out: Path, init_adapter: Path | None):
    from ..training.trainer import train

    return train(_train_config(cfg, data_dir, out, init_adapter))


def _evaluate(cfg: DaggerConfig, adapter: Path, stage_dir: Path) -> dict:
    from ..policies import load_policy

    spec = f"hf:{adapter}"
    policy = load_policy(spec) if not cfg.ray else None  # with --ray each worker loads it once
    result = {}
    for split in ("train", "val"):
        out = stage_dir / f"eval_{split}"
        if (out / "metrics.json").exists():
            result[split] = json.loads((out / "metrics.json").read_text())
            continue
        # train: scenes of the stage-0 training data; val: held-out seeds, the split choices are made on
        # (test seeds stay for the row a shipped increment reports, measured once with `asciivla eval`)
        seeds = [episode_seed("train", 0, i) if split == "train" else split_seed("val", i) for i in range(cfg.eval_episodes)]
        specs = [EpisodeSpec(r, s) for r in REGIMES for s in seeds]
        if cfg.ray:
            from ..evaluation.evaluate import EvalArgs, ray_rollouts

            args = EvalArgs(policy=spec, episodes_per_regime=cfg.eval_episodes, split=split, batch_size=cfg.rollout_batch,
                            ray=cfg.ray, ray_gpus=cfg.ray_gpus)
            logs, _ = ray_rollouts(args, spec, {}, specs)
        else:
            logs = run_episodes(policy, specs, batch_size=cfg.rollout_batch, want_rgb=cfg.vision, progress=f"eval {split}")
        result[split] = write_results(out, logs, f"{cfg.model} {stage_dir.name} ({split})")
    return result


@dataclass(frozen=True)
class CollectShard:
    """One shard of a DAgger collection: everything a worker needs to roll it out and judge it."""

    policy: str
    specs: tuple[EpisodeSpec, ...]
    batch_size: int
    teacher: str
    rgb: bool
    shield: bool
    judge: bool
    alternatives: bool
    progress: str | bool = False


def rollout_shard(job: CollectShard, *, keep_loaded: bool = False) -> tuple[list, float | None]:
    """The shard's learner rollouts, labelled by the teacher and (with `judge`) judged; returns the logs
    and the seconds judging took. The policy is loaded fresh (a Ray worker, `keep_loaded`, keeps an hf:
    model loaded across its shards: `policies.worker_policy`)."""
    from ..policies import load_policy, worker_policy

    policy = worker_policy(job.policy) if keep_loaded else load_policy(job.policy)
    logs = run_episodes(policy, list(job.specs), batch_size=job.batch_size, label_with_teacher=True,
                        teacher=job.teacher, want_rgb=job.rgb, progress=job.progress,
                        shield=Shield() if job.shield else None)
    if not job.judge:
        return logs, None
    t0 = time.perf_counter()
    for log in logs:
        judge_log(log, job.alternatives)
    return logs, round(time.perf_counter() - t0, 2)


def _ray_shard(job: CollectShard) -> tuple[list, float | None]:
    return rollout_shard(job, keep_loaded=True)


def _shard_results(jobs: list[CollectShard], ray: str | None, ray_gpus: float, stage: int, done_episodes: int):
    """(index, result) of every job: one after another here, or as Ray tasks with one progress bar over
    all shards (the serial path has a bar per shard)."""
    if not ray:
        for i, job in enumerate(jobs):
            yield i, rollout_shard(job)
        return
    from tqdm.auto import tqdm

    from ..data import ray_tasks

    results = ray_tasks.run(_ray_shard, jobs, ray, num_gpus=ray_gpus)
    total = done_episodes + sum(len(j.specs) for j in jobs)
    bar = tqdm(total=total, initial=done_episodes, unit="ep", desc=f"stage {stage} rollouts", file=sys.stderr,
               smoothing=0.1)
    for i, result in results:
        bar.update(len(jobs[i].specs))
        yield i, result
    bar.close()


def collect(policy_ref: str, out: Path, mix: str, stage: int, *, history: str = "actions", rgb: bool = False,
            batch_size: int = 64, shard_episodes: int = data_mod.SHARD_EPISODES, teacher: str = "astar",
            shield: bool = False, judge: bool = True, alternatives: bool = True, ray: str | None = None,
            ray_gpus: float = 0.0, wording: str = "templates") -> dict:
    """One DAgger stage's data: the learner `policy_ref` acts on fresh train seeds of `stage` (each
    regime's count from `mix`), and the teacher labels every state it visits until the episode ends
    (its collisions included: the state just before one is labelled with the teacher's move); `teacher`
    "ways" labels detours with the way points of the "ways" prompt profile. With `shield` the learner acts
    through the safety shield (`core/shield.py`), as `asciivla deploy` runs it: the states are those after
    its detours, and each row's history shows what ran. `wording` ("templates" or "train",
    `core.wording`) is the language of the instructions the learner is given.

    With `judge` (the default) every visited state is also judged by the simulator
    (`core/consequences.py`): the verdict on the policy's own output, on the proposed alternatives
    (`alternatives`), and a rejected action beside the teacher's label, in the dataset's consequence
    columns; the manifest's config records the counts and the judging's cost per state. A shield's
    intervention is a free negative: the raw output it replaced is judged where it would have run.

    Resumable at shard granularity: finished shards are kept and only the missing ones are rolled out.
    Each shard gets a freshly loaded policy, so its rows depend on the policy and its seeds only (a
    seeded random learner too), and a run resumed after a kill holds the rows of an unbroken one.
    With `ray` (an address, or "local") the missing shards run as Ray tasks (`ray_gpus` GPUs each) and
    come back to this process, which writes them as the serial path does: the same shard bytes and
    manifest (but the judging's seconds). There an hf: model stays loaded in its worker across shards
    (loading is the slow part), so its rows match a serial run's up to its decoder's floating-point
    near-ties (the prefix cache a worker carries over); every other policy is built fresh per shard.
    Returns the dataset's manifest."""
    out = Path(out)
    if data_mod.complete(out):
        return data_mod.read_manifest(out)
    if wording not in ("templates", "train"):
        raise ValueError(f"wording {wording!r}: training data takes templates or train wording "
                         "(held-out families are for val and test only)")
    specs = [EpisodeSpec(r, episode_seed("train", stage, i), wording)
             for r, n in parse_mix(mix).items() for i in range(n)]
    parts = out / "parts"
    n_shards = -(-len(specs) // shard_episodes)
    dirs = [parts / f"{k:05d}" for k in range(n_shards)]
    todo = [k for k, part in enumerate(dirs) if not data_mod.complete(part)]
    for k in todo:
        if dirs[k].exists():
            shutil.rmtree(dirs[k])  # an interrupted write
    jobs = [CollectShard(policy_ref, tuple(specs[k * shard_episodes:(k + 1) * shard_episodes]), batch_size, teacher,
                         rgb, shield, judge, alternatives,
                         progress=False if ray else f"stage {stage} rollouts {k + 1}/{n_shards}")
            for k in todo]
    done_episodes = len(specs) - sum(len(j.specs) for j in jobs)
    for i, (logs, seconds) in _shard_results(jobs, ray, ray_gpus, stage, done_episodes):
        extra = {"dagger_stage": stage, **({"judge_seconds": seconds} if judge else {})}
        data_mod.write_dataset(dirs[todo[i]], logs, split="train", stage=stage, history=history, rgb=rgb,
                               shard_episodes=shard_episodes, source=f"policy:{policy_ref}", extra=extra)
    config = {"split": "train", "stage": stage, "history": str(history), "source": f"policy:{policy_ref}",
              "dagger_stage": stage, "mix": mix, **({"teacher": teacher} if teacher != "astar" else {}),
              **({"shield": True} if shield else {}), **({"wording": wording} if wording != "templates" else {})}
    if judge:
        seconds = sum(data_mod.read_manifest(d)["config"].get("judge_seconds", 0.0) for d in dirs)
        counts = [data_mod.consequence_counts(d) for d in dirs]
        states = sum(c["judged"] for c in counts)
        config["consequences"] = {
            "alternatives": alternatives, "states": states, "with_rejected": sum(c["with_rejected"] for c in counts),
            "policy": _sum_counts(c["policy"] for c in counts), "rejected": _sum_counts(c["rejected"] for c in counts),
            "judge_ms_per_state": round(1000 * seconds / max(states, 1), 2)}
    man = data_mod.write_rows(out, (list(data_mod.read_records(d)) for d in dirs), config, f"policy:{policy_ref}")
    shutil.rmtree(parts)
    return man


def _sum_counts(counts) -> dict:
    from collections import Counter

    total = Counter()
    for c in counts:
        total.update(c)
    return dict(total.most_common())


def _dagger_data(cfg: DaggerConfig, k: int, prev_adapter: Path) -> Path:
    out = _stage_dir(cfg, k) / "dagger_data"
    collect(f"hf:{prev_adapter}", out, cfg.mix, k, history=cfg.history, rgb=cfg.rgb, batch_size=cfg.rollout_batch,
            teacher=cfg.teacher, ray=cfg.ray, ray_gpus=cfg.ray_gpus)
    return out


def build_mixture(out: Path, teacher_dir: Path, dagger_dirs: list[Path], fraction: float, seed: int) -> dict:
    """Write a dataset holding every DAgger row plus a seeded sample of teacher episodes.

    The teacher sample is drawn by whole episodes (every step of a drawn episode, so the history of
    each kept row can be rebuilt: the fast engine refuses an episode with a step missing) until it
    holds n_dagger * (1 - fraction) / fraction rows (the last episode drawn may pass that by its
    length; all of them if fewer exist), so DAgger rows make up about `fraction` of the mixture.
    Returns the mixture's manifest.
    """
    import numpy as np

    if data_mod.complete(out):
        return data_mod.read_manifest(out)
    if out.exists():
        shutil.rmtree(out)
    dag = [r for d in dagger_dirs for r in data_mod.read_records(d)]
    want = int(round(len(dag) * (1 - fraction) / fraction))
    lengths: dict[str, int] = {}  # episode id -> rows, in the order the dataset stores them
    for r in data_mod.read_records(teacher_dir, ["episode_id"]):
        lengths[r["episode_id"]] = lengths.get(r["episode_id"], 0) + 1
    ids = list(lengths)
    rng = np.random.default_rng(seed)
    keep, n_rows = set(), 0
    for i in rng.permutation(len(ids)).tolist():
        if n_rows >= want:
            break
        keep.add(ids[i])
        n_rows += lengths[ids[i]]
    # streamed: only the sampled teacher rows are held in memory
    rows = [r for r in data_mod.read_records(teacher_dir) if r["episode_id"] in keep] + dag
    config = {"split": "train", "stage": max(int(r["stage"]) for r in rows), "history": rows[0]["history"],
              "mixture": {"teacher": str(teacher_dir), "dagger": [str(d) for d in dagger_dirs],
                          "teacher_rows": n_rows, "teacher_episodes": len(keep), "dagger_rows": len(dag),
                          "dagger_fraction": len(dag) / max(len(rows), 1), "seed": seed}}
    return data_mod.write_rows(out, [rows], config, "mixture")


def plot_stages(stages: list[dict], path: Path) -> None:
    """The paper's figure: a 2x5 grid (train/val x regimes) of success rate against stage."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(2, 5, figsize=(16, 6), sharex=True, sharey=True)
    xs = [s["stage"] for s in stages]
    for i, split in enumerate(("train", "val")):
        for j, r in enumerate(REGIMES):
            ax = axes[i, j]
            ys = [s[split].get(f"per_regime.{r}.success", float("nan")) for s in stages]
            ax.plot(xs, ys, marker="o")
            ax.set_ylim(-2, 102)
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
            ax.grid(alpha=0.3)
            if i == 0:
                ax.set_title(REGIME_NAMES[r], fontsize=10)
            if j == 0:
                ax.set_ylabel(f"{split}\nsuccess (%)")
            if i == 1:
                ax.set_xlabel("stage")
    fig.suptitle("Stage-wise success rates (rows: train / val seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _pct(v) -> str:
    """A rate for the stages table: n/a when undefined (no episode of that regime) or missing."""
    return "n/a" if v is None or v != v else f"{v:.1f}"


def _summaries(cfg: DaggerConfig, stages: list[dict]) -> None:
    # an undefined rate (NaN, e.g. detection with no unreachable episode) is null: stages.json stays valid JSON
    safe = [{k: json_metrics(v) if k in ("train", "val") else v for k, v in s.items()} for s in stages]
    (cfg.out / "stages.json").write_text(json.dumps(safe, indent=2, allow_nan=False))
    lines = ["| Stage | Split | Macro success (%) | " + " | ".join(REGIME_NAMES[r] for r in REGIMES) + " |",
             "|---|---|---|" + "---|" * len(REGIMES)]
    for s in stages:
        for split in ("train", "val"):
            m = s[split]
            lines.append(f"| {s['stage']} | {split} | {_pct(m.get('macro_success'))} | "
                         + " | ".join(_pct(m.get(f"per_regime.{r}.success")) for r in REGIMES) + " |")
    last = stages[-1]
    table = markdown_table({f"{cfg.model} stage {last['stage']} (val)": last["val"]})
    (cfg.out / "stages.md").write_text("\n".join(lines) + "\n\n" + table + "\n")
    plot_stages(stages, cfg.out / "stages.png")


# settings a resumed run may change: they do not change what the stages train (stages: add more later;
# gradient checkpointing: the same gradients with less memory, e.g. to resume a stage that ran out of it)
RESUMABLE_CHANGES = ("stages", "gradient_checkpointing")


def _check_config(cfg: DaggerConfig) -> None:
    """Write RUN/config.json, or refuse a resume with other settings than the run was started with
    (a setting added since then counts as its default: the value that run ran with)."""
    conf_path = cfg.out / "config.json"
    conf = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items()}
    if conf_path.exists():
        old = json.loads(conf_path.read_text())
        defaults = {f.name: (str(f.default) if isinstance(f.default, Path) else f.default)
                    for f in fields(DaggerConfig) if f.default is not MISSING}
        changed = {k for k in conf if k not in RESUMABLE_CHANGES and old.get(k, defaults.get(k)) != conf[k]}
        if changed:
            raise ValueError(f"{cfg.out} was started with other settings ({', '.join(sorted(changed))}); use a new --out")
    conf_path.write_text(json.dumps(conf, indent=2))


def _train_dir(cfg: DaggerConfig, k: int) -> Path:
    """Where stage k's training set lies: the teacher's data in stage 0, the mixture after."""
    return _stage_dir(cfg, 0) / "data" if k == 0 else _stage_dir(cfg, k) / "mix"


def _stage_data(cfg: DaggerConfig, k: int, dagger_dirs: list[Path], prev_adapter: Path | None) -> dict:
    """Make stage k's training set at `_train_dir` (rank 0's job): the teacher's data in stage 0; then
    the learner's relabelled rollouts (the last of `dagger_dirs`) mixed with teacher rows. Returns
    what it holds (teacher and DAgger rows)."""
    teacher_dir = _train_dir(cfg, 0)
    if k == 0:
        generate(GenerateConfig(out=teacher_dir, split="train", stage=0, mix=cfg.mix, history=cfg.history,
                                rgb=cfg.rgb, teacher=cfg.teacher, workers=cfg.workers, ray=cfg.ray))
        rows = data_mod.read_manifest(teacher_dir)["totals"]["rows"]
        return {"teacher_rows": rows, "dagger_rows": 0, "dagger_fraction": 0.0}
    _dagger_data(cfg, k, prev_adapter)
    man = build_mixture(_train_dir(cfg, k), teacher_dir, dagger_dirs, cfg.dagger_fraction, cfg.seed + k)
    return man["config"]["mixture"]


def _read_done(sd: Path) -> dict:
    summary = json.loads((sd / "done.json").read_text())
    # its undefined rates were stored as null (json_metrics): NaN again for the tables
    summary.update({s: metrics_from_json(summary[s]) for s in ("train", "val") if s in summary})
    return summary


def run(cfg: DaggerConfig) -> list[dict]:
    """Run (or resume) every stage; returns the per-stage summaries written to stages.json.

    Under torchrun / accelerate every rank trains; rank 0 makes the data, evaluates and writes the
    summaries, while the others wait at a barrier (they return an empty list)."""
    r = distributed.setup()
    cfg.out.mkdir(parents=True, exist_ok=True)
    if r.main:
        _check_config(cfg)

    stages: list[dict] = []
    prev_adapter: Path | None = None
    dagger_dirs: list[Path] = []
    for k in range(cfg.stages + 1):
        sd = _stage_dir(cfg, k)
        adapter = sd / "adapter"
        if k > 0:
            dagger_dirs.append(sd / "dagger_data")
        if (sd / "done.json").exists():
            prev_adapter = adapter
            if r.main:
                stages.append(_read_done(sd))
                print(f"stage {k}: done earlier (val macro success {_pct(stages[-1]['val'].get('macro_success'))}%)")
            continue
        t0 = time.time()
        sd.mkdir(parents=True, exist_ok=True)
        info = _stage_data(cfg, k, dagger_dirs, prev_adapter) if r.main else None
        distributed.barrier()  # the other ranks wait for the stage's data
        res = _train(cfg, _train_dir(cfg, k), adapter, prev_adapter)
        steps, final_loss = res.steps, (res.losses[-1] if res.losses else None)
        shared.release(res)  # the trainer and its model, before the evaluation loads the adapter
        del res
        if r.main:
            metrics = _evaluate(cfg, adapter, sd)
            shared.release()  # the evaluated policy, before the next stage's rollouts and training
            summary = {"stage": k, "train": metrics["train"], "val": metrics["val"], "data": info,
                       "train_steps": steps, "final_loss": final_loss, "seconds": round(time.time() - t0, 1)}
            (sd / "done.json").write_text(json.dumps({**summary, "train": json_metrics(summary["train"]),
                                                      "val": json_metrics(summary["val"])}, indent=2, allow_nan=False))
            stages.append(summary)
            _summaries(cfg, stages)
            print(f"stage {k}: val macro success {_pct(summary['val'].get('macro_success'))}%, "
                  f"train {_pct(summary['train'].get('macro_success'))}% ({summary['seconds']:.0f} s)")
        distributed.barrier()  # and for its evaluation and done.json
        prev_adapter = adapter
    if r.main:
        _summaries(cfg, stages)
    return stages


@dataclass
class CollectConfig:
    """One DAgger stage's data: a policy's rollouts on fresh train seeds, every visited state labelled by the teacher."""

    policy: str
    """the learner: hf:RUN_DIR, default (the shipped adapter) or any `asciivla eval --policy` value"""
    out: Path
    """new dataset directory (re-running the same command resumes it, shard by shard)"""
    stage: int = 1
    """stage index: its train seeds are disjoint from every other stage's (use one no dataset of yours used)"""
    mix: str = "simple=500,complex=500,blocked=250,narrow=250,undefined=250"
    """episodes per regime"""
    history: str = "actions"
    """prompt history stored with the rows: none | actions | frames:K"""
    rgb: bool = False
    """also store the 96x54 frames (for --vision training)"""
    batch_size: int = 64
    """episodes stepped together"""
    shard_episodes: int = 250
    """episodes per shard (the unit of resume)"""
    teacher: str = "astar"
    """which teacher labels the states: astar, ways (detours through the "ways" profile's way points) or via (through the via points of the "slots-facts" profile's Ways line)"""
    wording: str = "templates"
    """the instructions' language (docs/wording.md): templates | train (the training families, and the
    templates one time in three); held-out families never enter training data"""
    shield: bool = False
    """roll the learner out through the safety shield, as `asciivla deploy` runs it (its states after detours)"""
    judge: bool = True
    """judge every visited state with the simulator: the policy's output, the alternatives, a rejected action
    beside the teacher's label (the dataset's consequence columns, for --objective unlikelihood|dpo)"""
    alternatives: bool = True
    """with --judge, also judge the proposed alternatives (the straight MOVE at the clause's entity, the last
    MOVE again, an early grip, a re-pick, a false UNREACHABLE, the teacher's waypoint a few cells off)"""
    ray: str | None = None
    """roll the shards out as Ray tasks on this cluster address ('local' starts a local Ray); the same
    shard bytes and manifest as a serial run (but the judging's seconds)"""
    ray_gpus: float = 0.0
    """with --ray: GPUs each task asks for (1 for an hf: learner on GPU nodes; 0: the tasks run on CPUs)"""


def collect_main(argv: list[str]) -> int:
    from ..policies import check_spec

    cfg = parse_args(CollectConfig, argv, "dagger-collect")
    ref = cfg.policy
    if ref == "default":
        from ..policies.shipped import default_policy

        ref, why = default_policy()
        if why:
            raise InputError(f"policy default: the shipped controller cannot run here ({why})")
    check_spec(ref)
    if cfg.stage < 1:
        raise InputError("--stage must be >= 1 (stage 0 holds the teacher's own rollouts: asciivla generate)")
    parse_mix(cfg.mix)
    try:
        check_teacher(cfg.teacher)
    except ValueError as e:
        raise InputError(str(e)) from None
    if cfg.ray_gpus < 0:
        raise InputError(f"--ray-gpus {cfg.ray_gpus}: must be at least 0")
    if cfg.wording not in ("templates", "train"):
        raise InputError(f"--wording {cfg.wording!r}: training data takes templates or train wording "
                         "(held-out families are for val and test only)")
    man = collect(ref, cfg.out, cfg.mix, cfg.stage, history=cfg.history, rgb=cfg.rgb,
                  batch_size=cfg.batch_size, shard_episodes=cfg.shard_episodes, teacher=cfg.teacher, shield=cfg.shield,
                  judge=cfg.judge, alternatives=cfg.alternatives, ray=cfg.ray, ray_gpus=cfg.ray_gpus,
                  wording=cfg.wording)
    t = man["totals"]
    print(f"{cfg.out}: {t['episodes']} episodes, {t['rows']} rows labelled by the teacher")
    c = man["config"].get("consequences")
    if c:
        print(f"  judged {c['states']} states ({c['judge_ms_per_state']} ms each), {c['with_rejected']} with a rejected "
              f"action; the policy's own output: {data_mod.counts_text(c['policy'])}; "
              f"rejected: {data_mod.counts_text(c['rejected'])}")
    return 0


def cli_main(argv: list[str]) -> int:
    from ..training.trainer import TrainConfig, check_engine_flags

    cfg = parse_args(DaggerConfig, argv, "dagger")
    given = given_flags(argv)
    cfg = apply_preset(cfg, given)
    check_engine_flags(TrainConfig(engine=cfg.engine), given)  # e.g. --grad-accum, which --engine fast would ignore
    stages = run(cfg)
    if distributed.ranks().main:
        print((cfg.out / "stages.md").read_text())
        print(f"{len(stages)} stages; figure {cfg.out / 'stages.png'}")
    return 0


__all__ = ["DaggerConfig", "run", "build_mixture", "plot_stages", "compute_metrics"]
