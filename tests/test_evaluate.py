import json
import math

import pytest

from asciivla.acting.policy import RandomPolicy, TeacherPolicy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.evaluation import evaluate as ev


class Scripted:
    """A policy that replays fixed outputs per episode, to pin the metric definitions."""

    name = "scripted"

    def __init__(self, by_instruction):
        self.by = by_instruction

    def act(self, batch):
        return [self.by[o.instruction][len(o.actions)] for o in batch]


def test_teacher_scores_perfectly():
    specs = ev.episode_specs("test", 6)
    eps = run_episodes(TeacherPolicy(), specs, batch_size=7)
    m = ev.compute_metrics(eps)
    assert m["reachable.success"] == 100.0 and m["reachable.collision"] == 0.0
    assert m["unreachable.detect"] == 100.0 and m["unreachable.subtype_acc"] == 100.0
    assert m["reachable.fp_unreachable"] == 0.0 and m["macro_success"] == 100.0
    assert m["invalid_action_rate"] == 0.0 and m["counts.episodes"] == 30
    assert [e.spec for e in eps] == specs  # results come back in spec order


def test_metric_definitions_on_scripted_outcomes():
    from asciivla.core.scenes import generate_scene
    from asciivla.core.splits import split_seed

    sp = [EpisodeSpec("simple", split_seed("test", i)) for i in range(2)] + [
        EpisodeSpec("blocked", split_seed("test", 10 + i)) for i in range(3)]
    scripts = {}
    outs = [["UNREACHABLE(BLOCKED)"], ["garbage"], ["UNREACHABLE(NARROW)"], ["UNREACHABLE(BLOCKED)"], ["GRIP(DROP)"] * 30]
    for s, o in zip(sp, outs):
        scripts[generate_scene(s.seed, s.regime).instruction] = o
    assert len(scripts) == 5, "two of these seeds share an instruction: the script keys collide, pick others"
    m = ev.compute_metrics(run_episodes(Scripted(scripts), sp))
    assert m["reachable.success"] == 0.0
    assert m["reachable.fp_unreachable"] == 50.0  # one of two reachable episodes declared
    assert m["unreachable.detect"] == pytest.approx(200 / 3)  # two declared, one timed out
    assert m["unreachable.subtype_acc"] == 50.0  # of the detected: NARROW wrong, BLOCKED right
    assert m["per_regime.blocked.success"] == pytest.approx(100 / 3)
    assert m["invalid_action_rate"] == pytest.approx(100 * 1 / (1 + 1 + 1 + 1 + 30))
    assert math.isclose(m["macro_success"], (0.0 + 100 / 3) / 2)


def test_random_policy_is_bad_and_never_crashes():
    eps = run_episodes(RandomPolicy(0), ev.episode_specs("test", 10), batch_size=16)
    m = ev.compute_metrics(eps)
    # seeded: these 50 test scenes give the same figures every run (0 of 20 reachable succeed)
    assert {k: m[k] for k in ("reachable.success", "reachable.collision", "reachable.fp_unreachable", "unreachable.detect",
                              "unreachable.subtype_acc", "per_regime.undefined.success", "macro_success",
                              "invalid_action_rate", "counts.episodes", "counts.steps")} == pytest.approx(
        {"reachable.success": 0.0, "reachable.collision": 40.0, "reachable.fp_unreachable": 60.0, "unreachable.detect": 100 / 3,
         "unreachable.subtype_acc": 40.0, "per_regime.undefined.success": 40.0, "macro_success": 8.0,
         "invalid_action_rate": 0.0, "counts.episodes": 50, "counts.steps": 160})


def test_write_results(tmp_path):
    eps = run_episodes(TeacherPolicy(), ev.episode_specs("val", 2))
    ev.write_results(tmp_path, eps, "teacher")
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["reachable.success"] == 100.0
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert len(lines) == 10 and json.loads(lines[0])["steps"][0]["raw"]
    # every step's lockstep pass is timed; the clock stays out of episodes.jsonl (reruns are byte-equal)
    assert 0 < m["decision_s.p50"] <= m["decision_s.p99"]
    assert all(s.decide_s is not None for e in eps for s in e.steps) and "decide_s" not in lines[0]
    md = (tmp_path / "metrics.md").read_text()
    assert "Reachable Success" in md and "paper: Qwen3-0.6B" in md
