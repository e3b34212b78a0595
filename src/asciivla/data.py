"""Rollouts -> versioned Parquet shards of TRL chat records (stage 0 and DAgger stages).

A dataset directory holds `data/{split}-NNNNN-of-MMMMM.parquet` shards, one row per decision step,
and a `manifest.json` written last (format version, full config, per-regime counts, per-shard
sha256). `datasets.load_dataset("parquet", data_dir=DIR)` reads it directly; `load_records` does
the same after checking the format version. The `prompt`/`completion` columns are TRL's
conversational prompt-completion format built by `prompts.py`, so `SFTTrainer` trains on them as is.

Stage-0 generation (`generate`) is a fixed list of shard jobs, each a pure function of
(split, stage, regime, episode range): episode k of regime r in stage s runs seed
`split_seed(split, s * STAGE_OFFSET + k)`, so shard bytes do not depend on the worker count or on
Ray. Jobs run on a local process pool or as Ray tasks; the driver writes each finished shard
atomically (tmp + rename) and then a sidecar with its sha256 under `.shards/`. A restarted run skips
every shard whose sidecar matches the file on disk, so a run killed at any point completes with no
missing and no duplicate episode. See docs/data.md for the full format.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

from . import prompts
from .cli_common import parse_args
from .errors import InputError
from .observation import prompt
from .generate import MIXTURE
from .scene import REGIMES
from .splits import SPLIT_SIZE, SPLITS, STAGE_OFFSET, episode_seed, split_of

FORMAT_VERSION = 1
SHARD_EPISODES = 250
PARQUET_COMPRESSION = "zstd"
PARQUET_LEVEL = 3
PNG_LEVEL = 6
MANIFEST = "manifest.json"
DATA_DIR = "data"
SIDECAR_DIR = ".shards"  # hidden, so `datasets` never mistakes it for data
DEFAULT_MIX = ",".join(f"{r}={n}" for r, n in MIXTURE.items())
# Settings that change no output byte: excluded from the resume check and kept apart in the manifest.
EXECUTION_FIELDS = ("out", "workers", "ray", "progress")


class DataFormatError(InputError, ValueError):
    """A dataset directory that this asciivla cannot read (wrong version, damaged or incomplete)."""


class LeakError(InputError, ValueError):
    """Seeds of another split found where they must not be (e.g. test seeds in training data)."""


# ---- config ----------------------------------------------------------------------------------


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
    shard_episodes: int = SHARD_EPISODES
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

    def data_config(self) -> dict:
        """The fields that define the output bytes (what resume compares)."""
        d = asdict(self)
        return {k: v for k, v in d.items() if k not in EXECUTION_FIELDS}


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


def episode_id(stage: int, regime: str, seed: int) -> str:
    """'stage0-simple-000123' when the seed is in the stage's own range, else 'stage1-simple-s<seed>'."""
    k = seed - SPLITS[split_of(seed)] - stage * STAGE_OFFSET
    return f"stage{stage}-{regime}-{k:06d}" if 0 <= k < STAGE_OFFSET else f"stage{stage}-{regime}-s{seed}"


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

    @property
    def name(self) -> str:
        return f"{self.split}-{self.index:05d}-of-{self.n_shards:05d}.parquet"

    def specs(self):
        from .rollout import EpisodeSpec

        return [EpisodeSpec(self.regime, episode_seed(self.split, self.stage, k)) for k in range(self.start, self.start + self.count)]


def shard_jobs(cfg: GenerateConfig) -> list[ShardJob]:
    """The fixed job list: regimes in mix order, each cut into `shard_episodes` chunks."""
    chunks = [(r, s, min(cfg.shard_episodes, n - s)) for r, n in parse_mix(cfg.mix).items() for s in range(0, n, cfg.shard_episodes)]
    return [ShardJob(i, len(chunks), cfg.split, cfg.stage, r, s, c, cfg.history, cfg.rgb) for i, (r, s, c) in enumerate(chunks)]


