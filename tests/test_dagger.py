"""DAgger: on-policy relabeling, the cpu-smoke preset end to end, and resume after a kill."""

import json
import os
import signal
import subprocess
import sys
import time

import cv2
import pytest

from asciivla.acting.policy import RandomPolicy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.apps import dagger
from asciivla.apps.dagger import DaggerConfig, apply_preset, build_mixture
from asciivla.core import render, sim
from asciivla.core.scene import REGIMES
from asciivla.core.scenes import generate_scene
from asciivla.core.splits import episode_seed, split_of
from asciivla.core.teacher import Teacher
from asciivla.data import dataset as data_mod
from asciivla.data import generate
from asciivla.evaluation import replay


def _rows(d):
    return list(data_mod.read_records(d))


def test_relabeling_is_on_policy(tmp_path):
    """Every stored state is one the learner visited, labelled with the teacher's action for it."""
    specs = [EpisodeSpec(r, episode_seed("train", 1, i)) for r in ("simple", "complex", "blocked") for i in range(3)]
    learner = RandomPolicy(7)
    logs = run_episodes(learner, specs, label_with_teacher=True, want_rgb=False)
    data_mod.write_dataset(tmp_path / "d", logs, split="train", stage=1, rgb=False, source="policy:random")
    rows = _rows(tmp_path / "d")
    assert len(rows) == sum(len(l.steps) for l in logs) and rows
    by_ep = {}
    for r in rows:
        by_ep.setdefault(r["seed"] * 10 + ["simple", "complex", "blocked"].index(r["regime"]), []).append(r)
    differs = 0
    for eps in by_ep.values():
        eps.sort(key=lambda r: r["step"])
        scene = generate_scene(eps[0]["seed"], eps[0]["regime"])
        st = sim.initial_state(scene)
        teacher = Teacher(scene)
        for r in eps:
            # the stored observation is the state reached by the LEARNER's own actions
            assert r["ascii"] == render.encode_scene(scene, st)
            assert r["completion"][0]["content"] == teacher.act(st) == r["action"]
            assert r["label_source"] == "teacher_relabel"
            differs += r["policy_action"] != r["action"]
            st, _ = sim.step(scene, st, r["policy_action"])
        assert st.done
    assert differs > 0  # the learner did not simply follow the teacher


def test_collect_resumes_after_a_kill_without_duplicates_or_loss(tmp_path, monkeypatch, cut_collect):
    """`asciivla dagger-collect`: shards already written are kept, the rest rolled out, and the
    result holds the same rows as an uninterrupted run, each labelled by the teacher."""
    mix = "simple=3,blocked=2"
    whole = dagger.collect("random:3", tmp_path / "whole", mix, 2, shard_episodes=2)
    assert whole["totals"]["episodes"] == 5 and whole["config"]["dagger_stage"] == 2
    cut_collect(tmp_path / "cut", mix, 2, 2)
    assert not data_mod.complete(tmp_path / "cut") and data_mod.complete(tmp_path / "cut" / "parts" / "00000")
    real, calls = dagger.run_episodes, []
    monkeypatch.setattr(dagger, "run_episodes", lambda *a, **k: calls.append(1) or real(*a, **k))
    again = dagger.collect("random:3", tmp_path / "cut", mix, 2, shard_episodes=2)
    assert len(calls) == 2  # shards 2 and 3 of 3; shard 1 was kept
    a, b = _rows(tmp_path / "whole"), _rows(tmp_path / "cut")
    key = [(r["episode_id"], r["step"]) for r in b]
    assert [(r["episode_id"], r["step"]) for r in a] == key and len(set(key)) == len(b)
    assert [r["action"] for r in a] == [r["action"] for r in b]
    assert all(r["label_source"] == "teacher_relabel" and split_of(r["seed"]) == "train" for r in b)
    assert {r["seed"] for r in b} == {episode_seed("train", 2, i) for i in range(3)}
    assert again["totals"] == whole["totals"] and not (tmp_path / "cut" / "parts").exists()


