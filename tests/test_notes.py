"""The note a model writes before its action ("Now: put blue on green target"): its grammar in the DSL,
its labels from the teacher's plan, and the decoders' handling of it (drafts, constrained decoding)."""

from __future__ import annotations

import pytest

from asciivla.acting import prompts
from asciivla.acting.policy import teacher_policy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.core import dsl, notes, sim
from asciivla.core.scene import Subgoal
from asciivla.core.scenes import generate_scene
from asciivla.inference import constrained, drafts


def test_an_action_after_a_note_parses_and_the_note_comes_off():
    assert dsl.parse("Now: put blue on green target\nMOVE(3,4)") == dsl.Move(3, 4)
    assert dsl.parse("Now: visit red target\n GRIP(PICK) ") == dsl.Grip("PICK")
    assert dsl.split_note("Now: visit red target\nMOVE(1,2)") == ("Now: visit red target", "MOVE(1,2)")
    assert dsl.split_note("MOVE(1,2)") == (None, "MOVE(1,2)")
    # the history shows the action only
    assert prompts.history_entry("Now: visit red target\nMOVE(1,2)") == "MOVE(1,2)"


@pytest.mark.parametrize("text", ["Now: put x on y\nMOVE(1,2)", "Now: visit red target", "Now: visit red target\n",
                                  "Now: visit red target\nMOVE(1,2)\nMOVE(1,2)", "Now:\nMOVE(1,2)",
                                  "MOVE(1,2)\nNow: visit red target"])
def test_a_bad_note_or_a_note_without_an_action_is_malformed(text):
    act, err = dsl.try_parse(text)
    assert act is None and err.startswith("MalformedAction")


def test_every_note_is_in_the_words_of_the_events_line():
    assert notes.clause_note(Subgoal("visit", "red")) == "Now: visit red target"
    assert notes.clause_note(Subgoal("place", "green", "blue")) == "Now: put blue on green target"
    assert len(set(dsl.NOTES)) == 12
    # "put blue on green target" is how the Events line says that placement happened
    assert notes.clause_note(Subgoal("place", "green", "blue")).endswith(prompts._event_text(("put", "blue", "green")))
    assert notes.clause_note(Subgoal("visit", "red")).endswith(prompts._event_text(("at", "red"))[3:])


def _teacher_logs(n=12):
    specs = [EpisodeSpec(r, s) for s in range(n) for r in ("simple", "complex")]
    return [log for log in run_episodes(teacher_policy("via"), specs, batch_size=24)]


def test_the_replayed_notes_follow_the_plan_as_the_simulator_sees_it_done():
    seen_multi = 0
    for log in _teacher_logs():
        scene = log.scene
        said = notes.episode_notes(scene, [st.action for st in log.steps])
        # each step's note is the clause the state before it has not done
        for st, ob, note in zip(log.steps, log.observations(), said):
            assert note == notes.clause_note(scene.plan[min(ob.state.progress, len(scene.plan) - 1)])
        assert log.success
        assert said[0] == notes.clause_note(scene.plan[0]) and said[-1] == notes.clause_note(scene.plan[-1])
        # the notes walk through the plan in order, each clause once
        order = [n for i, n in enumerate(said) if i == 0 or n != said[i - 1]]
        assert order == [notes.clause_note(g) for g in scene.plan]
        seen_multi += len(scene.plan) > 1
    assert seen_multi >= 4


def test_a_step_that_did_not_parse_keeps_the_state():
    scene = generate_scene(3, "simple")
    plan0 = notes.clause_note(scene.plan[0])
    assert notes.episode_notes(scene, ["bogus", None, "bogus"]) == [plan0] * 3
    assert notes.state_note(scene, sim.initial_state(scene)) == plan0


def test_drafts_and_the_constrained_grammar_know_the_note():
    assert drafts.forced_text("N") == "ow: "
    assert drafts.forced_text("Now: put red") == " on "
    assert drafts.forced_text("Now: visit gr") == "een target\n"
    assert drafts.forced_text("Now: visit green target\nGRIP(P") == "ICK)"
    assert drafts.forced_text("MO") == "VE("  # without a note as before
    assert constrained.is_prefix("Now: put re", notes=True)
    assert constrained.is_prefix("Now: put red on blue target\nMOVE(12,", notes=True)
    assert not constrained.is_prefix("MOVE(12,", notes=True)  # a noting model writes its note first
    assert not constrained.is_prefix("Now: put red on blue target\nMOVE(999", notes=True)
    assert constrained.is_complete("Now: visit red target\nGRIP(DROP)", notes=True)
    assert not constrained.is_complete("Now: visit red target\n", notes=True)
    assert not constrained.is_complete("GRIP(DROP)", notes=True) and constrained.is_complete("GRIP(DROP)")
    assert not constrained.is_prefix("Now: put", notes=False)


def test_the_eval_scores_a_noting_models_notes_against_the_plan():
    from asciivla.evaluation.evaluate import compute_metrics

    logs = _teacher_logs(4)
    assert "notes.match" not in compute_metrics(logs)  # no notes written: no note metrics
    for log in logs:
        truth = notes.episode_notes(log.scene, [st.action for st in log.steps])
        for st, note in zip(log.steps, truth):
            st.raw = f"{note}\n{st.raw}"
    m = compute_metrics(logs)
    n = sum(len(log.steps) for log in logs)
    assert m["notes.steps"] == n and m["notes.match"] == m["notes.first"] == m["notes.later"] == 100.0
    wrong = next(n for n in dsl.NOTES if n != notes.clause_note(logs[0].scene.plan[0]))
    logs[0].steps[0].raw = wrong + "\n" + logs[0].steps[0].raw.split("\n")[1]
    logs[1].steps[0].raw = logs[1].steps[0].raw.split("\n")[1]  # no note: no match
    m = compute_metrics(logs)
    assert m["notes.match"] == pytest.approx(100.0 * (n - 2) / n)
    assert m["notes.first"] == pytest.approx(100.0 * (len(logs) - 2) / len(logs)) and m["notes.later"] == 100.0
    later = next(i for i, log in enumerate(logs) if len(log.steps) > 1)  # a wrong note after the first step
    st = logs[later].steps[1]
    st.raw = next(x for x in dsl.NOTES if x != dsl.note_and_action(st.raw)[0]) + "\n" + st.raw.split("\n")[1]
    m = compute_metrics(logs)
    n_later = sum(len(log.steps) - 1 for log in logs)
    assert m["notes.later"] == pytest.approx(100.0 * (n_later - 1) / n_later)


def test_the_demo_shows_a_note_apart_from_the_action():
    import io

    from asciivla.apps.demo import print_steps

    log = _teacher_logs(1)[0]
    act = log.steps[0].raw
    log.steps[0].raw = f"Now: visit red target\n{act}"
    buf = io.StringIO()
    print_steps(log, buf)
    line = buf.getvalue().split("\n")[1]
    assert line.startswith(f"step  0  [visit red target] {act!r} -> {act}")