# ---- records ---------------------------------------------------------------------------------


def _schema():
    import pyarrow as pa

    msg = pa.list_(pa.struct([("role", pa.string()), ("content", pa.string())]))
    return pa.schema(
        [
            ("episode_id", pa.string()),
            ("step", pa.int32()),
            ("seed", pa.int64()),
            ("split", pa.string()),
            ("stage", pa.int32()),
            ("regime", pa.string()),
            ("label", pa.string()),
            ("label_source", pa.string()),
            ("scene_fingerprint", pa.string()),
            ("instruction", pa.string()),
            ("ascii", pa.string()),
            ("history", pa.string()),
            ("action", pa.string()),
            ("policy_action", pa.string()),
            ("prompt", msg),
            ("completion", msg),
            ("rgb96_png", pa.binary()),
            ("outcome", pa.string()),
            ("success", pa.bool_()),
        ]
    )


def png_bytes(rgb) -> bytes:
    """Lossless PNG of an RGB array (fixed zlib level: same bytes for the same frame)."""
    import cv2

    ok, buf = cv2.imencode(".png", rgb[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, PNG_LEVEL])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def episode_rows(log, stage: int, history: str = prompts.DEFAULT_HISTORY, rgb: bool = True) -> list[dict]:
    """One record per decision step of an `EpisodeLog`.

    The completion is the teacher's label: `StepLog.teacher` when the episode was relabelled
    (DAgger: a learner acted, the teacher labels every visited state), else the acting policy's
    own action, which must then be the teacher's (stage 0 teacher rollouts).

    Args:
        log: a finished `rollout.EpisodeLog`.
        stage: stage index written into the ids.
        history: prompt history mode (none | actions | frames:K).
        rgb: keep the 96x54 frame as PNG (the log must then carry `rgb96`).
    """
    spec = prompts.HistorySpec.parse(history)
    scene = log.scene
    fp = scene.fingerprint()
    eid = episode_id(stage, scene.regime, scene.seed)
    rows = []
    for st, ob in zip(log.steps, log.observations()):
        relabel = st.teacher is not None
        action = st.teacher if relabel else st.action
        if action is None:
            raise ValueError(f"{eid} step {st.t}: no teacher label (roll out with label_with_teacher=True)")
        rec = prompts.record(prompt(ob, spec), action)
        if rgb and st.rgb96 is None:
            raise ValueError(f"{eid}: rgb=True needs a rollout with want_rgb=True")
        rows.append(
            {
                "episode_id": eid,
                "step": st.t,
                "seed": scene.seed,
                "split": split_of(scene.seed),
                "stage": stage,
                "regime": scene.regime,
                "label": scene.label,
                "label_source": "teacher_relabel" if relabel else "teacher_rollout",
                "scene_fingerprint": fp,
                "instruction": scene.instruction,
                "ascii": st.raster,
                "history": str(spec),
                "action": action,
                "policy_action": st.raw,
                "prompt": rec["prompt"],
                "completion": rec["completion"],
                "rgb96_png": png_bytes(st.rgb96) if rgb else None,
                "outcome": log.outcome,
                "success": bool(log.success),
            }
        )
    return rows


