"""The controller shipped in models/ loads offline and acts; it is the default of demo and eval."""

import json
import os

import pytest

pytest.importorskip("torch")
pytest.importorskip("peft")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from asciivla import dsl  # noqa: E402
from asciivla.policies.shipped import default_policy_spec, shipped_dir  # noqa: E402


@pytest.mark.slow
def test_shipped_adapter_loads_offline_and_acts():
    d = shipped_dir()
    if d is None:
        pytest.skip("no adapter shipped in models/")
    assert default_policy_spec() == f"hf:{d}"
    meta = json.loads((d / "meta.json").read_text())
    assert meta["model"] == "smollm2-135m" and "base_path" not in meta  # resolved from the embedded package
    card = (d / "README.md").read_text()
    assert "Reachable Success" in card and "Reproduce" in card
    assert (d / "adapter_model.safetensors").stat().st_size < 16 * 2**20

    from asciivla.evaluate import episode_specs
    from asciivla.policies import load_policy
    from asciivla.rollout import run_episodes

    policy = load_policy(f"hf:{d}")
    logs = run_episodes(policy, episode_specs("test", 1, regimes=("blocked", "undefined")), batch_size=2)
    # a trained controller answers in the DSL (the base model alone does not)
    assert all(dsl.try_parse(s.raw)[0] is not None for log in logs for s in log.steps)
