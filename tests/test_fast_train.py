"""The fast CPU training engine, prompt profiles and the batched greedy decoder.

Each exactness claim of the fast path is checked against the plain computation it replaces: the
label-only loss without a padding mask against the Hugging Face full-logits loss, the unmasked
right-padded decoder against `generate` one prompt at a time, and a resumed run against an
uninterrupted one.
"""

from __future__ import annotations

import json
import math
import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
pytest.importorskip("torch")
pytest.importorskip("peft")

from test_train import cache, make_dataset  # noqa: E402,F401 - the shared fixtures and data builder

from asciivla.acting import prompts
from asciivla.core import render, sim  # noqa: E402
from asciivla.core.scenes import generate_scene  # noqa: E402


def test_profiles_share_one_builder():
    scene = generate_scene(1, "simple")
    raster = render.encode_scene(scene)
    paper = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",))
    facts = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile="slots-facts")
    assert paper[0] == {"role": "system", "content": prompts.SYSTEM_PROMPT} and len(paper) == 2
    assert paper[1]["content"].startswith(f"Instruction: {scene.instruction}\nPrevious actions: MOVE(1,2)\nImage:\n")
    assert len(facts) == 1 and prompts.slot_view(raster).split("\n")[1] in facts[0]["content"]
    assert "Previous actions: MOVE(1,2)" in facts[0]["content"]
    with pytest.raises(ValueError, match="profile"):
        prompts.messages(scene.instruction, raster, profile="bogus")


@pytest.fixture(scope="module")
def data(cache, tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("fd") / "data", seeds=(0, 1, 2, 3), regimes=("simple", "blocked", "undefined"))


def _cfg(data, out, **kw):
    from asciivla.training.trainer import TrainConfig

    base = dict(model="tiny-qwen3", data=data, out=out, engine="fast", profile="slots-facts", batch_size=4, lr=5e-3,
                progress=False, save_minutes=1e9, dtype="fp32", epochs=3)
    base.update(kw)
    return TrainConfig(**base)


def test_label_loss_matches_full_logits_loss(data):
    """Logits at label positions only and no padding mask give exactly the HF loss on a padded batch."""
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla.inference import loading
    from asciivla.training import fast as ft

    path = loading.resolve_model("tiny-qwen3")
    tok = AutoTokenizer.from_pretrained(path)
    model = AutoModelForCausalLM.from_pretrained(path, dtype=torch.float32).eval()
    ex = ft.encode_rows(tok, ft.read_rows([data])[:4], "actions", "slots-facts")
    assert len({len(i) for i, _ in ex}) > 1, "the batch must need padding for this test to mean anything"
    ids, mask, rows, pos, tgt = ft.collate(ex, tok.pad_token_id)
    labels = torch.full_like(ids, -100)
    labels[rows, pos + 1] = tgt
    with torch.no_grad():
        ref = model(input_ids=ids, attention_mask=mask, labels=labels).loss
        got = ft.label_loss(model, ids, mask, rows, pos, tgt, None)
    assert torch.allclose(ref, got, atol=1e-5), (ref, got)


