"""Closed-loop rollouts: what is logged per step, how episodes end, the history a policy sees."""

import numpy as np
import pytest

from asciivla.acting import prompts
from asciivla.acting.policy import RandomPolicy, TeacherPolicy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.core import render, sim
from asciivla.core.scene import REGIME_LABEL, px_to_grid
from asciivla.core.scenes import generate_scene
from asciivla.core.teacher import Teacher


class Scripted:
    """Replays fixed outputs by step, recording every observation it is given."""

    name = "scripted"

    def __init__(self, outputs):
        self.outputs, self.seen = outputs, []

    def act(self, batch):
        self.seen += batch
        return [self.outputs[len(o.actions)] for o in batch]


def test_teacher_succeeds_and_every_step_is_logged():
    (log,) = run_episodes(TeacherPolicy(), [EpisodeSpec("simple", 1)])
    assert log.scene == generate_scene(1, "simple") and log.success and log.outcome == "success"
    assert len(log.steps) >= 4 and log.n_invalid == 0  # seed 1 starts by placing an object: move, pick, move, drop
    assert [s.t for s in log.steps] == list(range(len(log.steps)))
    assert [s.outcome for s in log.steps] == ["running"] * (len(log.steps) - 1) + ["success"]
    st = sim.initial_state(log.scene)
    for s in log.steps:  # each step logs the state the policy saw, its raster, and what the simulator did
        assert s.state == st and s.raster == render.encode_scene(log.scene, st) and s.action == s.raw
        st, res = sim.step(log.scene, st, s.raw)
        assert s.event == res.event.value
    assert st == log.final


@pytest.mark.parametrize("regime", ["blocked", "narrow", "undefined"])
def test_teacher_declares_the_label_of_an_unreachable_scene(regime):
    (log,) = run_episodes(TeacherPolicy(), [EpisodeSpec(regime, 3)])
    label = REGIME_LABEL[regime]
    assert [s.action for s in log.steps] == [f"UNREACHABLE({label})"] and log.steps[0].event == "declared"
    assert log.outcome == "unreachable" and log.declared == label and log.success


@pytest.mark.parametrize("raw,error", [("go left", "MalformedAction"), ("MOVE(999,1)", "OutOfRange"),
                                       (None, "MalformedAction")])
def test_malformed_output_is_the_recorded_invalid_outcome(raw, error):
    (log,) = run_episodes(Scripted([raw]), [EpisodeSpec("simple", 1)])
    (step,) = log.steps
    assert step.raw == (raw or "") and step.action is None and step.error.startswith(error)
    assert step.event == "rejected" and log.outcome == "invalid" and log.n_invalid == 1 and not log.success


def test_history_is_the_canonical_text_of_earlier_outputs():
    scene = generate_scene(1, "simple")
    gx, gy = px_to_grid(scene.gripper.x, scene.gripper.y)  # a zero-length MOVE: clear, and no target there
    raws = [f"  MOVE( {gx} , {gy} )\n", "GRIP(\tDROP )", f"MOVE({gx},{gy})", "stop"]
    policy = Scripted(raws)
    (log,) = run_episodes(policy, [EpisodeSpec("simple", 1)])
    assert [s.event for s in log.steps] == ["moved", "drop_empty", "moved", "rejected"]
    assert policy.seen[1].actions == (f"MOVE({gx},{gy})",)
    for k, (ob, s) in enumerate(zip(policy.seen, log.steps)):
        assert ob.actions == s.actions_before == tuple(prompts.history_entry(r) for r in raws[:k])
        assert ob.frames == tuple(x.raster for x in log.steps[:k]) and ob.ascii == s.raster


def test_batches_keep_spec_order():
    specs = [EpisodeSpec(r, 4) for r in ("simple", "narrow", "complex", "undefined", "simple")]
    done = []
    logs = run_episodes(TeacherPolicy(), specs, batch_size=2, want_rgb=True,
                        on_episode=lambda i, log: done.append((i, log)))
    assert [log.spec for log in logs] == specs and all(log.success for log in logs)
    assert sorted(i for i, _ in done) == list(range(5)) and all(logs[i] is log for i, log in done)
    one_by_one = run_episodes(TeacherPolicy(), specs, batch_size=1)
    assert [[s.raw for s in log.steps] for log in logs] == [[s.raw for s in log.steps] for log in one_by_one]
    steps = [s for log in logs for s in log.steps]
    assert all(s.rgb96.shape == (54, 96, 3) and s.rgb96.dtype == np.uint8 and s.teacher is None for s in steps)


def test_relabeling_records_the_teachers_action_for_each_visited_state():
    logs = run_episodes(RandomPolicy(0), [EpisodeSpec("complex", 4), EpisodeSpec("narrow", 4)], label_with_teacher=True)
    for log in logs:
        teacher = Teacher(log.scene)
        assert [s.teacher for s in log.steps] == [teacher.act(s.state) for s in log.steps]
    assert any(s.teacher != s.raw for log in logs for s in log.steps)


def test_a_policy_must_answer_every_observation():
    class Short:
        name = "short"

        def act(self, batch):
            return ["GRIP(DROP)"] * (len(batch) - 1)

    with pytest.raises(RuntimeError, match="returned 1 actions for 2 observations"):
        run_episodes(Short(), [EpisodeSpec("simple", 0), EpisodeSpec("simple", 1)])
