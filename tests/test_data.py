"""Stage-0 datasets: records, loading with `datasets`, determinism, kill/resume, leak checks."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from asciivla.acting import prompts
from asciivla.acting.policy import TeacherPolicy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.core import dsl
from asciivla.core.splits import STAGE_OFFSET, episode_seed, split_of
from asciivla.data import dataset, generate

MIX = "simple=4,blocked=2,undefined=2"
DATASETS = "loading records needs `datasets` (the [data] extra)"


def _gen(out: Path, **kw) -> dict:
    kw = {"mix": MIX, "shard_episodes": 3, "workers": 1, "progress": False, **kw}
    return generate.generate(generate.GenerateConfig(out=out, **kw))


def _snapshot(d: Path) -> dict:
    """Every shard's bytes plus the manifest without its execution settings."""
    snap = {p.name: p.read_bytes() for p in sorted((d / dataset.DATA_DIR).glob("*.parquet"))}
    manifest = json.loads((d / dataset.MANIFEST).read_text())
    manifest.pop("execution")
    snap["manifest"] = manifest
    return snap


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    _gen(out)
    return out


def test_records_load_with_datasets(tiny, tmp_path):
    datasets = pytest.importorskip("datasets", reason=DATASETS)

    manifest = dataset.read_manifest(tiny)
    assert manifest["format_version"] == dataset.FORMAT_VERSION and manifest["history"] == "actions"
    assert manifest["config"]["mix"] == MIX and len(manifest["shards"]) == 4  # simple 3+1, blocked 2, undefined 2
    ds = datasets.load_dataset("parquet", data_dir=str(tiny), cache_dir=str(tmp_path / "hf"))["train"]
    assert len(ds) == manifest["totals"]["rows"]
    assert {r: c["episodes"] for r, c in manifest["counts"].items()} == {"simple": 4, "blocked": 2, "undefined": 2}
    assert manifest["totals"]["failed"] == 0
    by_episode: dict[str, list[dict]] = {}
    for r in ds:
        by_episode.setdefault(r["episode_id"], []).append(r)
        assert split_of(r["seed"]) == "train" and r["stage"] == 0 and r["split"] == "train"
        assert [m["role"] for m in r["prompt"]] == ["system", "user"]
        assert r["prompt"][0]["content"] == prompts.SYSTEM_PROMPT
        assert r["completion"] == [{"role": "assistant", "content": r["action"]}]
        assert dsl.format_action(dsl.parse(r["action"])) == r["action"]
        assert r["policy_action"] == r["action"] and r["label_source"] == "teacher_rollout"
        lines = r["ascii"].split("\n")
        assert len(lines) == 54 and all(len(x) == 96 for x in lines)
        assert r["prompt"][1]["content"].endswith("Image:\n" + r["ascii"])
        img = cv2.imdecode(np.frombuffer(r["rgb96_png"], np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (54, 96, 3)
    assert len(by_episode) == 8
    for eid, rows in by_episode.items():
        regime = rows[0]["regime"]
        assert eid.startswith(f"stage0-{regime}-")
        assert [r["step"] for r in rows] == list(range(len(rows)))
        assert len({r["seed"] for r in rows}) == 1 and len({r["success"] for r in rows}) == 1
        assert rows[0]["success"]  # the teacher solves or correctly declares every certified scene
        for i, r in enumerate(rows):  # the default history is the episode's previous actions
            prev = " ".join(x["action"] for x in rows[:i]) or "none"
            assert f"Previous actions: {prev}\n" in r["prompt"][1]["content"]
        if regime != "simple":
            assert [r["action"] for r in rows] == [f"UNREACHABLE({rows[0]['label']})"]


def test_load_records_checks_format_version(tiny, tmp_path):
    pytest.importorskip("datasets", reason=DATASETS)
    ds = dataset.load_records(tiny, columns=["prompt", "completion"], cache_dir=str(tmp_path / "hf"))
    assert ds.column_names == ["prompt", "completion"]
    bad = tmp_path / "bad"
    shutil.copytree(tiny, bad)
    m = json.loads((bad / dataset.MANIFEST).read_text())
    m["format_version"] = dataset.FORMAT_VERSION + 1
    (bad / dataset.MANIFEST).write_text(json.dumps(m))
    with pytest.raises(dataset.DataFormatError, match="format_version"):
        dataset.load_records(bad)
    (bad / dataset.MANIFEST).unlink()
    with pytest.raises(dataset.DataFormatError, match="manifest"):
        dataset.load_records(bad)


def test_damaged_or_foreign_data_is_refused_by_file_before_reading(tiny, tmp_path):
    """verify, both record readers and `asciivla data verify` name the bad file; nothing is read first."""
    pytest.importorskip("datasets", reason=DATASETS)
    assert dataset.verify(tiny)["format_version"] == dataset.FORMAT_VERSION
    cut = tmp_path / "cut"
    shutil.copytree(tiny, cut)
    shard = cut / dataset.read_manifest(cut)["shards"][2]["file"]
    shard.write_bytes(shard.read_bytes()[:-1])  # one byte short: pyarrow would say only "magic bytes not found"
    for read in (dataset.verify, dataset.load_records, lambda d: next(dataset.read_records(d))):
        with pytest.raises(dataset.DataFormatError, match=re.escape(f"{shard}: ") + ".*truncated"):
            read(cut)
    flipped = tmp_path / "flipped"  # same size, one byte changed: only the hash sees it
    shutil.copytree(tiny, flipped)
    shard = flipped / dataset.read_manifest(flipped)["shards"][0]["file"]
    raw = bytearray(shard.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    shard.write_bytes(bytes(raw))
    with pytest.raises(dataset.DataFormatError, match=re.escape(f"{shard}: sha256")):
        dataset.verify(flipped)
    old = tmp_path / "old"
    shutil.copytree(tiny, old)
    m = json.loads((old / dataset.MANIFEST).read_text())
    m["format_version"] = 0
    (old / dataset.MANIFEST).write_text(json.dumps(m))
    with pytest.raises(dataset.DataFormatError, match=re.escape(f"{old / dataset.MANIFEST}: dataset format_version 0")):
        next(dataset.read_records(old, demonstrations=True))
    assert dataset.data_main(["verify", str(tiny)]) == 0
    with pytest.raises(dataset.DataFormatError, match=re.escape(str(shard))):
        dataset.data_main(["verify", str(tiny), str(flipped)])


def test_seeds_follow_the_stage_offsets():
    assert episode_seed("train", 0, 5) == 5
    assert episode_seed("train", 2, 5) == 2 * STAGE_OFFSET + 5
    assert episode_seed("test", 1, 0) == 2 * 10**9 + STAGE_OFFSET
    assert dataset.episode_id(1, "simple", episode_seed("val", 1, 7)) == "stage1-simple-000007"
    jobs = generate.shard_jobs(generate.GenerateConfig(out=Path("x"), mix="narrow=5,simple=2", shard_episodes=2))
    assert [(j.regime, j.start, j.count) for j in jobs] == [("narrow", 0, 2), ("narrow", 2, 2), ("narrow", 4, 1), ("simple", 0, 2)]
    with pytest.raises(ValueError):
        generate.parse_mix("simple=3,bogus=1")


def test_same_bytes_for_any_worker_count(tiny, tmp_path):
    _gen(tmp_path / "w2", workers=2)
    assert _snapshot(tmp_path / "w2") == _snapshot(tiny)
    dataset.verify(tmp_path / "w2")


def test_same_bytes_on_ray(tiny, tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        m = _gen(tmp_path / "ray", ray="local")
    finally:
        ray.shutdown()
    assert m["execution"]["ray"] == "local"
    assert _snapshot(tmp_path / "ray") == _snapshot(tiny)


def test_killed_run_resumes_to_the_same_dataset(tmp_path):
    pytest.importorskip("datasets", reason=DATASETS)
    mix, out = "simple=24,blocked=8", tmp_path / "killed"
    argv = [sys.executable, "-m", "asciivla.cli", "generate", "--out", str(out), "--mix", mix,
            "--shard-episodes", "2", "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(argv, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sidecars = out / dataset.SIDECAR_DIR
    deadline = time.time() + 60
    while len(list(sidecars.glob("*.parquet.json"))) < 2 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)  # the whole group: no worker outlives the run
    proc.wait()
    done = len(list(sidecars.glob("*.parquet.json")))
    assert not (out / dataset.MANIFEST).exists() and 2 <= done < 16, f"the kill missed the run ({done} shards done)"
    resumed = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert resumed.returncode == 0, resumed.stderr
    _gen(tmp_path / "clean", mix=mix, shard_episodes=2)
    assert _snapshot(out) == _snapshot(tmp_path / "clean") and not list(out.rglob("*.tmp*"))
    ds = dataset.load_records(out, columns=["episode_id", "step"], cache_dir=str(tmp_path / "hf"))
    keys = list(zip(ds["episode_id"], ds["step"]))
    assert len(keys) == len(set(keys)) and len(set(ds["episode_id"])) == 32


def test_damaged_shards_are_redone_and_configs_not_mixed(tiny, tmp_path):
    d = tmp_path / "damaged"
    shutil.copytree(tiny, d)
    shards = sorted((d / dataset.DATA_DIR).glob("*.parquet"))
    shards[0].write_bytes(shards[0].read_bytes()[:100])  # a torn write
    shards[1].unlink()
    (d / dataset.DATA_DIR / f".{shards[1].name}.tmp123").write_bytes(b"PAR1")  # killed mid-write
    (d / dataset.SIDECAR_DIR / f"{shards[2].name}.json").unlink()  # killed between shard and sidecar
    (d / dataset.MANIFEST).unlink()
    with pytest.raises(dataset.DataFormatError):
        dataset.verify(d)
    _gen(d)
    assert _snapshot(d) == _snapshot(tiny) and not list(d.rglob("*.tmp*"))
    with pytest.raises(ValueError, match="another config"):
        _gen(d, history="none")


def test_history_modes():
    (log,) = run_episodes(TeacherPolicy(), [EpisodeSpec("simple", 0)], want_rgb=False)
    assert len(log.steps) >= 3
    none = dataset.episode_rows(log, 0, "none", rgb=False)
    frames = dataset.episode_rows(log, 0, "frames:2", rgb=False)
    assert "Previous actions" not in none[2]["prompt"][1]["content"] and none[2]["history"] == "none"
    user = frames[2]["prompt"][1]["content"]
    assert "Earlier image 2:\n" + log.steps[1].raster in user and "Earlier image 1:\n" + log.steps[0].raster in user
    assert frames[0]["prompt"][1]["content"].count("Image:") == 1


def test_dagger_records_take_the_teacher_label(tmp_path):
    pytest.importorskip("datasets", reason=DATASETS)
    from asciivla.acting.policy import RandomPolicy

    specs = [EpisodeSpec("simple", episode_seed("train", 1, k)) for k in range(3)] + [EpisodeSpec("narrow", episode_seed("train", 1, 0))]
    logs = run_episodes(RandomPolicy(3), specs, label_with_teacher=True, want_rgb=True)
    m = dataset.write_dataset(tmp_path / "s1", logs, stage=1, shard_episodes=2, source="policy:random", extra={"policy": "random"})
    assert m["source"] == "policy:random" and m["config"]["policy"] == "random" and len(m["shards"]) == 2
    assert m["counts"] == {"simple": {"episodes": 3, "rows": sum(len(x.steps) for x in logs[:3]), "failed": sum(not x.success for x in logs[:3])},
                           "narrow": {"episodes": 1, "rows": len(logs[3].steps), "failed": int(not logs[3].success)}}
    ds = dataset.load_records(tmp_path / "s1", cache_dir=str(tmp_path / "hf"))
    steps = [s for log in logs for s in log.steps]
    assert ds["action"] == [s.teacher for s in steps] and ds["policy_action"] == [s.raw for s in steps]
    assert set(ds["label_source"]) == {"teacher_relabel"} and ds["episode_id"][0] == "stage1-simple-000000"
    assert all(c == [{"role": "assistant", "content": s.teacher}] for c, s in zip(ds["completion"], steps))
    dataset.verify(tmp_path / "s1")


def test_no_test_seed_reaches_training_data(tiny, tmp_path):
    test_dir = tmp_path / "test"
    _gen(test_dir, split="test", mix="simple=2,undefined=1")
    dataset.check_no_leak(tiny, test_dir)
    with pytest.raises(dataset.LeakError, match="not train"):
        dataset.check_no_leak(test_dir)
    with pytest.raises(dataset.LeakError, match="share"):
        dataset.check_no_leak(tiny, tiny)
    logs = run_episodes(TeacherPolicy(), [EpisodeSpec("undefined", episode_seed("test", 0, 0))])
    with pytest.raises(dataset.LeakError):
        dataset.write_dataset(tmp_path / "leaky", logs, split="train", rgb=False)
    forged = tmp_path / "forged"  # a train manifest whose shard holds a test seed
    shutil.copytree(tiny, forged)
    m = json.loads((forged / dataset.MANIFEST).read_text())
    m["shards"][0]["seed_max"] = episode_seed("test", 0, 0)
    (forged / dataset.MANIFEST).write_text(json.dumps(m))
    with pytest.raises(dataset.LeakError):
        dataset.check_no_leak(forged)


def test_via_teacher_data_records_the_listed_via_points(tmp_path):
    """`generate --teacher via`: the manifest names the teacher, and the complex rows' detours are the
    via points of the Ways line that the slots-facts prompt of the same record shows."""
    from asciivla.acting import prompts

    man = _gen(tmp_path / "via", mix="complex=3", teacher="via")
    assert man["config"]["teacher"] == "via"
    recs = list(dataset.read_records(tmp_path / "via"))
    listed = 0
    for r in recs:
        vias = {v for *_, way, v in prompts.route_entries(r["ascii"]) if way == "via"}
        action = dsl.parse(r["action"])
        listed += isinstance(action, dsl.Move) and (action.x, action.y) in vias
    assert len(recs) >= 15 and listed >= 5, (len(recs), listed)
    with pytest.raises(ValueError, match="astar, ways, via"):
        generate.GenerateConfig(out=tmp_path / "x", teacher="bogus")