def test_greedy_decoder_matches_generate_one_at_a_time(data):
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla.inference import greedy, loading
    from asciivla.training import fast as ft

    path = loading.resolve_model("tiny-qwen3")
    tok = AutoTokenizer.from_pretrained(path)
    model = AutoModelForCausalLM.from_pretrained(path, dtype=torch.float32).eval()
    rows = ft.read_rows([data])[:6]
    texts = [ft.prompt_text(tok, r["obs"], "actions", "slots-facts") for r in rows]
    texts[1] = texts[1][:len(texts[1]) // 3]  # very different lengths in one batch
    ref = []
    for t in texts:
        enc = tok(t, return_tensors="pt", add_special_tokens=False)
        g = model.generate(**enc, do_sample=False, max_new_tokens=8, pad_token_id=tok.pad_token_id,
                           eos_token_id=tok.eos_token_id, temperature=None, top_p=None, top_k=None)
        ref.append(tok.decode(g[0, enc["input_ids"].shape[1]:], skip_special_tokens=True).strip())
    assert greedy.greedy_texts(model, tok, texts, max_new_tokens=8, batch_size=4) == ref


def test_fast_engine_trains_probes_and_resumes_exactly(data, tmp_path):
    from asciivla.training.trainer import train

    full = train(_cfg(data, tmp_path / "full", max_steps=6, probe_every=3, probe_states=12))
    assert full.steps == 6 and len(full.losses) == 6
    assert sum(full.losses[-2:]) < sum(full.losses[:2]), full.losses
    log = [json.loads(x) for x in (tmp_path / "full" / "train_log.jsonl").read_text().splitlines()]
    probes = [r for r in log if "probe/n" in r]
    assert [r["step"] for r in probes] == [0, 3, 6] and all(r["probe/n"] == 12 for r in probes)
    assert {"probe/type_acc", "probe/move_err_median", "probe/move_err_p90", "probe/unreachable_acc"} <= set(probes[0])
    meta = json.loads((tmp_path / "full" / "meta.json").read_text())
    assert meta["profile"] == "slots-facts" and meta["engine"] == "fast"
    assert meta["examples_seen"] == [r for r in log if "loss" in r][-1]["examples"] > 18  # a second epoch started
    assert (tmp_path / "full" / "probe.png").stat().st_size > 0 and not (tmp_path / "full" / "state.pt").exists()

    # stopped by its time budget after the first step (the state stays), then continued: the same
    # losses as the straight run, and no step logged twice
    first = train(_cfg(data, tmp_path / "part", max_steps=6, probe_every=0, max_minutes=1e-9))
    assert first.steps == 1 and (tmp_path / "part" / "state.pt").exists()
    rest = train(_cfg(data, tmp_path / "part", max_steps=6, probe_every=0))
    steps = [json.loads(x)["step"] for x in (tmp_path / "part" / "train_log.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5, 6]
    assert rest.losses == pytest.approx(full.losses, rel=1e-4)


@pytest.mark.parametrize("sig,times", [("SIGINT", 1), ("SIGTERM", 1), ("SIGINT", 2)])
def test_a_stop_signal_ends_the_run_after_its_step_saved_and_resumable(data, tmp_path, monkeypatch, sig, times):
    import os
    import signal

    from asciivla.training import fast
    from asciivla.training.trainer import train

    full = train(_cfg(data, tmp_path / "full", max_steps=4, probe_every=0))
    real, calls = fast._optimizer_step, []

    def step_then_signal(*a, **k):  # Ctrl-C (or a scheduler's SIGTERM) arrives during the second step
        calls.append(1)
        if len(calls) == 2:
            for _ in range(times):
                os.kill(os.getpid(), getattr(signal, sig))
        return real(*a, **k)

    monkeypatch.setattr(fast, "_optimizer_step", step_then_signal)
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        train(_cfg(data, tmp_path / "part", max_steps=4, probe_every=0))
    assert signal.getsignal(signal.SIGINT) is before  # the handlers are the caller's again
    log = [json.loads(x)["step"] for x in (tmp_path / "part" / "train_log.jsonl").read_text().splitlines()]
    if times == 2:  # Ctrl-C twice: at once, inside the step, which is neither logged nor saved
        assert log == [1] and not (tmp_path / "part" / "state.pt").exists()
        return
    assert log == [1, 2] and (tmp_path / "part" / "state.pt").exists()  # the step it was in, finished and saved
    monkeypatch.setattr(fast, "_optimizer_step", real)
    rest = train(_cfg(data, tmp_path / "part", max_steps=4, probe_every=0))
    assert [json.loads(x)["step"] for x in (tmp_path / "part" / "train_log.jsonl").read_text().splitlines()] == [1, 2, 3, 4]
    assert rest.losses == pytest.approx(full.losses, rel=1e-4)


def test_a_resume_with_other_settings_or_data_is_refused(data, tmp_path):
    from test_train import make_dataset

    from asciivla.training.trainer import train

    first = train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, max_minutes=1e-9))
    assert first.steps == 1 and (tmp_path / "run" / "state.pt").exists()
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert list(meta["data_manifests"]) == [str(data)]  # every dataset trained on, with its manifest's sha256
    with pytest.raises(ValueError, match="other settings"):
        train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, lr=1e-3))
    other = make_dataset(tmp_path / "other", seeds=(0, 1, 2, 3), regimes=("simple", "blocked", "undefined"), max_steps=3)
    with pytest.raises(ValueError, match="other data"):
        train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, extra_data=(other,)))
    rest = train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0))  # the same settings continue
    assert rest.steps == 6


