"""Instruction language as data (core.wording), the prompt with nothing from the instruction
("slots-facts"), and the prompt-rule policy that reads the same prompt (acting.rule)."""

from __future__ import annotations

import dataclasses
import re

import pytest

from asciivla.acting import prompts
from asciivla.acting.policy import teacher_policy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.acting.rule import RulePolicy, decide
from asciivla.core import wording
from asciivla.core.scene import REGIMES
from asciivla.core.scenes import generate_scene
from asciivla.core.splits import split_seed
from asciivla.core.wording import family_words, reword, template_clauses, word_plan


def _scenes(n: int, start: int = 9_100):
    return [generate_scene(split_seed("val", start + i), REGIMES[i % 5]) for i in range(n)]


def test_wording_is_a_pure_function_of_plan_seed_and_family():
    for scene in _scenes(20):
        for w in ("train", "held-out"):
            a = word_plan(scene.plan, scene.seed, w, scene.instruction)
            assert a == word_plan(scene.plan, scene.seed, w, scene.instruction)
        assert word_plan(scene.plan, scene.seed, "templates", scene.instruction) == scene.instruction
    held = {word_plan(s.plan, s.seed, "held-out") for s in _scenes(40)}
    assert len(held) >= 38  # varied, not one sentence


def test_held_out_families_share_no_content_word_with_training_language():
    """A held-out verb, noun, colour phrase, connector or filler never appears in a training family or a
    template, so held-out wording is language the model has not read."""
    held = family_words("held-out")
    leak = held & (family_words("train") | family_words("templates"))
    assert not leak, sorted(leak)
    assert len(held) >= 40 and len(family_words("train")) >= 40


def test_generated_training_instructions_hold_no_held_out_word():
    """What enters training data, made-up words included, spells no held-out word, and some of it is
    made up (a pseudo-word outside every family and template)."""
    held = family_words("held-out")
    known = family_words("train") | family_words("templates") | wording.FUNCTION_WORDS | set(wording.COLOUR_WORDS)
    made_up = 0
    for scene in _scenes(600, start=20_000):
        words = set(re.findall(r"[a-z']+", word_plan(scene.plan, scene.seed, "train", scene.instruction).lower()))
        assert not words & held, (words & held, scene.seed)
        made_up += bool(words - known)
    assert 60 <= made_up <= 300, made_up


def test_every_wording_names_the_plans_colours_in_every_clause():
    """The words change, the task does not: each clause's colours are in the instruction, and the
    held-out wordings are not readable by the template grammar (or the score on them would measure it)."""
    readable = 0
    for scene in _scenes(60):
        for w in ("train", "held-out"):
            text = word_plan(scene.plan, scene.seed, w, scene.instruction).lower()
            for g in scene.plan:
                assert g.target in text and (g.obj is None or g.obj in text), (text, scene.plan)
        if len(scene.plan) > 1:  # one clause naming its colours object first reads under any verb
            readable += template_clauses(word_plan(scene.plan, scene.seed, "held-out")) == tuple(
                (g.kind, g.obj, g.target) for g in scene.plan)
    assert readable == 0, readable


def test_train_wording_keeps_the_templates_a_share_of_the_time():
    scenes = _scenes(200)
    same = sum(word_plan(s.plan, s.seed, "train", s.instruction) == s.instruction for s in scenes)
    assert 0.15 * len(scenes) <= same <= 0.45 * len(scenes), same


def test_a_variant_is_another_training_wording_of_the_same_plan():
    """`variant` (the training data's re-wording) draws again from the training families: variant 0 is
    the seed's own wording, others mostly differ from it and keep the templates' share; held-out
    wordings have only their one draw, so no variant of one can enter training data."""
    scenes = _scenes(200)
    own = [word_plan(s.plan, s.seed, "train", s.instruction) for s in scenes]
    assert own == [word_plan(s.plan, s.seed, "train", s.instruction, variant=0) for s in scenes]
    for v in (1, 2):
        again = [word_plan(s.plan, s.seed, "train", s.instruction, variant=v) for s in scenes]
        assert again == [word_plan(s.plan, s.seed, "train", s.instruction, variant=v) for s in scenes]
        assert sum(a != o for a, o in zip(again, own)) >= 0.5 * len(scenes)
        assert 0.15 * len(scenes) <= sum(a == s.instruction for a, s in zip(again, scenes)) <= 0.45 * len(scenes)
    with pytest.raises(ValueError, match="held-out"):
        word_plan(scenes[0].plan, scenes[0].seed, "held-out", variant=1)


def test_unknown_wording_is_refused():
    with pytest.raises(ValueError, match="wording must be one of"):
        word_plan(_scenes(1)[0].plan, 1, "poetry")


