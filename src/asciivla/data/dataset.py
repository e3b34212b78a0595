"""The dataset format, and the one module that reads and writes it.

A dataset directory holds `data/{split}-NNNNN-of-MMMMM.parquet` shards, one row per decision step,
and a `manifest.json` written last (format version, full config, per-regime counts, per-shard
sha256). A row is built from a finished rollout by `episode_rows`: the step's prompt (from
`observation.prompt`) and the teacher's action as chat messages in the conversational
prompt-completion form, plus the raster, the 96x54 frame as PNG and the episode's facts. Both
training engines read these rows (`training/trainer.py`'s Trainer path through `load_records`, the fast engine
through `read_records`) and compute the loss on the completion only.

Writing: `write_dataset` (finished episodes, e.g. a DAgger stage), `write_rows` (rows already
made, e.g. a stage's mixture), and for the resumable, parallel stage-0 generation of `data/generate.py`
`resume_shards`, `save_shard` and `write_manifest`: each shard is written atomically (tmp + rename),
then a sidecar with its sha256 under `.shards/`, so a restarted run keeps every shard its sidecar
vouches for. Reading: `read_manifest`, `verify` (every shard's size and sha256), `read_records`,
`load_records`, and the leak checks. No other module opens a shard or a manifest. See docs/data.md.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import sys
from pathlib import Path
from typing import Iterable, Iterator, Sequence

from ..acting import prompts
from ..acting.observation import prompt
from ..core.errors import InputError
from ..core.splits import SPLIT_SIZE, SPLITS, STAGE_OFFSET, split_of

FORMAT_VERSION = 2
# Version 2 added the consequence columns (CONSEQUENCE_COLUMNS); a version-1 dataset reads with them null.
READABLE_VERSIONS = (1, 2)
CONSEQUENCE_COLUMNS = ("rejected", "rejected_reason", "rejected_score", "policy_reason", "policy_score", "candidates")
SHARD_EPISODES = 250
PARQUET_COMPRESSION = "zstd"
PARQUET_LEVEL = 3
PNG_LEVEL = 6
MANIFEST = "manifest.json"
DATA_DIR = "data"
SIDECAR_DIR = ".shards"  # hidden, so `datasets` never mistakes it for data


class DataFormatError(InputError, ValueError):
    """A dataset directory that this asciivla cannot read (wrong version, damaged or incomplete)."""


class LeakError(InputError, ValueError):
    """Seeds of another split found where they must not be (e.g. test seeds in training data)."""


def episode_id(stage: int, regime: str, seed: int) -> str:
    """'stage0-simple-000123' when the seed is in the stage's own range, else 'stage1-simple-s<seed>'."""
    k = seed - SPLITS[split_of(seed)] - stage * STAGE_OFFSET
    return f"stage{stage}-{regime}-{k:06d}" if 0 <= k < STAGE_OFFSET else f"stage{stage}-{regime}-s{seed}"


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
            # what the simulator says of other actions from this state (`core/consequences.py`): the rejected
            # action with its reason and score, the verdict on the policy's own output, and every judged
            # candidate as JSON; null in teacher rollouts and where nothing was judged
            ("rejected", pa.string()),
            ("rejected_reason", pa.string()),
            ("rejected_score", pa.float64()),
            ("policy_reason", pa.string()),
            ("policy_score", pa.float64()),
            ("candidates", pa.string()),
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
        # policy_action: the policy's turn as the next prompt shows it (the training engine rebuilds the
        # history from it): its raw output, or under a shield's detour (a deferred GRIP too) what ran
        turn = st.shield.executed if st.shield is not None and st.shield.kind == "detour" else st.raw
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
                "policy_action": turn,
                "prompt": rec["prompt"],
                "completion": rec["completion"],
                "rgb96_png": png_bytes(st.rgb96) if rgb else None,
                "outcome": log.outcome,
                "success": bool(log.success),
                **consequence_columns(st.consequence),
            }
        )
    return rows