def shard_bytes(rows: list[dict]) -> bytes:
    """Byte-deterministic Parquet of `rows`: fixed schema, row order, compression; no timestamps."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist(rows, schema=_schema())
    buf = io.BytesIO()
    pq.write_table(table, buf, compression=PARQUET_COMPRESSION, compression_level=PARQUET_LEVEL, row_group_size=4096)
    return buf.getvalue()


def _stats(rows: list[dict]) -> dict:
    """Shard metadata from its rows: counts per regime and the seed range (for the leak check)."""
    regimes: dict[str, dict[str, int]] = {}
    eps: dict[str, set] = {}
    failed: dict[str, set] = {}
    for r in rows:
        regimes.setdefault(r["regime"], {"episodes": 0, "rows": 0, "failed": 0})["rows"] += 1
        eps.setdefault(r["regime"], set()).add(r["episode_id"])
        if not r["success"]:  # a teacher failure (a bug, or a learner's failed DAgger episode)
            failed.setdefault(r["regime"], set()).add(r["episode_id"])
    for k, e in eps.items():
        regimes[k]["episodes"] = len(e)
        regimes[k]["failed"] = len(failed.get(k, ()))
    return {"rows": len(rows), "episodes": sum(len(e) for e in eps.values()), "regimes": regimes,
            "seed_min": min(r["seed"] for r in rows), "seed_max": max(r["seed"] for r in rows)}


def run_shard(job: ShardJob, policy=None) -> tuple[bytes, dict]:
    """Roll the teacher out on a job's episodes; returns (Parquet bytes, shard metadata)."""
    from .rollout import run_episodes

    specs = job.specs()
    for sp in specs:  # the leak guard at the source: a job only ever draws seeds of its own split
        if split_of(sp.seed) != job.split:
            raise LeakError(f"seed {sp.seed} of split {split_of(sp.seed)} in a {job.split} job")
    from .policies.base import TeacherPolicy

    logs = run_episodes(policy or TeacherPolicy(), specs, batch_size=len(specs), want_rgb=job.rgb)
    rows = [r for log in logs for r in episode_rows(log, job.stage, job.history, job.rgb)]
    data = shard_bytes(rows)
    meta = {"file": f"{DATA_DIR}/{job.name}", "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data),
            "first_episode": job.start, **_stats(rows)}
    return data, meta


# ---- files -----------------------------------------------------------------------------------


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _sidecar(out: Path, name: str) -> Path:
    return out / SIDECAR_DIR / f"{name}.json"


def _done_meta(out: Path, job: ShardJob) -> dict | None:
    """The sidecar of a finished shard whose file still matches it, else None."""
    side, path = _sidecar(out, job.name), out / DATA_DIR / job.name
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    if not path.exists() or path.stat().st_size != meta.get("bytes") or sha256_file(path) != meta.get("sha256"):
        return None
    return meta


def _save_shard(out: Path, name: str, data: bytes, meta: dict) -> None:
    _atomic_write(out / DATA_DIR / name, data)
    _atomic_write(_sidecar(out, name), _json_bytes(meta))  # after the shard: a sidecar always vouches for a complete file


def _manifest(config: dict, execution: dict, shard_metas: list[dict], source: str) -> dict:
    counts: dict[str, dict[str, int]] = {}
    for m in shard_metas:
        for r, c in m["regimes"].items():
            t = counts.setdefault(r, {"episodes": 0, "rows": 0, "failed": 0})
            for k in t:
                t[k] += c[k]
    return {
        "format_version": FORMAT_VERSION,
        "prompt_version": prompts.PROMPT_VERSION,
        "history": config["history"],
        "split": config["split"],
        "stage": config["stage"],
        "source": source,
        "seed_scheme": {"split_base": SPLITS[config["split"]], "split_size": SPLIT_SIZE, "stage_offset": STAGE_OFFSET,
                        "rule": "seed = split_base + stage * stage_offset + episode_index"},
        "config": config,
        "execution": execution,
        "counts": counts,
        "totals": {k: sum(c[k] for c in counts.values()) for k in ("episodes", "rows", "failed")},
        "shards": shard_metas,
    }


# ---- stage-0 generation ----------------------------------------------------------------------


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
    import ray

    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
    task = ray.remote(num_cpus=1)(run_shard)
    pending = [task.remote(j) for j in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])  # bytes come back to the driver: no shared filesystem needed