def test_mixture_fraction(tmp_path):
    teacher = tmp_path / "t"
    generate.generate(generate.GenerateConfig(out=teacher, mix="simple=6,complex=2", rgb=False, workers=1, progress=False))
    logs = run_episodes(RandomPolicy(1), [EpisodeSpec("simple", episode_seed("train", 1, i)) for i in range(4)],
                        label_with_teacher=True)
    data_mod.write_dataset(tmp_path / "d1", logs, stage=1, rgb=False)
    man = build_mixture(tmp_path / "mix", teacher, [tmp_path / "d1"], 0.25, seed=0)
    mx = man["config"]["mixture"]
    t_rows = _rows(teacher)
    n_t = len(t_rows)
    want = round(mx["dagger_rows"] * 3)
    longest = max(sum(r["episode_id"] == e for r in t_rows) for e in {r["episode_id"] for r in t_rows})
    # whole episodes are drawn until the sample reaches the wanted rows: at most one episode past it
    assert min(want, n_t) <= mx["teacher_rows"] < min(want, n_t) + longest
    assert len(_rows(tmp_path / "mix")) == mx["teacher_rows"] + mx["dagger_rows"]
    again = build_mixture(tmp_path / "mix2", teacher, [tmp_path / "d1"], 0.25, seed=0)
    assert again["shards"][0]["sha256"] == man["shards"][0]["sha256"]  # deterministic


def test_mixture_keeps_whole_teacher_episodes_for_the_fast_engine(tmp_path):
    """The fast engine rebuilds each row's history from its episode's earlier steps, so the teacher
    sample of a mixture holds every step of each episode it draws (a row sample broke stage 1 of
    `asciivla dagger --engine fast`)."""
    from asciivla.training.fast import read_rows

    teacher = tmp_path / "t"
    generate.generate(generate.GenerateConfig(out=teacher, mix="simple=8,complex=4", rgb=False, workers=1, progress=False))
    logs = run_episodes(RandomPolicy(2), [EpisodeSpec("simple", episode_seed("train", 1, i)) for i in range(3)],
                        label_with_teacher=True)
    data_mod.write_dataset(tmp_path / "d1", logs, stage=1, rgb=False)
    build_mixture(tmp_path / "mix", teacher, [tmp_path / "d1"], 0.5, seed=3)
    full: dict = {}
    for r in _rows(teacher):
        full.setdefault(r["episode_id"], set()).add(int(r["step"]))
    got: dict = {}
    for r in _rows(tmp_path / "mix"):
        if r["label_source"] != "teacher_relabel":
            got.setdefault(r["episode_id"], set()).add(int(r["step"]))
    assert got and len(got) < len(full)  # a sample, not the whole teacher set
    assert all(got[e] == full[e] for e in got)
    assert len(read_rows([tmp_path / "mix"])) == len(_rows(tmp_path / "mix"))


def test_presets_fill_only_unset_fields():
    cfg = apply_preset(DaggerConfig(preset="cpu-smoke", stages=3), {"stages"})
    assert cfg.stages == 3 and cfg.model == "tiny-qwen3" and cfg.eval_episodes == 2
    with pytest.raises(ValueError):
        DaggerConfig(dagger_fraction=1.5)


def _cmd(out):
    return [sys.executable, "-m", "asciivla.cli", "dagger", "--preset", "cpu-smoke", "--out", str(out)]