def consequence_columns(judged: dict | None) -> dict:
    """The version-2 columns of one step from its `StepLog.consequence` (None: all null).

    `judged` holds "policy" (the verdict record on the policy's own output, or None), "rejected"
    (the chosen rejected verdict record, or None) and "candidates" (every judged verdict record)."""
    if judged is None:
        return dict.fromkeys(CONSEQUENCE_COLUMNS)
    pol, rej = judged.get("policy"), judged.get("rejected")
    return {"rejected": rej["action"] if rej else None, "rejected_reason": rej["reason"] if rej else None,
            "rejected_score": float(rej["score"]) if rej else None,
            "policy_reason": pol["reason"] if pol else None, "policy_score": float(pol["score"]) if pol else None,
            "candidates": json.dumps(judged.get("candidates", []), sort_keys=True)}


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


def shard_name(split: str, index: int, n_shards: int) -> str:
    """File name (under `data/`) of shard `index` of `n_shards`."""
    return f"{split}-{index:05d}-of-{n_shards:05d}.parquet"


def shard_meta(name: str, shard: bytes, rows: list[dict], first_episode: int) -> dict:
    """What the manifest records of a shard: file, sha256, size, counts per regime and seed range."""
    return {"file": f"{DATA_DIR}/{name}", "sha256": hashlib.sha256(shard).hexdigest(), "bytes": len(shard),
            "first_episode": first_episode, **_stats(rows)}


# ---- writing ---------------------------------------------------------------------------------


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


def resume_shards(out: Path, config: dict, names: Sequence[str]) -> dict[str, dict]:
    """Start, or resume, writing the dataset of `config` in `out`: refuse a directory begun with another
    config, drop half-written files of a killed run, and return the metadata of every shard of `names`
    already on disk whose sidecar still matches its bytes."""
    out = Path(out)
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
    done = {name: _done_meta(out, name) for name in names}
    return {name: m for name, m in done.items() if m is not None}


def _done_meta(out: Path, name: str) -> dict | None:
    """The sidecar of a finished shard whose file still matches it, else None."""
    side, path = _sidecar(out, name), out / DATA_DIR / name
    try:
        meta = json.loads(side.read_text())
    except (OSError, ValueError):
        return None
    if not path.exists() or path.stat().st_size != meta.get("bytes") or sha256_file(path) != meta.get("sha256"):
        return None
    return meta


def save_shard(out: Path, name: str, shard: bytes, meta: dict) -> None:
    """Write one finished shard of a resumable run, then its sidecar (which vouches for a complete file)."""
    _atomic_write(Path(out) / DATA_DIR / name, shard)
    _atomic_write(_sidecar(Path(out), name), _json_bytes(meta))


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


def write_manifest(out: Path, config: dict, execution: dict, shard_metas: list[dict], source: str) -> dict:
    """Check the shards' seeds against the split and write the manifest, last: its presence means the
    dataset is complete. `config` needs split, stage and history; `execution` holds the settings that
    change no byte (workers, Ray). Returns the manifest."""
    manifest = _manifest(config, execution, shard_metas, source)
    check_split(manifest)
    _atomic_write(Path(out) / MANIFEST, _json_bytes(manifest))
    return manifest


def write_rows(out: Path, shards: Iterable[list[dict]], config: dict, source: str) -> dict:
    """Write a new dataset of `shards` (each a list of `episode_rows` records, streamed: one shard in
    memory at a time) named `{split}-NNNNN-of-MMMMM`, then its manifest; returns the manifest.

    Args:
        out: new dataset directory.
        shards: the rows of each shard, in order.
        config: what made the rows, recorded under `config` (split, stage and history at least).
        source: what acted, e.g. "teacher", "policy:hf:runs/stage1" or "mixture".
    """
    out = Path(out)
    if (out / MANIFEST).exists():
        raise FileExistsError(f"{out} already holds a dataset")
    (out / DATA_DIR).mkdir(parents=True, exist_ok=True)
    metas: list[dict] = []
    for rows in shards:
        part = f".part-{len(metas):05d}"  # renamed to NNNNN-of-MMMMM below once the shard count is known
        shard = shard_bytes(rows)
        _atomic_write(out / DATA_DIR / part, shard)
        metas.append(shard_meta(part, shard, rows, first_episode=sum(m["episodes"] for m in metas)))
    for i, meta in enumerate(metas):
        name = shard_name(config["split"], i, len(metas))
        os.replace(out / meta["file"], out / DATA_DIR / name)
        meta["file"] = f"{DATA_DIR}/{name}"
    return write_manifest(out, config, {}, metas, source)