def generate(cfg: GenerateConfig) -> dict:
    """Generate (or finish) the dataset of `cfg`; returns its manifest.

    Resumable: shards already on disk with a matching sidecar are kept; a config that differs from
    the one the directory was started with is refused.
    """
    out = cfg.out
    config = cfg.data_config()
    jobs = shard_jobs(cfg)
    (out / DATA_DIR).mkdir(parents=True, exist_ok=True)
    (out / SIDECAR_DIR).mkdir(exist_ok=True)
    started = out / SIDECAR_DIR / "config.json"
    if started.exists():
        prev = json.loads(started.read_text())
        if prev != config:
            raise ValueError(f"{out} holds a run with another config {prev}; use a new --out (or delete it)")
    else:
        _atomic_write(started, _json_bytes(config))
    for stale in [*(out / DATA_DIR).glob(".*.tmp*"), *(out / SIDECAR_DIR).glob(".*.tmp*")]:
        stale.unlink()  # half-written files of a killed run
    metas: dict[int, dict] = {}
    for job in jobs:
        m = _done_meta(out, job)
        if m is not None:
            metas[job.index] = m
    todo = [j for j in jobs if j.index not in metas]
    total = sum(j.count for j in jobs)
    workers = cfg.workers or os.cpu_count() or 1
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, initial=sum(m["episodes"] for m in metas.values()), unit="ep", desc=f"generate {cfg.split} stage {cfg.stage}", file=sys.stderr, smoothing=0.1)
    by_name = {j.name: j for j in jobs}
    results = _ray_results(todo, cfg.ray) if cfg.ray else _local_results(todo, min(workers, max(len(todo), 1)))
    for data, meta in results:
        name = Path(meta["file"]).name
        _save_shard(out, name, data, meta)
        metas[by_name[name].index] = meta
        if bar is not None:
            bar.update(meta["episodes"])
    if bar is not None:
        bar.close()
    shard_metas = [metas[j.index] for j in jobs]
    for j, m in zip(jobs, shard_metas):
        if m["episodes"] != j.count:
            raise DataFormatError(f"shard {j.name} has {m['episodes']} episodes, expected {j.count}")
    execution = {"workers": workers if not cfg.ray else None, "ray": cfg.ray}
    manifest = _manifest(config, execution, shard_metas, source="teacher")
    check_split(manifest)
    _atomic_write(out / MANIFEST, _json_bytes(manifest))  # last: its presence means the dataset is complete
    return manifest


# ---- any rollouts (DAgger stages) ------------------------------------------------------------


def write_dataset(out: Path, episodes: Iterable, *, split: str = "train", stage: int = 0,
                  history: str = prompts.DEFAULT_HISTORY, rgb: bool = True,
                  shard_episodes: int = SHARD_EPISODES, source: str = "teacher", extra: dict | None = None) -> dict:
    """Write finished `EpisodeLog`s (teacher rollouts, or learner rollouts relabelled by the teacher).

    Shards are cut every `shard_episodes` episodes in the order given; the manifest has the same
    format as `generate`'s. Every seed must lie in `split` (a train dataset never holds test seeds).

    Args:
        out: new dataset directory.
        episodes: iterable of `rollout.EpisodeLog` (streamed; at most one shard is held in memory).
        split: the split all seeds must come from.
        stage: stage index for ids and the manifest.
        history: prompt history mode.
        rgb: store the 96x54 PNG (rollouts need want_rgb=True).
        shard_episodes: episodes per shard.
        source: what acted, e.g. "teacher" or "policy:hf:runs/stage1" (recorded in the manifest).
        extra: more config to record under `config` (e.g. the DAgger stage's settings).
    Returns:
        the manifest.
    """
    out = Path(out)
    if (out / MANIFEST).exists():
        raise FileExistsError(f"{out} already holds a dataset")
    history = str(prompts.HistorySpec.parse(history))
    (out / DATA_DIR).mkdir(parents=True, exist_ok=True)
    metas: list[dict] = []
    seen: set[str] = set()
    pending: list[dict] = []
    n_pending = 0

    def flush():
        nonlocal pending, n_pending
        if pending:
            data = shard_bytes(pending)
            # numbered now, renamed to NNNNN-of-MMMMM below once the shard count is known
            _atomic_write(out / DATA_DIR / f".part-{len(metas):05d}", data)
            metas.append({"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data),
                          "first_episode": len(metas) * shard_episodes, **_stats(pending)})
        pending, n_pending = [], 0

    for log in episodes:
        if split_of(log.scene.seed) != split:
            raise LeakError(f"episode seed {log.scene.seed} is a {split_of(log.scene.seed)} seed, not {split}")
        rows = episode_rows(log, stage, history, rgb)
        eid = episode_id(stage, log.scene.regime, log.scene.seed)
        if eid in seen:
            raise ValueError(f"duplicate episode {eid}")
        seen.add(eid)
        pending += rows
        n_pending += 1
        if n_pending >= shard_episodes:
            flush()
    flush()
    for i, meta in enumerate(metas):
        name = f"{split}-{i:05d}-of-{len(metas):05d}.parquet"
        os.replace(out / DATA_DIR / f".part-{i:05d}", out / DATA_DIR / name)
        meta["file"] = f"{DATA_DIR}/{name}"
    config = {"split": split, "stage": stage, "history": history, "rgb": rgb, "shard_episodes": shard_episodes, **(extra or {})}
    manifest = _manifest(config, {}, metas, source)
    check_split(manifest)
    _atomic_write(out / MANIFEST, _json_bytes(manifest))
    return manifest


