"""`asciivla generate`: stage-0 teacher rollouts -> a dataset, sharded, parallel and resumable.

Generation is a fixed list of shard jobs, each a pure function of (split, stage, regime, episode
range): episode k of regime r in stage s runs seed `splits.episode_seed(split, s, k)`, so shard
bytes do not depend on the worker count or on Ray. Jobs run on a local process pool or as Ray
tasks; the driver hands each finished shard to `dataset.save_shard` and the manifest to
`dataset.write_manifest`, and a restarted run regenerates only the shards `dataset.resume_shards` does
not vouch for, so a run killed at any point completes with no missing and no duplicate episode.
`tokenizer_corpus` is the text of a few teacher records, which the tiny tokenizer is trained on.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterator

from ..acting import prompts
from ..acting.policy import TEACHERS, TeacherPolicy, teacher_policy
from ..acting.rollout import EpisodeSpec, run_episodes
from ..core.cli_args import parse_args
from ..core.scene import REGIMES
from ..core.scenes import MIXTURE
from ..core.splits import SPLITS, STAGE_OFFSET, episode_seed, split_of
from . import dataset, ray_tasks

DEFAULT_MIX = ",".join(f"{r}={n}" for r, n in MIXTURE.items())
# Settings that change no output byte: excluded from the resume check and kept apart in the manifest.
EXECUTION_FIELDS = ("out", "workers", "ray", "progress")


@dataclass
class GenerateConfig:
    """Teacher rollouts -> versioned Parquet dataset (one stage of the paper's mixture)."""

    out: Path
    """output dataset directory (created; an interrupted run in it is resumed)"""
    split: str = "train"
    """seed split: train | val | test"""
    stage: int = 0
    """stage index; stage s uses split indices [s*10^7, (s+1)*10^7), disjoint across stages"""
    mix: str = DEFAULT_MIX
    """episodes per regime, e.g. simple=8000,complex=2000 (the paper's per-stage mixture by default)"""
    history: str = prompts.DEFAULT_HISTORY
    """history in the prompt: none | actions | frames:K"""
    rgb: bool = True
    """also store the 96x54 RGB frame as PNG bytes (for VLM training)"""
    teacher: str = "astar"
    """astar: the A* teacher's waypoints; ways: detours through the way points the "ways" prompt profile lists; via: detours through the via points the "slots-facts" profile's Ways line lists"""
    wording: str = "templates"
    """the instructions' language (docs/wording.md): templates (the project's own) | train (the training
    families, and the templates one time in three); held-out families never enter training data"""
    shard_episodes: int = dataset.SHARD_EPISODES
    """episodes per Parquet shard (also the unit of parallel work and of resume)"""
    workers: int = 0
    """local worker processes (0: one per CPU core)"""
    ray: str | None = None
    """run the shard jobs as Ray tasks on this cluster address ('local' starts a local Ray)"""
    progress: bool = True
    """show a progress bar (episodes/s)"""

    def __post_init__(self):
        self.out = Path(self.out)
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {self.split!r}")
        if self.stage < 0:
            raise ValueError("stage must be >= 0")
        prompts.HistorySpec.parse(self.history)
        parse_mix(self.mix)
        if self.shard_episodes < 1:
            raise ValueError("shard_episodes must be >= 1")
        check_teacher(self.teacher)
        if self.wording not in ("templates", "train"):
            raise ValueError(f"--wording {self.wording!r}: training data takes templates or train wording "
                             "(held-out families are for val and test only)")

    def data_config(self) -> dict:
        """The fields that define the output bytes (what resume compares; `teacher` only when not the
        default, so datasets made before it existed still resume)."""
        d = asdict(self)
        return {k: v for k, v in d.items() if k not in EXECUTION_FIELDS and not (k == "teacher" and v == "astar")
                and not (k == "wording" and v == "templates")}


def check_teacher(name: str) -> str:
    if name not in TEACHERS:
        raise ValueError(f"teacher must be one of {', '.join(TEACHERS)}, got {name!r}")
    return name


def parse_mix(text: str) -> dict[str, int]:
    """'simple=8000,blocked=2000' -> {'simple': 8000, 'blocked': 2000}, in the given order."""
    mix: dict[str, int] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, count = part.partition("=")
        if not sep or name not in REGIMES or not count.strip().isdigit():
            raise ValueError(f"bad mix entry {part!r}: use REGIME=COUNT with REGIME in {', '.join(REGIMES)}")
        if name in mix:
            raise ValueError(f"regime {name!r} given twice in the mix")
        mix[name] = int(count)
    if not mix or sum(mix.values()) == 0:
        raise ValueError("the mix has no episodes")
    if max(mix.values()) > STAGE_OFFSET:
        raise ValueError(f"at most {STAGE_OFFSET} episodes per regime and stage")
    return mix


@dataclass(frozen=True)
class ShardJob:
    """Episodes [start, start + count) of one regime; everything a worker needs."""

    index: int
    n_shards: int
    split: str
    stage: int
    regime: str
    start: int
    count: int
    history: str
    rgb: bool
    teacher: str = "astar"
    wording: str = "templates"

    @property
    def name(self) -> str:
        return dataset.shard_name(self.split, self.index, self.n_shards)

    def specs(self) -> list[EpisodeSpec]:
        return [EpisodeSpec(self.regime, episode_seed(self.split, self.stage, k), self.wording)
                for k in range(self.start, self.start + self.count)]


def shard_jobs(cfg: GenerateConfig) -> list[ShardJob]:
    """The fixed job list: regimes in mix order, each cut into `shard_episodes` chunks."""
    chunks = [(r, s, min(cfg.shard_episodes, n - s)) for r, n in parse_mix(cfg.mix).items() for s in range(0, n, cfg.shard_episodes)]
    return [ShardJob(i, len(chunks), cfg.split, cfg.stage, r, s, c, cfg.history, cfg.rgb, cfg.teacher, cfg.wording)
            for i, (r, s, c) in enumerate(chunks)]


def run_shard(job: ShardJob) -> tuple[bytes, dict]:
    """Roll the teacher out on a job's episodes; returns (Parquet bytes, shard metadata)."""
    specs = job.specs()
    for sp in specs:  # the leak guard at the source: a job only ever draws seeds of its own split
        if split_of(sp.seed) != job.split:
            raise dataset.LeakError(f"seed {sp.seed} of split {split_of(sp.seed)} in a {job.split} job")
    logs = run_episodes(teacher_policy(job.teacher), specs, batch_size=len(specs), want_rgb=job.rgb)
    rows = [r for log in logs for r in dataset.episode_rows(log, job.stage, job.history, job.rgb)]
    shard = dataset.shard_bytes(rows)
    return shard, dataset.shard_meta(job.name, shard, rows, job.start)


def _local_results(jobs: list[ShardJob], workers: int) -> Iterator[tuple[bytes, dict]]:
    if workers <= 1:
        for job in jobs:
            yield run_shard(job)
        return
    import multiprocessing as mp

    # spawn: no inherited threads or locks; shard bytes never depend on the process that made them
    with mp.get_context("spawn").Pool(workers, maxtasksperchild=None) as pool:
        yield from pool.imap_unordered(run_shard, jobs)


def _ray_results(jobs: list[ShardJob], address: str) -> Iterator[tuple[bytes, dict]]:
    """Connects now (Ray missing or no cluster at `address`: one line before any progress bar); the
    shard bytes come back to the driver, so no shared filesystem is needed."""
    return (result for _, result in ray_tasks.run(run_shard, jobs, address))


def generate(cfg: GenerateConfig) -> dict:
    """Generate (or finish) the dataset of `cfg`; returns its manifest.

    Resumable: shards already on disk with a matching sidecar are kept; a config that differs from
    the one the directory was started with is refused.
    """
    config = cfg.data_config()
    jobs = shard_jobs(cfg)
    done = dataset.resume_shards(cfg.out, config, [j.name for j in jobs])
    todo = [j for j in jobs if j.name not in done]
    total = sum(j.count for j in jobs)
    workers = cfg.workers or os.cpu_count() or 1
    results = _ray_results(todo, cfg.ray) if cfg.ray else _local_results(todo, min(workers, max(len(todo), 1)))
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=sum(m["episodes"] for m in done.values()), unit="ep", desc=f"generate {cfg.split} stage {cfg.stage}", file=sys.stderr, smoothing=0.1)
    for shard, meta in results:
        name = Path(meta["file"]).name
        dataset.save_shard(cfg.out, name, shard, meta)
        done[name] = meta
        if bar is not None:
            bar.update(meta["episodes"])
    if bar is not None:
        bar.close()
    shard_metas = [done[j.name] for j in jobs]
    for j, m in zip(jobs, shard_metas):
        if m["episodes"] != j.count:
            raise dataset.DataFormatError(f"shard {j.name} has {m['episodes']} episodes, expected {j.count}")
    execution = {"workers": workers if not cfg.ray else None, "ray": cfg.ray}
    return dataset.write_manifest(cfg.out, config, execution, shard_metas, source="teacher")


