"""`eval --ray` and `dagger-collect --ray`: the files of a serial run of the same seeds, byte for byte
(but the wall-clock fields), whatever order the Ray tasks finish in; one-line errors without Ray."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from asciivla.apps import dagger
from asciivla.cli import main
from asciivla.data import dataset as data_mod
from asciivla.data import ray_tasks

MIX = "simple=2,complex=2,blocked=2,narrow=2,undefined=2"  # 2 episodes per regime


@pytest.fixture(scope="module")
def ray_cluster():
    """A small Ray of the test's own (2 CPUs, apart from any `ray start` on the machine) that the
    commands' `--ray local` uses; shut down after the module."""
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture
def finish_backwards(monkeypatch):
    """`ray_tasks.run` with its results handed over in reverse job order, as if the last shard finished
    first: a merge that kept completion order would write the episodes out of seed order. Records the
    number of jobs of each call, so a test also sees that Ray ran."""
    real = ray_tasks.run
    calls: list[int] = []

    def backwards(fn, jobs, address, **kw):
        calls.append(len(jobs))
        return iter(sorted(real(fn, jobs, address, **kw), key=lambda r: -r[0]))

    monkeypatch.setattr(ray_tasks, "run", backwards)
    return calls


def _without_wall_clock(path) -> list[str]:
    """metrics.json less what the clock says: the run's wall time and its decisions' p50/p99."""
    lines = path.read_text().splitlines()
    assert sum('"wall_s"' in ln for ln in lines) == 1
    assert sum('"decision_s.' in ln for ln in lines) == 2
    return [ln for ln in lines if '"wall_s"' not in ln and '"decision_s.' not in ln]


def test_eval_on_ray_writes_the_serial_files(ray_cluster, finish_backwards, tmp_path):
    args = ["eval", "--policy", "teacher", "--episodes-per-regime", "2", "--split", "val", "--batch-size", "4"]
    assert main([*args, "--out", str(tmp_path / "serial")]) == 0
    assert main([*args, "--out", str(tmp_path / "ray"), "--ray", "local", "--shard-episodes", "3"]) == 0
    assert finish_backwards == [4]  # 10 episodes in shards of 3, 3, 3 and 1
    serial, ray = tmp_path / "serial", tmp_path / "ray"
    assert (ray / "episodes.jsonl").read_bytes() == (serial / "episodes.jsonl").read_bytes()
    assert _without_wall_clock(ray / "metrics.json") == _without_wall_clock(serial / "metrics.json")
    assert (ray / "metrics.md").read_bytes() == (serial / "metrics.md").read_bytes()
    episodes = [json.loads(ln) for ln in (ray / "episodes.jsonl").read_text().splitlines()]
    assert len({e["seed"] for e in episodes}) == 2 and len(episodes) == 10  # the same 2 val seeds per regime
    assert [e["regime"] for e in episodes[::2]] == ["simple", "complex", "blocked", "narrow", "undefined"]


def _snapshot(d) -> dict:
    """Every shard's bytes and the manifest without the judging's seconds (the one timing field)."""
    snap = {p.name: p.read_bytes() for p in sorted((d / data_mod.DATA_DIR).glob("*.parquet"))}
    manifest = json.loads((d / data_mod.MANIFEST).read_text())
    assert manifest["config"]["consequences"].pop("judge_ms_per_state") >= 0
    snap["manifest"] = manifest
    return snap


def test_dagger_collect_on_ray_writes_the_serial_rows(ray_cluster, finish_backwards, tmp_path):
    """A seeded random learner: each shard's policy starts its stream afresh, on Ray as in series."""
    args = ["dagger-collect", "--policy", "random:3", "--mix", MIX, "--stage", "2", "--shard-episodes", "3"]
    assert main([*args, "--out", str(tmp_path / "serial")]) == 0
    assert main([*args, "--out", str(tmp_path / "ray"), "--ray", "local"]) == 0
    assert finish_backwards == [4]
    serial = _snapshot(tmp_path / "serial")
    assert _snapshot(tmp_path / "ray") == serial
    assert len(serial) == 5 and serial["manifest"]["totals"]["episodes"] == 10