def _teacher_prompts(regime: str, seed: int, w: str) -> list[str]:
    log = run_episodes(teacher_policy("via"), [EpisodeSpec(regime, seed, w)], batch_size=1)[0]
    return [prompts.user_message(ob.instruction, ob.ascii, "actions", ob.actions, ob.frames, "slots-facts")
            for ob in log.observations()]


@pytest.mark.parametrize("regime", REGIMES)
def test_slots_facts_prompt_differs_between_wordings_only_in_the_instruction_line(regime, monkeypatch):
    """Nothing in the default profile's prompt is computed from the instruction's words: two wordings of
    the same plan and scene give prompts that differ only in the Instruction line, at every step of a
    teacher episode. The same check fails for a profile with one part more that parses the instruction
    (the retired "slots-goal" had one, its Next line)."""
    for k in range(3):
        seed = split_seed("val", 9_300 + k)
        base, other = _teacher_prompts(regime, seed, "templates"), _teacher_prompts(regime, seed, "held-out")
        assert len(base) == len(other) >= 1
        for a, b in zip(base, other):
            la, lb = a.split("\n"), b.split("\n")
            assert la[0].startswith("Instruction: ") and la[0] != lb[0]
            assert la[1:] == lb[1:], (la, lb)
    scene = next(s for s in (generate_scene(split_seed("val", 9_300 + i), "simple") for i in range(50))
                 if len(s.plan) > 1)
    from asciivla.core.render import encode_scene
    from asciivla.core.sim import initial_state

    raster = encode_scene(scene, initial_state(scene))
    parsed = prompts.Part("clauses", ("instruction verbatim",), lambda st: [f"Next: {template_clauses(st.instruction)}"])
    facts = prompts.PROFILE_SPECS["slots-facts"]
    monkeypatch.setitem(prompts.PARTS, "clauses", parsed)
    monkeypatch.setitem(prompts.PROFILE_SPECS, "leaky", dataclasses.replace(facts, name="leaky", parts=facts.parts + ("clauses",)))
    leaky = [prompts.user_message(reword(scene, w).instruction, raster, profile="leaky").split("\n")[1:]
             for w in ("templates", "held-out")]
    assert leaky[0] != leaky[1]  # a line parsed from the words: the test can tell


def test_events_line_reports_visits_and_placements_in_order():
    """Along a complex teacher episode the Events line grows by what the rasters show: a visit when an
    empty gripper stops on a target, a placement at each DROP on a target, and Holding says what is held."""
    for i in range(10):
        scene = generate_scene(split_seed("val", 9_400 + i), "simple")
        log = run_episodes(teacher_policy("via"), [EpisodeSpec("simple", scene.seed)], batch_size=1)[0]
        assert log.success
        final = prompts.episode_events(log.steps[-1].raster, tuple(s.action for s in log.steps[:-1]),
                                       tuple(s.raster for s in log.steps[:-1]))
        events, _ = final
        want = [("at", g.target) if g.kind == "visit" else ("put", g.obj, g.target) for g in scene.plan]
        # the last clause's event is the last action's, which the final prompt does not see yet
        assert list(events)[:len(want) - 1] == want[:-1], (scene.instruction, events)


def test_rule_policy_follows_templates_and_gives_up_on_other_words():
    """The prompt-rule script solves templated episodes and, reading only the template grammar, declares
    UNREACHABLE(UNDEFINED) when a clause is not said the templates' way."""
    specs = [EpisodeSpec(r, split_seed("val", 9_500 + i)) for r in REGIMES for i in range(3)]
    logs = run_episodes(RulePolicy(), specs, batch_size=15)
    assert sum(log.success for log in logs) >= 14, [(l.scene.regime, l.success) for l in logs]
    msg = prompts.user_message("Dance around.", logs[0].steps[0].raster, profile="slots-facts")
    assert decide(msg) == "UNREACHABLE(UNDEFINED)"
    two = "Swing by the pad that is red; later, hover above the blue-tinted destination."
    assert template_clauses(two) == (("place", "red", "blue"),)  # two visits misread as one placement


def test_eval_scores_a_wording_and_says_which(tmp_path, capsys):
    import json

    from asciivla.evaluation.evaluate import cli_main

    out = tmp_path / "ev"
    assert cli_main(["--policy", "rule", "--episodes-per-regime", "2", "--split", "val", "--wording", "held-out",
                     "--no-shield", "--no-guard", "--regimes", "simple", "undefined", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["wording"] == "held-out" and m["policy"] == "rule" and m["counts.episodes"] == 4, m
    assert "wording held-out" in capsys.readouterr().out


def test_generate_refuses_held_out_wording(tmp_path):
    from asciivla.data.generate import GenerateConfig, generate

    with pytest.raises(ValueError, match="held-out families are for val and test only"):
        generate(GenerateConfig(out=tmp_path / "d", mix="simple=1", wording="held-out"))


def test_wordings_are_listed():
    assert wording.WORDINGS == ("templates", "train", "held-out")
