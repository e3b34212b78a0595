"""HFPolicy: batched greedy generation, DSL-constrained decoding, closed-loop smoke, the embedded smollm2."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
pytest.importorskip("torch")

from test_train import cache, make_dataset  # noqa: E402,F401 - the shared fixtures and data builder
from ties import assert_same_answers, dtype  # noqa: E402

from asciivla.core import dsl, render  # noqa: E402
from asciivla.core.scenes import generate_scene  # noqa: E402
from asciivla.inference.constrained import is_complete, is_prefix  # noqa: E402
from asciivla.policies import Observation, load_policy  # noqa: E402


def observations(n: int = 4, rgb: bool = False) -> list[Observation]:
    obs = []
    for s in range(n):
        scene = generate_scene(s, ("simple", "blocked", "complex", "undefined")[s % 4])
        small = render.downsample(render.render(scene, scale=0.25)) if rgb else None
        obs.append(Observation(scene.instruction, render.encode_scene(scene), actions=("MOVE(10,20)",) * (s % 3), rgb=small))
    return obs


def train_tiny(out, data, steps: int = 12, model: str = "tiny-qwen3", **kw):
    from asciivla.training.trainer import TrainConfig, train

    return train(TrainConfig(model=model, data=data, out=out, max_steps=steps, batch_size=4, lr=1e-2, save_steps=1000,
                             progress=False, **kw))


@pytest.fixture(scope="module")
def run(cache, tmp_path_factory):
    d = tmp_path_factory.mktemp("p")
    train_tiny(d / "run", make_dataset(d / "data"))
    return d / "run"


def test_batched_equals_one_at_a_time(run):
    pol = load_policy(f"hf:{run}")
    assert pol.history == "actions" and not pol.wants_rgb
    obs = observations(4)
    batched = pol.act(obs)
    assert len(batched) == 4 and all(isinstance(a, str) and a for a in batched)
    assert_same_answers(pol, obs, batched, [pol.act([o])[0] for o in obs])  # exact in fp32
    # 12 steps on 12 examples: the adapter already writes DSL-shaped text.
    assert any(a.startswith(("MOVE(", "GRIP(", "UNREACHABLE(")) for a in batched)


def test_dsl_prefix_language():
    assert is_prefix("") and is_prefix("MO") and is_prefix("MOVE(19") and is_prefix("MOVE(191,10")
    assert is_prefix("UNREACHABLE(NA") and is_complete("GRIP(DROP)") and is_complete("MOVE(0,107)")
    assert not is_prefix("MOVE(192") and not is_prefix("MOVE(01") and not is_prefix("MOVE(5,108")
    assert not is_prefix(" MOVE") and not is_prefix("GRIP(PICK))") and not is_complete("MOVE(3,")


def test_constrained_decoding_is_always_valid(cache):
    obs = observations(4)
    raw = load_policy("hf:tiny-qwen3").act(obs)  # a random model: garbage
    assert sum(dsl.try_parse(a)[0] is None for a in raw) >= 3
    fixed = load_policy("hf:tiny-qwen3", constrained=True).act(obs)
    assert all(dsl.try_parse(a)[0] is not None for a in fixed), fixed


def test_closed_loop_smoke(run):
    """tiny data -> tiny model -> closed-loop episodes: every step logged, malformed outputs recorded."""
    from asciivla.acting.rollout import EpisodeSpec, run_episodes

    pol = load_policy(f"hf:{run}")
    specs = [EpisodeSpec("simple", 2_000_000_000 + i) for i in range(3)]
    logs = run_episodes(pol, specs, batch_size=3)
    assert len(logs) == 3
    for log in logs:
        assert log.steps and log.outcome != "running"
        assert all(isinstance(s.raw, str) for s in log.steps)
        assert all((s.action is None) == (s.error is not None) for s in log.steps)


def test_vision_policy_acts(cache, tmp_path):
    data = make_dataset(tmp_path / "vdata", seeds=(0,), regimes=("simple",), rgb=True, max_steps=2)
    train_tiny(tmp_path / "vrun", data, steps=1, model="tiny-qwen2-vl", vision=True)
    pol = load_policy(f"hf:{tmp_path / 'vrun'}", dtype="fp32")  # fp32: batched == alone on every CPU
    assert pol.wants_rgb and str(dtype(pol)) == "torch.float32"
    obs = observations(2, rgb=True)
    out = pol.act(obs)
    assert len(out) == 2 and out == [pol.act([o])[0] for o in obs]
    with pytest.raises(ValueError, match="rgb"):
        pol.act(observations(1))


def hf_greedy(pol, ob: Observation) -> str:
    """The policy's model decoded with transformers' own `generate` (not asciivla's decoders)."""
    import torch

    from asciivla.inference import loading

    enc = pol.tok(loading.chat_prompt(pol.tok, pol.messages(ob)), add_special_tokens=False, return_tensors="pt")
    with torch.inference_mode():
        out = pol.model.generate(**enc, do_sample=False, max_new_tokens=pol.max_new_tokens, temperature=None,
                                 top_p=None, top_k=None, pad_token_id=pol.tok.pad_token_id,
                                 eos_token_id=pol.tok.eos_token_id)
    return pol.tok.decode(out[0, enc["input_ids"].shape[1]:], skip_special_tokens=True).strip()


@pytest.mark.slow
@pytest.mark.smollm2
def test_smollm2_finetunes_and_acts(tmp_path):
    """The embedded model: loads offline (converted once into $ASCIIVLA_CACHE), trains, acts in the env."""
    import time
    from pathlib import Path

    from safetensors import safe_open

    from asciivla.core import sim
    from asciivla.inference import loading

    data = make_dataset(tmp_path / "data", seeds=(0,), regimes=("simple",), max_steps=1)
    t0 = time.perf_counter()
    res = train_tiny(tmp_path / "smol", data, steps=1, model="smollm2-135m", lora_r=8, target_modules="q_proj,v_proj")
    assert res.steps == 1 and len(res.losses) == 1 and 0 < res.losses[0] < 20
    print(f"smollm2: 1 step (1 row) in {res.seconds:.1f} s; load+train {time.perf_counter() - t0:.1f} s")
    pol = load_policy(f"hf:{tmp_path / 'smol'}")
    # The trained adapter is in the policy's weights: its target modules moved off the base, others did not.
    attn = pol.model.model.layers[0].self_attn
    with safe_open(str(Path(loading.resolve_model("smollm2-135m")) / "model.safetensors"), "pt") as f:
        for name, trained in (("q_proj", True), ("v_proj", True), ("k_proj", False), ("o_proj", False)):
            base = f.get_tensor(f"model.layers.0.self_attn.{name}.weight").to(getattr(attn, name).weight.dtype)
            assert bool((getattr(attn, name).weight != base).any()) == trained, name
    # Two closed-loop steps in the simulator (an invalid first action ends the episode: also fine).
    scene = generate_scene(2_000_000_000, "simple")
    st, actions = sim.initial_state(scene), []
    for _ in range(2):
        ob = Observation(scene.instruction, render.encode_scene(scene, st), tuple(actions))
        raw = pol.act([ob])[0]
        assert_same_answers(pol, [ob], [raw], [hf_greedy(pol, ob)])  # asciivla's decoding == transformers'
        st, result = sim.step(scene, st, raw)
        parsed = dsl.try_parse(raw)[0]
        assert result.action == parsed and (result.error is None) == (parsed is not None), (raw, result)
        actions.append(raw)
        if st.done:
            break
