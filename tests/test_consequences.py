"""Consequence labels: the simulator's verdict on any action (core/consequences.py), the collector's
dataset columns (format version 2), and the training objectives that read them (fast engine)."""

from __future__ import annotations

import json
import os

import pytest

from asciivla.acting.policy import RandomPolicy, TeacherPolicy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.core import dsl, sim
from asciivla.core.consequences import FAIL_COST, Judge, choose_rejected, judge_log
from asciivla.core.scene import grid_to_px, px_to_grid
from asciivla.core.scenes import generate_scene
from asciivla.core.splits import episode_seed
from asciivla.data import dataset

REGIMES = ("simple", "complex", "blocked", "narrow", "undefined")


@pytest.fixture(scope="module")
def teacher_logs():
    specs = [EpisodeSpec(r, episode_seed("train", 40, i)) for r in REGIMES for i in range(4)]
    return run_episodes(TeacherPolicy(), specs, batch_size=20)


def test_the_teachers_own_actions_are_ok_and_score_zero(teacher_logs):
    n = 0
    for log in teacher_logs:
        judge = Judge(log.scene)
        previous = None
        for st in log.steps:
            v = judge.judge(st.state, st.raw, previous)
            assert v.reason == "ok", (log.spec, st.t, st.raw, v)
            assert abs(v.score) < 1e-6
            previous = st.action
            n += 1
    assert n >= 40


def test_cost_to_go_falls_by_each_teacher_actions_cost(teacher_logs):
    from asciivla.core.consequences import STEP_COST

    log = next(lg for lg in teacher_logs if lg.scene.label == "REACHABLE" and len(lg.steps) >= 3)
    judge = Judge(log.scene)
    costs = [judge.cost_to_go(st.state) for st in log.steps] + [judge.cost_to_go(log.final)]
    assert costs[-1] == 0.0
    for st, before, after in zip(log.steps, costs, costs[1:]):
        act = dsl.parse(st.raw)
        own = STEP_COST
        if isinstance(act, dsl.Move):
            x, y = px_to_grid(*st.state.gripper)
            own += ((act.x - x) ** 2 + (act.y - y) ** 2) ** 0.5
        assert before - after == pytest.approx(own, abs=1e-6)


def _reachable_with_obstacle_between(regime="complex"):
    """A reachable scene whose first clause's straight MOVE from the start collides."""
    for i in range(200):
        scene = generate_scene(episode_seed("train", 41, i), regime)
        if scene.label != "REACHABLE":
            continue
        judge = Judge(scene)
        st = sim.initial_state(scene)
        point = judge._clause_point(st)
        gx, gy = px_to_grid(*point)
        if sim.swept_collides(scene, st.gripper, grid_to_px(gx, gy), scene.gripper.radius):
            return scene, judge, st, f"MOVE({gx},{gy})"
    raise AssertionError("no complex scene with an obstacle in the straight way")


def test_failures_are_named_and_scored():
    scene, judge, st, straight = _reachable_with_obstacle_between()
    v = judge.judge(st, straight)
    assert (v.reason, v.score) == ("collision", -FAIL_COST)
    assert judge.judge(st, "UNREACHABLE(BLOCKED)").reason == "false_unreachable"
    assert judge.judge(st, "MOVE(12").reason == "invalid"
    assert judge.judge(st, "GRIP(DROP)").reason == "bad_drop"  # nothing held
    here = "MOVE({},{})".format(*px_to_grid(*st.gripper))
    moved = sim.step(scene, st, here)[0]
    assert judge.judge(moved, here, previous=here).reason == "repeat"
    # the straight move is the first proposal, and the rejected one when the policy's own output is fine
    props = judge.proposals(st)
    assert props[0] == straight
    others = [judge.judge(st, a) for a in props]
    teacher = judge.teacher.act(st)
    rej = choose_rejected(judge.judge(st, teacher), others, teacher)
    assert rej is not None and rej.action == straight and rej.reason == "collision"
    assert teacher not in props


