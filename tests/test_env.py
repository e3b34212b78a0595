import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import asciivla.env  # noqa: F401  (registers the IDs)
from asciivla.acting.policy import Observation, TeacherPolicy
from asciivla.env import ENV_IDS


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_check_env_with_rgb():
    env = gym.make("asciivla/Manip-v0", rgb=True)
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=1)
    assert obs["rgb"].shape == (54, 96, 3) and obs["rgb"].dtype == np.uint8


def _rollout(env_id, seed):
    env = gym.make(env_id, split="test")
    obs, info = env.reset(seed=seed)
    teacher = TeacherPolicy()
    trace = [obs["ascii"]]
    done = False
    while not done:
        a = teacher.act([Observation(obs["instruction"], obs["ascii"], scene=info["scene"], state=info["state"])])[0]
        obs, rew, term, trunc, info = env.step(a)
        trace += [a, obs["ascii"], rew]
        done = term or trunc
    return trace, info


@pytest.mark.parametrize("env_id", ["asciivla/Manip-v0", "asciivla/Manip-Complex-v0"])
def test_same_seed_same_episode(env_id):
    t1, i1 = _rollout(env_id, 123)
    t2, i2 = _rollout(env_id, 123)
    assert t1 == t2 and i1["seed"] == i2["seed"]
    t3, i3 = _rollout(env_id, 124)
    assert i3["seed"] != i1["seed"]


def test_split_keeps_seed_space():
    for split, lo in [("train", 0), ("val", 10**9), ("test", 2 * 10**9)]:
        env = gym.make("asciivla/Manip-Simple-v0", split=split)
        _, info = env.reset(seed=0)
        assert lo <= info["seed"] < lo + 10**9


def test_reward_and_termination_on_success():
    trace, info = _rollout("asciivla/Manip-Simple-v0", 5)
    assert trace[-1] == 1.0 and info["success"] and info["outcome"].value == "success"


def test_render_modes():
    env = gym.make("asciivla/Manip-v0", render_mode="ansi")
    env.reset(seed=0)
    assert len(env.render().split("\n")) >= 54
    env = gym.make("asciivla/Manip-v0", render_mode="rgb_array")
    env.reset(seed=0)
    assert env.render().shape == (1080, 1920, 3)


@pytest.mark.parametrize("action", [None, 7, 3.5, b"MOVE(40,60)", ["MOVE(40,60)"], "MOVE(40,60) GRIP(PICK)"],
                         ids=["None", "int", "float", "bytes", "list", "two-commands"])
def test_non_dsl_action_is_the_invalid_outcome(action):
    """Anything that is not one DSL command, strings or not, ends the episode as `invalid` (no exception)."""
    from asciivla.core import sim

    env = gym.make("asciivla/Manip-Simple-v0")
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(action)
    assert terminated and not truncated and reward == 0.0
    assert info["outcome"] is sim.Outcome.INVALID and info["action"] is None
    assert info["error"].startswith("MalformedAction")
    assert env.observation_space.contains(obs)


def test_make_imports_the_module_itself():
    env = gym.make("asciivla.env:asciivla/Manip-Narrow-v0")
    _, info = env.reset(seed=2)
    assert info["regime"] == "narrow"


def test_prompt_of_a_profile_that_reads_earlier_rasters_takes_them_from_the_caller():
    """A profile that reads the episode's earlier rasters (the shipped slots-facts reads them for its
    Events and Holding lines): `env.prompt`
    builds it from the observations the caller kept, as eval builds it in process, and refuses without."""
    from asciivla.acting import prompts
    from asciivla.env import prompt

    env = gym.make("asciivla/Manip-Simple-v0", split="val")
    for seed in range(40):  # a scene whose teacher episode finishes a first clause before the last step
        obs, info = env.reset(seed=seed)
        if len(info["scene"].plan) >= 2:
            break
    teacher, rasters, nexts, done = TeacherPolicy(), [], [], False
    while not done:
        msgs = prompt(obs, "actions", "slots-facts", earlier_rasters=rasters)
        assert msgs == prompts.messages(obs["instruction"], obs["ascii"], "actions", tuple(obs["actions"].split()),
                                        tuple(rasters), "slots-facts")
        nexts.append(next(ln for ln in msgs[-1]["content"].split("\n") if ln.startswith("Events: ")))
        a = teacher.act([Observation(obs["instruction"], obs["ascii"], scene=info["scene"], state=info["state"])])[0]
        rasters.append(obs["ascii"])
        obs, _, term, trunc, info = env.step(a)
        done = term or trunc
    first = info["scene"].plan[0]
    said = f"at {first.target} target" if first.kind == "visit" else f"put {first.obj} on {first.target} target"
    assert nexts[0] == "Events: none" and nexts[-1].startswith(f"Events: {said}"), nexts
    with pytest.raises(ValueError, match="earlier_rasters"):
        prompt(obs, "actions", "slots-facts")
    with pytest.raises(ValueError, match="one per previous action"):
        prompt(obs, "actions", "slots-facts", earlier_rasters=rasters[:-1])