def test_a_landed_run_without_optimizer_state_goes_on_from_its_adapter(data, tmp_path, capsys):
    """--resume-adapter: a run whose state.pt is gone (an adapter landed without optimizer state) goes on at
    its step with fresh moments and the warmup again, keeps its log and says where it restarted."""
    from asciivla import cli
    from asciivla.training.trainer import train

    first = train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, warmup_steps=2, max_minutes=1e-9))
    assert first.steps == 1
    train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, warmup_steps=2, max_minutes=1e-9))  # to step 2
    (tmp_path / "run" / "state.pt").unlink()
    with pytest.raises(ValueError, match="other settings"):  # the settings must be the landed run's
        train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, warmup_steps=2, lr=1e-3, resume_adapter=True))
    with pytest.raises(ValueError, match="no adapter"):
        train(_cfg(data, tmp_path / "none", max_steps=6, probe_every=0, warmup_steps=2, resume_adapter=True))
    rest = train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, warmup_steps=2, resume_adapter=True,
                      keep_state=True))
    assert rest.steps == 6
    log = [json.loads(x) for x in (tmp_path / "run" / "train_log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4, 5, 6]
    cosine = [5e-3 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * f / 4))) for f in range(4)]  # steps 3-6
    assert [r["lr"] for r in log] == pytest.approx([2.5e-3, 5e-3, cosine[0] / 2, *cosine[1:]])  # warmed up again
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["restarts"] == [2]
    # an exact resume from the state.pt saved after that keeps the record
    train(_cfg(data, tmp_path / "run", max_steps=6, probe_every=0, warmup_steps=2, keep_state=True))
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["restarts"] == [2]
    # on the command line a run that cannot go on is one line and exit 2
    args = ["train", "--engine", "fast", "--model", "tiny-qwen3", "--data", str(data), "--out", str(tmp_path / "run"),
            "--profile", "slots-facts", "--no-progress", "--dtype", "fp32", "--resume-adapter", "--fresh"]
    capsys.readouterr()
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "--fresh starts over" in err and len(err.splitlines()) == 1  # said before any model loads
    assert cli.main(args[:-1] + ["--lr", "1e-3"]) == 2  # the state.pt there: the exact resume, refused too
    err = capsys.readouterr().err.strip().splitlines()
    assert "other settings" in err[-1] and not any("Traceback" in x for x in err)


def test_hf_policy_applies_the_run_profile(data, tmp_path):
    from asciivla.policies import Observation, load_policy
    from asciivla.training.trainer import train

    train(_cfg(data, tmp_path / "run", max_steps=2))
    pol = load_policy(f"hf:{tmp_path / 'run'}")
    assert pol.profile == "slots-facts"
    scene = generate_scene(0, "simple")
    ob = Observation(scene.instruction, render.encode_scene(scene), ("MOVE(3,4)",))
    assert pol.messages(ob) == prompts.messages(scene.instruction, ob.ascii, "actions", ("MOVE(3,4)",), profile="slots-facts")
    out = pol.act([ob, ob])
    assert len(out) == 2 and out[0] == out[1] and isinstance(out[0], str)