def write_dataset(out: Path, episodes: Iterable, *, split: str = "train", stage: int = 0,
                  history: str = prompts.DEFAULT_HISTORY, rgb: bool = True,
                  shard_episodes: int = SHARD_EPISODES, source: str = "teacher", extra: dict | None = None) -> dict:
    """Write finished `EpisodeLog`s (teacher rollouts, or learner rollouts relabelled by the teacher).

    Shards are cut every `shard_episodes` episodes in the order given; the manifest has the same
    format as stage-0 generation's. Every seed must lie in `split` (a train dataset never holds test seeds).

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
    history = str(prompts.HistorySpec.parse(history))
    seen: set[str] = set()

    def shards() -> Iterator[list[dict]]:
        pending: list[dict] = []
        n = 0
        for log in episodes:
            if split_of(log.scene.seed) != split:
                raise LeakError(f"episode seed {log.scene.seed} is a {split_of(log.scene.seed)} seed, not {split}")
            eid = episode_id(stage, log.scene.regime, log.scene.seed)
            if eid in seen:
                raise ValueError(f"duplicate episode {eid}")
            seen.add(eid)
            pending += episode_rows(log, stage, history, rgb)
            n += 1
            if n >= shard_episodes:
                yield pending
                pending, n = [], 0
        if pending:
            yield pending

    config = {"split": split, "stage": stage, "history": history, "rgb": rgb, "shard_episodes": shard_episodes, **(extra or {})}
    return write_rows(out, shards(), config, source)


# ---- reading and checks ----------------------------------------------------------------------


def complete(data_dir: Path) -> bool:
    """Whether `data_dir` holds a finished dataset (its manifest, written last, is there)."""
    return (Path(data_dir) / MANIFEST).exists()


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
    if version not in READABLE_VERSIONS:
        raise DataFormatError(f"{path}: dataset format_version {version!r}, this asciivla reads "
                              f"{', '.join(map(str, READABLE_VERSIONS))}; regenerate it")
    shards = manifest.get("shards")
    if not isinstance(shards, list) or not all(isinstance(s, dict) and {"file", "sha256"} <= s.keys() for s in shards):
        raise DataFormatError(f"{path}: no list of shards with file and sha256 (not written by asciivla)")
    return manifest


def manifest_sha256(data_dir: Path) -> str:
    """sha256 of the manifest's bytes, after `read_manifest`'s checks (what a training run records)."""
    read_manifest(data_dir)
    return hashlib.sha256((Path(data_dir) / MANIFEST).read_bytes()).hexdigest()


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


_DEMO_COLUMNS = ("label_source", "success")


def _demonstration(label_source: str, success: bool) -> bool:
    return label_source != "teacher_rollout" or bool(success)


def _wanted(columns: Sequence[str] | None, demonstrations: bool) -> list[str] | None:
    """The columns to read: `columns` (None: all) and those the demonstration filter needs."""
    return None if columns is None else list(dict.fromkeys([*columns, *(_DEMO_COLUMNS if demonstrations else ())]))


def read_records(data_dir: Path, columns: Sequence[str] | None = None, *, demonstrations: bool = False) -> Iterator[dict]:
    """The rows of a dataset as dicts, shard by shard in manifest order, after `verify` (a damaged or
    foreign shard is refused by name before any is read).

    Args:
        data_dir: a dataset directory.
        columns: read only these columns (default all).
        demonstrations: leave out the rows of failed teacher rollouts (a teacher bug, no demonstration);
            relabelled learner rows are kept, failed or not, since each label is the teacher's for its state.
    """
    import pyarrow.parquet as pq

    cols = _wanted(columns, demonstrations)
    manifest = verify(data_dir)
    missing: tuple[str, ...] = ()
    if manifest["format_version"] < 2:  # written before the consequence columns: they read as null
        missing = CONSEQUENCE_COLUMNS if cols is None else tuple(c for c in cols if c in CONSEQUENCE_COLUMNS)
        cols = None if cols is None else [c for c in cols if c not in CONSEQUENCE_COLUMNS]
    for s in manifest["shards"]:
        for r in pq.read_table(Path(data_dir) / s["file"], columns=cols).to_pylist():
            if not demonstrations or _demonstration(r["label_source"], r["success"]):
                yield {**r, **dict.fromkeys(missing)} if missing else r


def load_records(data_dir: Path, columns: Sequence[str] | None = None, cache_dir: str | None = None, *,
                 demonstrations: bool = False):
    """The dataset as one `datasets.Dataset` (format version and shard hashes verified), for the Trainer.

    Args:
        data_dir: a dataset directory.
        columns: keep only these columns (e.g. ["prompt", "completion"]).
        cache_dir: `datasets` cache (default: the HF cache).
        demonstrations: leave out the rows of failed teacher rollouts (see `read_records`).
    """
    import datasets

    manifest = verify(data_dir)
    files = [str(Path(data_dir) / s["file"]) for s in manifest["shards"]]
    cols = _wanted(columns, demonstrations)
    ds = datasets.load_dataset("parquet", data_files={manifest["split"]: files}, split=manifest["split"],
                               columns=cols, cache_dir=cache_dir)
    if demonstrations:
        ds = ds.filter(_demonstration, input_columns=list(_DEMO_COLUMNS))
    return ds.select_columns(list(columns)) if columns else ds


def check_split(manifest: dict) -> None:
    """Every shard's seeds lie in the manifest's split (a train dataset never holds val/test seeds)."""
    split = manifest["split"]
    lo, hi = SPLITS[split], SPLITS[split] + SPLIT_SIZE
    for s in manifest["shards"]:
        if not (lo <= s["seed_min"] and s["seed_max"] < hi):
            raise LeakError(f"shard {s['file']} holds seeds [{s['seed_min']}, {s['seed_max']}] outside the {split} split")


def _seeds_and_scenes(data_dir: Path) -> tuple[set[int], set[str]]:
    rows = list(read_records(data_dir, ["seed", "scene_fingerprint"]))
    return {r["seed"] for r in rows}, {r["scene_fingerprint"] for r in rows}


def check_no_leak(train_dir: Path, *other_dirs: Path) -> None:
    """Refuse a training dataset that is not `train`, holds a non-train seed, or shares a seed or
    scene with any of `other_dirs` (val/test datasets). Reads the seed column, not only the manifest."""
    manifest = read_manifest(train_dir)
    if manifest["split"] != "train":
        raise LeakError(f"{train_dir} is a {manifest['split']} dataset, not train")
    check_split(manifest)
    train, fps = _seeds_and_scenes(train_dir)
    bad = sorted(s for s in train if split_of(s) != "train")
    if bad:
        raise LeakError(f"{train_dir} holds non-train seeds, e.g. {bad[:5]}")
    for d in other_dirs:
        seeds, scenes = _seeds_and_scenes(d)
        shared = train & seeds
        if shared:
            raise LeakError(f"{train_dir} and {d} share seeds, e.g. {sorted(shared)[:5]}")
        common = fps & scenes
        if common:
            raise LeakError(f"{train_dir} and {d} share scenes, e.g. {sorted(common)[:3]}")


# ---- command ---------------------------------------------------------------------------------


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
        judged = consequence_counts(d)
        if judged["judged"]:
            print(f"  consequences: {judged['judged']} states judged, {judged['with_rejected']} with a rejected action; "
                  f"policy's own output: {counts_text(judged['policy'])}; rejected: {counts_text(judged['rejected'])}")
    return 0


def consequence_counts(data_dir: Path) -> dict:
    """How many rows were judged, how many carry a rejected action, and the reasons of each (counts)."""
    from collections import Counter

    pol, rej, judged = Counter(), Counter(), 0
    for r in read_records(data_dir, ["candidates", "policy_reason", "rejected_reason"]):
        if r["candidates"] is None:
            continue
        judged += 1
        if r["policy_reason"] is not None:
            pol[r["policy_reason"]] += 1
        if r["rejected_reason"] is not None:
            rej[r["rejected_reason"]] += 1
    return {"judged": judged, "with_rejected": sum(rej.values()), "policy": dict(pol.most_common()),
            "rejected": dict(rej.most_common())}


def counts_text(counts: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in counts.items()) or "none"