# ---- reading and checks ----------------------------------------------------------------------


def read_manifest(data_dir: Path) -> dict:
    """The manifest of a complete dataset (format version and shard list checked, shard bytes not:
    see `verify`); raises `DataFormatError` naming the directory or file on a missing or foreign one."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise DataFormatError(f"{data_dir}: no such dataset directory")
    path = data_dir / MANIFEST
    if not path.exists():
        raise DataFormatError(f"{data_dir} has no {MANIFEST} (not a dataset, or its generation did not finish)")
    try:
        manifest = json.loads(path.read_text())
    except ValueError as e:
        raise DataFormatError(f"{path}: not valid JSON ({e})") from e
    version = manifest.get("format_version") if isinstance(manifest, dict) else None
    if version != FORMAT_VERSION:
        raise DataFormatError(f"{path}: dataset format_version {version!r}, this asciivla reads {FORMAT_VERSION}; regenerate it")
    shards = manifest.get("shards")
    if not isinstance(shards, list) or not all(isinstance(s, dict) and {"file", "sha256"} <= s.keys() for s in shards):
        raise DataFormatError(f"{path}: no list of shards with file and sha256 (not written by asciivla)")
    return manifest


def verify(data_dir: Path) -> dict:
    """Check the manifest (format version) and every shard it lists: present, of the recorded size,
    and of the recorded sha256 (hashed in 1 MiB blocks). Returns the manifest; raises
    `DataFormatError` naming the first bad file."""
    manifest = read_manifest(data_dir)
    for s in manifest["shards"]:
        path = Path(data_dir) / s["file"]
        if not path.is_file():
            raise DataFormatError(f"{path}: shard listed in {MANIFEST} is missing")
        size = path.stat().st_size
        if "bytes" in s and size != s["bytes"]:  # a truncated copy fails here without hashing
            raise DataFormatError(f"{path}: {size} bytes, {MANIFEST} says {s['bytes']} (truncated or damaged shard)")
        if sha256_file(path) != s["sha256"]:
            raise DataFormatError(f"{path}: sha256 differs from {MANIFEST} (damaged shard)")
    return manifest


def load_records(data_dir: Path, columns: Sequence[str] | None = None, cache_dir: str | None = None):
    """The dataset as one `datasets.Dataset` (format version and shard hashes verified), ready for `SFTTrainer`.

    Args:
        data_dir: a dataset directory.
        columns: keep only these columns (e.g. ["prompt", "completion"]).
        cache_dir: `datasets` cache (default: the HF cache).
    """
    import datasets

    manifest = verify(data_dir)
    files = [str(Path(data_dir) / s["file"]) for s in manifest["shards"]]
    ds = datasets.load_dataset("parquet", data_files={manifest["split"]: files}, split=manifest["split"],
                               columns=list(columns) if columns else None, cache_dir=cache_dir)
    return ds


def check_split(manifest: dict) -> None:
    """Every shard's seeds lie in the manifest's split (a train dataset never holds val/test seeds)."""
    split = manifest["split"]
    lo, hi = SPLITS[split], SPLITS[split] + SPLIT_SIZE
    for s in manifest["shards"]:
        if not (lo <= s["seed_min"] and s["seed_max"] < hi):
            raise LeakError(f"shard {s['file']} holds seeds [{s['seed_min']}, {s['seed_max']}] outside the {split} split")


def _seeds(data_dir: Path) -> set[int]:
    import pyarrow.parquet as pq

    manifest = read_manifest(data_dir)
    seeds: set[int] = set()
    for s in manifest["shards"]:
        seeds.update(pq.read_table(Path(data_dir) / s["file"], columns=["seed"]).column("seed").to_pylist())
    return seeds


def check_no_leak(train_dir: Path, *other_dirs: Path) -> None:
    """Refuse a training dataset that is not `train`, holds a non-train seed, or shares a seed or
    scene with any of `other_dirs` (val/test datasets). Reads the seed column, not only the manifest."""
    import pyarrow.parquet as pq

    manifest = read_manifest(train_dir)
    if manifest["split"] != "train":
        raise LeakError(f"{train_dir} is a {manifest['split']} dataset, not train")
    check_split(manifest)
    train = _seeds(train_dir)
    bad = sorted(s for s in train if split_of(s) != "train")
    if bad:
        raise LeakError(f"{train_dir} holds non-train seeds, e.g. {bad[:5]}")
    fps = set()
    for s in manifest["shards"]:
        fps.update(pq.read_table(Path(train_dir) / s["file"], columns=["scene_fingerprint"]).column(0).to_pylist())
    for d in other_dirs:
        shared = train & _seeds(d)
        if shared:
            raise LeakError(f"{train_dir} and {d} share seeds, e.g. {sorted(shared)[:5]}")
        other = read_manifest(d)
        for s in other["shards"]:
            common = fps.intersection(pq.read_table(Path(d) / s["file"], columns=["scene_fingerprint"]).column(0).to_pylist())
            if common:
                raise LeakError(f"{train_dir} and {d} share scenes, e.g. {sorted(common)[:3]}")


# ---- command ---------------------------------------------------------------------------------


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



DATA_USAGE = """usage: asciivla data verify DIR [DIR ...]

Check datasets before use (train and tokens run the same check): the manifest's format_version, and
every shard it lists is present, of the recorded size and of the recorded sha256."""


def data_main(argv: list[str]) -> int:
    """`asciivla data verify DIR [DIR ...]`: exit 0 when every dataset checks out, else 2 naming the bad file."""
    if not argv:
        print(DATA_USAGE, file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help") or argv[1:2] in (["-h"], ["--help"]):
        print(DATA_USAGE)
        return 0
    if argv[0] != "verify":
        raise InputError(f"unknown data command {argv[0]!r}: use `asciivla data verify DIR`")
    if len(argv) < 2:
        raise InputError("data verify: give at least one dataset directory")
    for d in map(Path, argv[1:]):
        m = verify(d)
        size = sum(s.get("bytes", 0) for s in m["shards"])
        print(f"{d}: ok (format_version {m['format_version']}, {len(m['shards'])} shards, "
              f"{m.get('totals', {}).get('rows', '?')} records, {size / 1e6:.1f} MB, sha256 verified)")
    return 0