def tokenizer_corpus(n_scenes: int = 12) -> list[str]:
    """What the tiny tokenizer is trained on: the system prompt, the user prompts and actions of the
    first four records of a few teacher episodes, and every action-grid number in a MOVE."""
    specs = [EpisodeSpec(REGIMES[i % len(REGIMES)], i) for i in range(n_scenes)]
    texts = [prompts.SYSTEM_PROMPT]
    for log in run_episodes(TeacherPolicy(), specs, batch_size=n_scenes):
        for r in dataset.episode_rows(log, 0, rgb=False)[:4]:
            texts += [r["prompt"][-1]["content"], r["action"]]
    # Every action-grid number, so each coordinate is a short token sequence.
    texts += [f"MOVE({x},{y})" for x in range(0, 192, 7) for y in range(0, 108, 5)]
    return texts


def cli_main(argv: list[str]) -> int:
    cfg = parse_args(GenerateConfig, argv, "generate")
    t0 = time.perf_counter()
    manifest = generate(cfg)
    dt = time.perf_counter() - t0
    tot = manifest["totals"]
    size = sum(s["bytes"] for s in manifest["shards"])
    print(f"{cfg.out}: {tot['episodes']} episodes, {tot['rows']} records, {len(manifest['shards'])} shards, "
          f"{size / 1e6:.1f} MB in {dt:.1f}s ({tot['episodes'] / max(dt, 1e-9):.1f} episodes/s this run)")
    for r, c in manifest["counts"].items():
        print(f"  {r:<10} {c['episodes']:>6} episodes {c['rows']:>7} records"
              + (f"  ({c['failed']} episodes the teacher failed: filter on `success`)" if c["failed"] else ""))
    return 0