def test_probe_metrics_count_what_they_say():
    from asciivla.training.fast import probe_metrics

    states = [{"action": "MOVE(10,10)"}, {"action": "MOVE(50,50)"}, {"action": "GRIP(PICK)"},
              {"action": "UNREACHABLE(NARROW)"}, {"action": "UNREACHABLE(BLOCKED)"}]
    m = probe_metrics(["MOVE(13,14)", "GRIP(DROP)", "GRIP(PICK)", "UNREACHABLE(NARROW)", "nonsense"], states)
    assert m["probe/type_acc"] == pytest.approx(3 / 5) and m["probe/invalid"] == pytest.approx(1 / 5)
    assert m["probe/move_err_median"] == pytest.approx(5.0) and m["probe/move_nonmove"] == pytest.approx(0.5)
    assert m["probe/grip_acc"] == 1.0 and m["probe/unreachable_acc"] == 0.5
    assert m["probe/detect"] == 0.5 and m["probe/false_unreachable"] == 0.0
    m = probe_metrics(["UNREACHABLE(BLOCKED)", "MOVE(1,1)", "GRIP(PICK)", "UNREACHABLE(BLOCKED)", "UNREACHABLE(UNDEFINED)"], states)
    assert m["probe/detect"] == 1.0 and m["probe/unreachable_acc"] == 0.0 and m["probe/false_unreachable"] == pytest.approx(1 / 3, abs=1e-4)


def test_probe_metrics_closed_loop_proxies_use_the_states_scene():
    from asciivla.acting import observation
    from asciivla.core import sim
    from asciivla.core.scene import px_to_grid
    from asciivla.core.scenes import generate_scene
    from asciivla.core.splits import split_seed
    from asciivla.training.fast import probe_metrics

    scene = generate_scene(split_seed("test", 7), "complex")
    state = sim.initial_state(scene)
    first = observation.observe_scene(scene, state)
    later = observation.Observation(first.instruction, first.ascii, actions=("MOVE(1,1)",), scene=scene, state=state)
    o = next(o for o in scene.obstacles if o.kind in ("rect", "circle", "ellipse"))
    into = "MOVE(%d,%d)" % px_to_grid(o.x, o.y)  # onto an obstacle's centre: collides
    stay = "MOVE(%d,%d)" % px_to_grid(*state.gripper)  # onto the gripper's own cell: does not
    assert sim.step(scene, state, into)[1].outcome == sim.Outcome.COLLISION
    states = [{"obs": first, "action": "MOVE(5,5)"}, {"obs": later, "action": "MOVE(5,5)"},
              {"obs": later, "action": "MOVE(5,5)"}, {"action": "MOVE(5,5)"}]  # the last has no scene
    m = probe_metrics([into, stay, "UNREACHABLE(BLOCKED)", into], states)
    assert m["probe/move_collides"] == 0.5  # of the two MOVEs that have a scene
    assert m["probe/first_false_unreachable"] == 0.0 and m["probe/false_unreachable"] == 0.25
    m = probe_metrics(["UNREACHABLE(NARROW)", stay, stay, stay], states)
    assert m["probe/first_false_unreachable"] == 1.0 and m["probe/move_collides"] == 0.0


def test_later_steps_keeps_every_first_step_and_a_fixed_share_of_the_rest(data):
    from asciivla.training.fast import keep_row, read_rows

    full = read_rows([data])
    assert read_rows([data], 1.0) == full
    firsts = [r for r in full if not r["obs"].actions]  # a first step has no previous actions
    none = read_rows([data], 0.0)
    assert none == firsts and 0 < len(none) < len(full)
    half = read_rows([data], 0.5, seed=3)
    assert half == read_rows([data], 0.5, seed=3) and firsts == [r for r in half if not r["obs"].actions]
    assert len(none) < len(half) < len(full)
    share = sum(keep_row(f"ep{i}", 1 + i % 7, 0.3) for i in range(20_000)) / 20_000
    assert abs(share - 0.3) < 0.02 and all(keep_row(f"ep{i}", 0, 0.0) for i in range(100))
    with pytest.raises(ValueError):
        read_rows([data], 1.5)



