"""The controller shipped in models/ loads offline and acts; it is the default of demo and eval."""

import json
import os

import pytest

pytest.importorskip("torch")
pytest.importorskip("peft")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from asciivla.acting import prompts  # noqa: E402
from asciivla.policies.shipped import default_policy_spec, shipped_dir  # noqa: E402


@pytest.mark.slow
@pytest.mark.smollm2
def test_shipped_adapter_loads_offline_and_acts():
    d = shipped_dir()
    if d is None:
        pytest.skip("no adapter shipped in models/")
    from asciivla.policies.shipped import default_policy, missed_bars, not_ready, shipped_rows, summary

    spec, why = default_policy()
    # the shipped adapter (increment 23) passes every bar, so it is the default; a shipped adapter that
    # does not is the teacher with a line naming each bar (test_a_measured_but_not_shipped_row_is_history_only)
    assert not_ready(d) is None and missed_bars(shipped_rows(d / "ledger.jsonl")[-1]["closed_loop"]) == []
    assert spec == default_policy_spec() == f"hf:{d}" and why is None
    assert summary(d) == ("shipped controller: increment 23, 72,926 training examples; on 250 held-out episodes "
                          "with instructions in templates wording (docs/wording.md), "
                          f"the model alone (no shield): reachable success 82%, collisions 5%, UNREACHABLE detected 100% (details: {d / 'README.md'})")
    meta = json.loads((d / "meta.json").read_text())
    assert meta["model"] == "smollm2-135m" and "base_path" not in meta  # resolved from the embedded package
    card = (d / "README.md").read_text()
    assert "Reachable Success" in card and "Reproduce" in card and "## Ledger" in card
    assert meta.get("profile") in prompts.PROFILES
    assert (d / "adapter_model.safetensors").stat().st_size < 16 * 2**20

    from asciivla.core import render, sim
    from asciivla.core.scenes import generate_scene
    from asciivla.core.splits import split_seed
    from asciivla.policies import Observation, load_policy

    policy = load_policy(f"hf:{d}")
    obs = []
    for regime in ("simple", "blocked"):
        scene = generate_scene(split_seed("test", 0), regime)
        st = sim.initial_state(scene)
        obs.append(Observation(scene.instruction, render.encode_scene(scene, st), scene=scene, state=st))
    outs = policy.act(obs)
    # increment 23's answers, each the clause it is on and then the action, the same in bf16 (Zen 5) and fp32
    # (the teacher: MOVE(97,13), UNREACHABLE(BLOCKED); the plan's first clause: put green on the blue target);
    # the base model alone answers in free text. A newly shipped increment updates them.
    assert meta.get("notes") is True
    assert outs == ["Now: put green on blue target\nMOVE(98,14)", "Now: put green on blue target\nUNREACHABLE(BLOCKED)"]


def test_missed_bars_name_each_bar_a_row_misses():
    from asciivla.policies.shipped import missed_bars

    ok = {"reachable.success": 42.0, "unreachable.detect": 85.0, "reachable.fp_unreachable": 20.0, "invalid_action_rate": 0.4}
    assert missed_bars(ok) == []
    assert missed_bars({**ok, "unreachable.detect": 57.3}) == ["unreachable.detect"]
    assert missed_bars({**ok, "reachable.fp_unreachable": 41.0, "invalid_action_rate": 2.5}) == [
        "reachable.fp_unreachable", "invalid_action_rate"]
    assert missed_bars({}) == ["reachable.success", "unreachable.detect", "reachable.fp_unreachable", "invalid_action_rate"]


def test_a_measured_but_not_shipped_row_is_history_only(tmp_path):
    from asciivla.policies.shipped import not_ready, shipped_rows, summary

    good = {"reachable.success": 45.0, "unreachable.detect": 95.0, "reachable.fp_unreachable": 0.0,
            "invalid_action_rate": 0.0, "reachable.collision": 50.0}
    bad = {**good, "reachable.success": 10.0}
    rows = [{"increment": 1, "examples_total": 100, "closed_loop": {"episodes": 250, **good}},
            {"increment": 2, "examples_total": 150, "shipped": False, "closed_loop": {"episodes": 250, **bad}}]
    (tmp_path / "ledger.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert [r["increment"] for r in shipped_rows(tmp_path / "ledger.jsonl")] == [1]
    assert not_ready(tmp_path) is None  # judged on increment 1, whose adapter is the one in the folder
    assert "increment 1, 100 training examples" in summary(tmp_path)
    rows[1]["shipped"] = True
    (tmp_path / "ledger.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert "reachable.success" in not_ready(tmp_path)