def test_unreachable_scenes_want_the_right_subtype():
    scene = generate_scene(episode_seed("train", 41, 3), "narrow")
    judge = Judge(scene)
    st = sim.initial_state(scene)
    assert judge.judge(st, f"UNREACHABLE({scene.label})").reason == "ok"
    wrong = next(r for r in dsl.REASONS if r != scene.label)
    assert judge.judge(st, f"UNREACHABLE({wrong})").reason == "wrong_subtype"
    assert judge.judge(st, "GRIP(PICK)").reason == "missed_unreachable"


def test_a_placed_object_picked_again_is_a_repick():
    # the first multi-clause place scene the teacher solves: after its first DROP, PICK there again
    for i in range(300):
        scene = generate_scene(episode_seed("train", 42, i), "simple")
        if sum(g.kind == "place" for g in scene.plan) < 2:
            continue
        log = run_episodes(TeacherPolicy(), [EpisodeSpec("simple", scene.seed)])[0]
        states = [s.state for s in log.steps] + [log.final]
        after = next((b for a, b in zip(states, states[1:]) if b.progress > a.progress and a.held and not b.held), None)
        if after is None or after.done:
            continue
        assert Judge(scene).judge(after, "GRIP(PICK)").reason == "repick_placed"
        return
    raise AssertionError("no scene with two place clauses")


def test_judge_log_marks_the_random_policys_mistakes():
    specs = [EpisodeSpec(r, episode_seed("train", 43, i)) for r in REGIMES for i in range(2)]
    logs = run_episodes(RandomPolicy(0), specs, batch_size=10, label_with_teacher=True)
    bad = 0
    for log in logs:
        judge_log(log)
        for st in log.steps:
            c = st.consequence
            assert c["candidates"][0] == c["policy"]
            assert c["policy"]["action"] == (dsl.format_action(dsl.parse(st.raw)) if dsl.try_parse(st.raw)[0] else st.raw)
            if c["policy"]["reason"] != "ok" and c["policy"]["action"] != st.teacher:
                bad += 1
                assert c["rejected"] == c["policy"]  # the policy's own mistake is the one rejected
            if c["rejected"] is not None:
                assert c["rejected"]["action"] != st.teacher
    assert bad >= len(logs) // 2