def test_a_noting_run_labels_each_step_with_its_plan_clause_and_its_policy_decodes_note_then_action(data, tmp_path):
    from asciivla.core import dsl
    from asciivla.core.notes import NOTE_TOKENS, clause_note
    from asciivla.policies import Observation, load_policy
    from asciivla.training.fast import read_rows
    from asciivla.training.trainer import train

    plain, noted = read_rows([data]), read_rows([data], notes=True)
    assert len(plain) == len(noted)
    for p, n in zip(plain, noted):
        note, action = n["action"].split("\n")
        assert note in dsl.NOTES and action == p["action"]
    firsts = [n for n in noted if not n["obs"].actions]
    assert all(n["action"].split("\n")[0] == clause_note(generate_scene(s, r).plan[0])
               for n, (r, s) in zip(firsts, [(r, s) for r in ("simple", "blocked", "undefined") for s in (0, 1, 2, 3)]))

    train(_cfg(data, tmp_path / "run", max_steps=2, notes=True))
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["notes"] is True
    pol = load_policy(f"hf:{tmp_path / 'run'}", constrained=True)
    assert pol.notes and pol.max_new_tokens == 12 + NOTE_TOKENS
    scene = generate_scene(0, "simple")
    ob = Observation(scene.instruction, render.encode_scene(scene), ())
    out = pol.act([ob])[0]
    note, _ = dsl.split_note(out)  # the grammar makes the untrained model write a note, then an action
    assert note in dsl.NOTES and dsl.try_parse(out)[0] is not None
    # a run without notes keeps its resume fingerprint from before notes existed
    from asciivla.training.fast import resume_fingerprint

    meta = {"data_manifests": {"d": "x"}, "config": {"model": "m"}}
    assert resume_fingerprint(meta) == resume_fingerprint({**meta, "config": {"model": "m", "notes": False}})
    assert resume_fingerprint(meta) != resume_fingerprint({**meta, "config": {"model": "m", "notes": True}})


def test_reword_trains_each_row_again_under_other_training_wordings_of_its_plan(data):
    """`--reword K`: every row K more times, the same label and scene state, the instruction another
    training wording of the seed's plan (no held-out word, every clause's colours named); fixed by --seed."""
    import re

    from asciivla.core import wording
    from asciivla.training.fast import read_rows, resume_fingerprint

    plain = read_rows([data], notes=True)
    again = read_rows([data], notes=True, reword=2)
    assert again == read_rows([data], notes=True, reword=2) and len(again) == 3 * len(plain)
    held = wording.family_words("held-out")
    changed = 0
    for i, p in enumerate(plain):
        trio = again[3 * i: 3 * i + 3]
        assert trio[0] == p  # the collected wording first, as without --reword
        for r in trio[1:]:
            assert (r["action"], r["obs"].ascii, r["obs"].actions, r["obs"].frames) == (p["action"], p["obs"].ascii, p["obs"].actions, p["obs"].frames)
            assert not held & set(re.findall(r"[a-z']+", r["obs"].instruction.lower()))
        changed += len({r["obs"].instruction for r in trio}) > 1
    assert changed >= len(plain) // 3  # not one wording copied three times (test_wording: how often a variant differs)
    firsts = [r for r in again if not r["obs"].actions]  # three per episode, in the dataset's order
    episodes = [(r, s) for r in ("simple", "blocked", "undefined") for s in (0, 1, 2, 3)]
    assert len(firsts) == 3 * len(episodes)
    for k, r in enumerate(firsts):  # each names the colours of its own seed's plan, no other
        plan = generate_scene(episodes[k // 3][1], episodes[k // 3][0]).plan
        want = {g.target for g in plan} | {g.obj for g in plan if g.obj}
        assert set(re.findall(r"\b(red|green|blue)\b", r["obs"].instruction.lower())) == want
    other = read_rows([data], notes=True, reword=2, seed=1)
    assert [r["obs"].instruction for r in other] != [r["obs"].instruction for r in again]
    with pytest.raises(ValueError):
        read_rows([data], reword=-1)
    meta = {"data_manifests": {"d": "x"}, "config": {"model": "m"}}
    assert resume_fingerprint(meta) == resume_fingerprint({**meta, "config": {"model": "m", "reword": 0}})
    assert resume_fingerprint(meta) != resume_fingerprint({**meta, "config": {"model": "m", "reword": 2}})