@pytest.mark.slow
def test_cpu_smoke_end_to_end_and_resume_after_kill(tmp_path):
    out = tmp_path / "run"
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    proc = subprocess.Popen(_cmd(out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    # kill it once stage 0 is finished, while stage 1 runs
    deadline = time.time() + 400
    while time.time() < deadline and not (out / "stage00" / "done.json").exists() and proc.poll() is None:
        time.sleep(0.5)
    assert (out / "stage00" / "done.json").exists(), "stage 0 did not finish"
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    stamp = (out / "stage00" / "done.json").stat().st_mtime
    r = subprocess.run(_cmd(out), capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "stage 0: done earlier" in r.stdout
    assert (out / "stage00" / "done.json").stat().st_mtime == stamp  # stage 0 was not redone
    text = (out / "stages.json").read_text()
    stages = json.loads(text, parse_constant=lambda c: pytest.fail(f"stages.json holds {c}, not JSON"))
    assert [s["stage"] for s in stages] == [0, 1]
    trained = {(r["regime"], r["seed"]) for r in _rows(out / "stage00" / "data")}
    for s in stages:
        for split in ("train", "val"):
            recs = replay.read_jsonl(out / f"stage{s['stage']:02d}" / f"eval_{split}" / "episodes.jsonl")
            assert [r["regime"] for r in recs] == [g for g in REGIMES for _ in range(2)]
            if split == "train":  # scenes the stage-0 data was made from; val: held-out seeds
                assert {(r["regime"], r["seed"]) for r in recs} <= trained
            else:
                assert all(split_of(r["seed"]) == "val" for r in recs)
            # the stage's numbers are those of its recorded episodes, and each record re-simulates
            m, steps = s[split], [st for r in recs for st in r["steps"]]
            per = [100.0 * sum(r["success"] for r in recs if r["regime"] == g) / 2 for g in REGIMES]
            assert m["counts.episodes"] == 10 and m["macro_success"] == pytest.approx(sum(per) / len(per))
            assert m["counts.steps"] == len(steps) == sum(r["n_steps"] for r in recs)
            assert m["invalid_action_rate"] == pytest.approx(
                100.0 * sum(st["action"] is None and st["event"] != "stopped" for st in steps) / len(steps))
            assert all(replay.resimulate(r, with_teacher=False).outcome == r["outcome"] for r in recs)
    # the stages' data counts are those of the datasets they trained on
    assert {k: stages[0]["data"][k] for k in ("teacher_rows", "dagger_rows", "dagger_fraction")} == {
        "teacher_rows": len(_rows(out / "stage00" / "data")), "dagger_rows": 0, "dagger_fraction": 0.0}
    mix, n_dag = _rows(out / "stage01" / "mix"), len(_rows(out / "stage01" / "dagger_data"))
    assert n_dag > 0 and sum(r["label_source"] == "teacher_relabel" for r in mix) == n_dag
    assert (stages[1]["data"]["dagger_rows"], stages[1]["data"]["teacher_rows"]) == (n_dag, len(mix) - n_dag)
    assert stages[1]["data"]["dagger_fraction"] == n_dag / len(mix)
    assert cv2.imread(str(out / "stages.png")).shape == (540, 1440, 3)  # 16 x 6 in at 90 dpi



def test_stages_train_with_the_chosen_engine_and_profile(tmp_path, monkeypatch):
    """--engine/--profile/--init-adapter reach every stage's TrainConfig (stage 0 continues the init adapter)."""
    from asciivla.apps import dagger
    from asciivla.training import trainer

    seen = []
    monkeypatch.setattr(trainer, "train", lambda tc: seen.append(tc) or tc)
    cfg = DaggerConfig(out=tmp_path, model="tiny-qwen3", engine="fast", profile="slots-facts", init_adapter=tmp_path / "a")
    dagger._train(cfg, tmp_path / "d0", tmp_path / "s0", None)
    dagger._train(cfg, tmp_path / "d1", tmp_path / "s1", tmp_path / "s0")
    assert [(t.engine, t.profile) for t in seen] == [("fast", "slots-facts")] * 2
    assert [t.init_adapter for t in seen] == [tmp_path / "a", tmp_path / "s0"]


def test_resume_reads_a_stage_whose_rates_were_undefined(tmp_path, capsys):
    """done.json stores an undefined rate (no episode of a regime) as null; resuming prints it as n/a."""
    from asciivla.apps import dagger
    from asciivla.evaluation.evaluate import json_metrics

    cfg = DaggerConfig(out=tmp_path, model="tiny-qwen3", stages=0)
    m = {"counts.episodes": 4, "macro_success": 50.0, "per_regime.simple.success": 50.0,
         "per_regime.blocked.success": float("nan"), "reachable.success": 50.0, "unreachable.detect": float("nan")}
    (tmp_path / "stage00").mkdir()
    (tmp_path / "stage00" / "done.json").write_text(json.dumps(
        {"stage": 0, "train": json_metrics(m), "val": json_metrics(m), "data": {}, "train_steps": 1,
         "final_loss": 1.0, "seconds": 1.0}, allow_nan=False))
    stages = dagger.run(cfg)
    assert "stage 0: done earlier (val macro success 50.0%)" in capsys.readouterr().out
    assert stages[0]["val"]["per_regime.blocked.success"] != stages[0]["val"]["per_regime.blocked.success"]  # NaN
    row = next(line for line in (tmp_path / "stages.md").read_text().splitlines() if line.startswith("| 0 | val |"))
    assert row.split(" | ")[2:4] == ["50.0", "50.0"] and "n/a" in row
    json.loads((tmp_path / "stages.json").read_text(), parse_constant=lambda c: pytest.fail(f"stages.json holds {c}"))