def test_dagger_collect_on_ray_resumes_a_killed_serial_run(ray_cluster, monkeypatch, cut_collect, tmp_path):
    """Shards a killed run finished are kept; Ray rolls out only the rest, and the rows are an unbroken run's."""
    whole = dagger.collect("random:3", tmp_path / "whole", MIX, 2, shard_episodes=3)
    cut_collect(tmp_path / "cut", MIX, 2, 3)
    jobs = []
    real_run = ray_tasks.run
    monkeypatch.setattr(ray_tasks, "run",
                        lambda fn, j, address, **kw: jobs.append(len(j)) or real_run(fn, j, address, **kw))
    again = dagger.collect("random:3", tmp_path / "cut", MIX, 2, shard_episodes=3, ray="local")
    assert jobs == [3]  # shards 2-4 of 4; shard 1 was kept
    assert _snapshot(tmp_path / "cut") == _snapshot(tmp_path / "whole")
    assert again["totals"] == whole["totals"]


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "asciivla.cli", *args], capture_output=True, text=True, timeout=120,
                          **kw)


def test_an_address_where_no_cluster_answers_is_one_line(tmp_path):
    pytest.importorskip("ray")
    t0 = time.perf_counter()
    r = _cli("eval", "--policy", "teacher", "--episodes-per-regime", "1", "--out", str(tmp_path / "e"),
             "--ray", "127.0.0.1:9")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    assert r.stderr.startswith("asciivla eval: --ray 127.0.0.1:9: no Ray cluster answers there")
    assert time.perf_counter() - t0 < 60  # not Ray's own minutes of retries


def test_ray_not_installed_is_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as it does where Ray is not installed
    args = ["--policy", "random", "--mix", "simple=1", "--stage", "2", "--out", str(tmp_path / "d"), "--ray", "local"]
    assert main(["dagger-collect", *args]) == 2
    err = capsys.readouterr().err
    assert err == ("asciivla dagger-collect: --ray local: needs the optional package 'ray' "
                   "(pip install 'asciivla[ray]')\n")
    assert not data_mod.complete(tmp_path / "d")


def test_eval_refuses_ray_for_the_random_policy(capsys, tmp_path):
    """Its one random stream runs through the whole serial batch: shards could not match it."""
    assert main(["eval", "--policy", "random", "--episodes-per-regime", "1", "--out", str(tmp_path / "e"),
                 "--ray", "local"]) == 2
    assert "--ray with --policy random" in capsys.readouterr().err
    assert not (tmp_path / "e").exists()


def test_the_dagger_loop_collects_and_evaluates_on_ray_as_in_series(ray_cluster, finish_backwards, tmp_path):
    """`asciivla dagger --ray`: a stage's rollouts and its evaluation run as Ray tasks (an hf: learner
    loaded in the workers) and give what the serial loop gives: the same relabelled rows and the same
    episodes (outcomes and steps; the raw text of an untrained model is not compared across processes)."""
    from pathlib import Path

    from asciivla.apps.dagger import DaggerConfig

    learner = Path("tiny-qwen3")  # `hf:tiny-qwen3`: the loop formats its adapter as an hf: spec
    runs = {}
    for name, ray in (("serial", None), ("ray", "local")):
        cfg = DaggerConfig(out=tmp_path / name, model="tiny-qwen3", mix=MIX, eval_episodes=1, rollout_batch=4,
                           rgb=False, ray=ray)
        stage = tmp_path / name / "stage01"
        stage.mkdir(parents=True)
        dagger._dagger_data(cfg, 1, learner)
        dagger._evaluate(cfg, learner, stage)
        rows = sorted((r["episode_id"], r["step"], r["action"]) for r in data_mod.read_records(stage / "dagger_data"))
        evals = {s: [(e["regime"], e["seed"], e["outcome"], e["n_steps"])
                     for e in map(json.loads, (stage / f"eval_{s}" / "episodes.jsonl").read_text().splitlines())]
                 for s in ("train", "val")}
        runs[name] = rows, evals
    assert finish_backwards == [1, 1, 1]  # the collection's one shard, then one shard per evaluated split
    assert runs["ray"] == runs["serial"]
    rows, evals = runs["serial"]
    assert len({r[0] for r in rows}) == 10 and [len(v) for v in evals.values()] == [5, 5]