def test_collect_writes_consequence_columns_and_verify_reports_them(tmp_path, capsys):
    from asciivla.apps.dagger import collect
    from asciivla.data.dataset import data_main

    man = collect("random", tmp_path / "d", "simple=3,complex=2,undefined=1", 44, batch_size=6)
    assert man["format_version"] == 2
    c = man["config"]["consequences"]
    rows = list(dataset.read_records(tmp_path / "d"))
    assert c["states"] == len(rows) == man["totals"]["rows"]
    assert c["with_rejected"] == sum(r["rejected"] is not None for r in rows)
    assert sum(c["policy"].values()) == len(rows)
    for r in rows:
        cands = json.loads(r["candidates"])
        assert cands[0]["reason"] == r["policy_reason"]
        assert r["rejected"] != r["action"]
    assert data_main(["verify", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert f"consequences: {len(rows)} states judged, {c['with_rejected']} with a rejected action" in out


def test_version_1_datasets_read_with_null_consequences(tmp_path):
    logs = run_episodes(TeacherPolicy(), [EpisodeSpec("simple", episode_seed("train", 45, 0))])
    dataset.write_dataset(tmp_path / "d", logs, rgb=False)
    path = tmp_path / "d" / dataset.MANIFEST
    m = json.loads(path.read_text())
    assert all(r["rejected"] is None for r in dataset.read_records(tmp_path / "d"))  # teacher rows: nothing judged
    # a version-1 shard has no such columns: rewrite the shard without them and mark the manifest v1
    import hashlib

    import pyarrow.parquet as pq

    shard = tmp_path / "d" / m["shards"][0]["file"]
    table = pq.read_table(shard).drop_columns(list(dataset.CONSEQUENCE_COLUMNS))
    pq.write_table(table, shard)
    m["shards"][0].update(sha256=hashlib.sha256(shard.read_bytes()).hexdigest(), bytes=shard.stat().st_size)
    m["format_version"] = 1
    path.write_text(json.dumps(m))
    rows = list(dataset.read_records(tmp_path / "d", ["action", "rejected"]))
    assert rows and all(r["rejected"] is None for r in rows)
    m["format_version"] = 3
    path.write_text(json.dumps(m))
    with pytest.raises(dataset.DataFormatError, match="format_version 3"):
        dataset.read_manifest(tmp_path / "d")


# --- the objectives, on a tiny model -----------------------------------------------------------------

torch = pytest.importorskip("torch")
pytest.importorskip("peft")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from test_train import cache  # noqa: E402,F401 - the shared tiny-model cache fixture


@pytest.fixture(scope="module")
def pairs_data(cache, tmp_path_factory):
    """Judged random-policy rows whose rejected action is what the bare tiny model itself says there (its
    greedy completion): the case the objectives are for, a policy that prefers its own mistake."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla.apps.dagger import collect
    from asciivla.inference import loading
    from asciivla.inference.greedy import greedy_texts
    from asciivla.training import fast

    judged = tmp_path_factory.mktemp("pairs") / "judged"
    collect("random:1", judged, "simple=4,complex=2", 46, batch_size=6)
    base = loading.resolve_model("tiny-qwen3")
    tok = AutoTokenizer.from_pretrained(base)
    model = AutoModelForCausalLM.from_pretrained(base, dtype=torch.float32).eval()
    texts = [fast.prompt_text(tok, r["obs"], "actions", "ways") for r in fast.read_rows([judged])]
    own = greedy_texts(model, tok, texts, max_new_tokens=6)
    records = list(dataset.read_records(judged))
    assert len(records) == len(own)
    rows = [dict(r, rejected=o if o and o != r["action"] else None) for r, o in zip(records, own)]
    out = judged.parent / "own"
    dataset.write_rows(out, [rows], dataset.read_manifest(judged)["config"], "test: the tiny model's own outputs")
    return out


def _cfg(data, out, **kw):
    from asciivla.training.trainer import TrainConfig

    base = dict(model="tiny-qwen3", data=data, out=out, engine="fast", profile="ways", batch_size=4, lr=5e-3,
                progress=False, save_minutes=1e9, dtype="fp32", epochs=4)
    base.update(kw)
    return TrainConfig(**base)


def _pair_logps(run_dir, data):
    """Per pair, under the adapter in `run_dir` (None: the bare base): log p of the label's and of the
    rejected action's token where they first differ, and of each whole completion."""
    from peft import PeftModel
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from asciivla.inference import loading
    from asciivla.inference.greedy import body_and_head
    from asciivla.training import fast

    base = loading.resolve_model("tiny-qwen3")
    tok = AutoTokenizer.from_pretrained(base)
    model = AutoModelForCausalLM.from_pretrained(base, dtype=torch.float32)
    if run_dir is not None:
        model = PeftModel.from_pretrained(model, str(run_dir))
    model.eval()
    ex = fast.encode_rows(tok, fast.read_rows([data]), "actions", "slots-facts", pairs=True)
    ex = [e for e in ex if e[2] is not None and fast.first_divergence(e[0][len(e[0]) - e[1]:], e[2]) is not None]
    rows, pos, good, bad = fast.divergence_index(ex)
    idx, rej = fast.rejected_examples(ex)
    body, head = body_and_head(model)
    with torch.no_grad():
        token = []
        for k, j, g, b in zip(rows, pos, good, bad):
            lp = torch.log_softmax(head(body(input_ids=torch.tensor([list(ex[k][0])])).last_hidden_state[0, j]), -1)
            token.append((float(lp[g]), float(lp[b])))
        whole_good = fast.sequence_logps(model, [ex[k] for k in idx], tok.pad_token_id, None, "cpu")
        whole_bad = fast.sequence_logps(model, rej, tok.pad_token_id, None, "cpu")
    t = torch.tensor(token)
    return t[:, 0], t[:, 1], whole_good, whole_bad


@pytest.mark.parametrize("objective", ["unlikelihood", "dpo"])
def test_objectives_raise_the_label_over_the_rejected(objective, cache, pairs_data, tmp_path):
    from asciivla.core.jsonl import read_jsonl
    from asciivla.training.trainer import train

    # the bare tiny model is nearly uniform: even its own greedy token has p ~ 1e-3, and unlikelihood's pull
    # on a token is p, so its weight is raised until that pull is the size of the label's (the shipped model
    # gives its own mistakes p ~ 0.3, where the default weight 1 pulls as hard)
    kw = {"dpo_beta": 0.5} if objective == "dpo" else {"ul_weight": 500.0}
    train(_cfg(pairs_data, tmp_path / "sft", objective="sft"))
    train(_cfg(pairs_data, tmp_path / objective, objective=objective, **kw))
    tg_sft, tb_sft, g_sft, b_sft = _pair_logps(tmp_path / "sft", pairs_data)
    tg, tb, g, b = _pair_logps(tmp_path / objective, pairs_data)
    # against the same steps of plain SFT on the same rows: the rejected action loses probability where it
    # parts from the label (unlikelihood's target), or over the whole action (DPO's), and the label keeps its own
    if objective == "unlikelihood":
        assert (tb - tb_sft).mean() < -0.5
        # most pairs' label-over-rejected margin widens beyond SFT's (26 of 33 on the "ways" rows here; plain SFT
        # against itself would be none, a random push about half)
        assert ((tg - tb) > (tg_sft - tb_sft)).float().mean() > 0.7
        assert (tg - tg_sft).mean() > -0.5
    else:
        assert ((g - b) - (g_sft - b_sft)).mean() > 1.0  # the whole actions' log-ratio, label over rejected
        assert (b - b_sft).mean() < -1.0
        assert (g - g_sft).mean() > -1.0
    log = [r for r in read_jsonl(tmp_path / objective / "train_log.jsonl") if "loss" in r]
    assert all(r["pairs"] > 0 and "margin" in r for r in log)
    assert log[-1]["margin"] > log[0]["margin"]
    if objective == "dpo":
        assert (tmp_path / "dpo" / "reference_logps.json").exists()
        assert log[-1]["reward_margin"] > log[0]["reward_margin"]


def test_objectives_need_rejected_actions_and_the_fast_engine(cache, tmp_path):
    from test_train import make_dataset

    from asciivla.training.trainer import train

    plain = make_dataset(tmp_path / "plain", seeds=(0,), regimes=("simple",))
    with pytest.raises(ValueError, match="rejected action"):
        train(_cfg(plain, tmp_path / "r", objective="unlikelihood"))
    with pytest.raises(ValueError, match="fast engine"):
        train(_cfg(plain, tmp_path / "t", objective="dpo", engine="trainer", profile="paper"))


def test_the_train_command_refuses_an_unknown_objective_or_the_wrong_engine():
    from asciivla.core.errors import InputError
    from asciivla.training.trainer import TrainConfig, check_engine_flags

    with pytest.raises(InputError, match="choose one of sft, unlikelihood, dpo"):
        check_engine_flags(TrainConfig(engine="fast", objective="ppo"), {"objective"})
    with pytest.raises(InputError, match="fast engine only"):
        check_engine_flags(TrainConfig(engine="trainer", objective="unlikelihood"), {"objective"})
    check_engine_flags(TrainConfig(engine="fast", objective="dpo"), {"objective", "dpo_beta"})
