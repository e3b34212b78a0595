"""One prompt for one state: data generation, training, eval rollouts, serving, play and deploy all
build it with `prompts.messages` and the history with `prompts.history_entry`, byte for byte."""

from __future__ import annotations

import pytest

from asciivla.acting import prompts
from asciivla.acting.policy import TeacherPolicy
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.core.scenes import generate_scene

SEED, REGIME = 8, "simple"  # a pick-and-place episode of several steps


class Recorder:
    """Acts like the wrapped policy, but writes its outputs with stray (still valid) whitespace and
    records every observation it gets."""

    name = "recorder"

    def __init__(self, inner):
        self.inner, self.seen = inner, []

    def act(self, batch):
        self.seen += list(batch)
        return [" " + a.replace(",", " , ").replace("(", "( ") + "\t" for a in self.inner.act(batch)]


def _rollout():
    rec = Recorder(TeacherPolicy())
    log = run_episodes(rec, [EpisodeSpec(REGIME, SEED)])[0]
    assert log.success and len(log.steps) >= 4
    return log, rec.seen


def test_history_entry_is_canonical():
    assert prompts.history_entry(" MOVE( 3, 4 ) ") == "MOVE(3,4)"
    assert prompts.history_entry("GRIP( PICK)\t") == "GRIP(PICK)"
    assert prompts.history_entry("  no idea ") == "no idea" and prompts.history_entry(None) == ""


@pytest.mark.parametrize("profile", prompts.PROFILES)
def test_rollout_data_training_and_serving_prompts_agree(profile, tmp_path):
    pytest.importorskip("pyarrow")
    from asciivla.data import dataset

    log, seen = _rollout()
    assert [ob.actions for ob in seen] == [s.actions_before for s in log.steps]
    assert all(a == a.strip() and a.isupper() for ob in seen for a in ob.actions)  # canonical history
    rollout = [prompts.messages(ob.instruction, ob.ascii, "actions", ob.actions, ob.frames, profile=profile)
               for ob in seen]

    # data generation writes the paper prompt; the training engine rebuilds any profile from its fields
    dataset.write_dataset(tmp_path, [log], rgb=False)
    if profile == "paper":
        assert [r["prompt"] for r in dataset.read_records(tmp_path)] == rollout
    pytest.importorskip("torch")
    from asciivla.training import fast

    stored = fast.read_rows([tmp_path])
    rebuilt = [prompts.messages(r["obs"].instruction, r["obs"].ascii, "actions", r["obs"].actions, r["obs"].frames,
                                profile=profile) for r in stored]
    assert rebuilt == rollout

    # serving: the OpenAI client policy sends exactly the in-process prompt
    pytest.importorskip("openai")
    from asciivla.policies.openai_api import OpenAIPolicy

    client = OpenAIPolicy("http://127.0.0.1:9", profile=profile)
    assert [client.messages(ob) for ob in seen] == rollout

    # the Gymnasium environment, fed the same raw outputs, shows the same history and raster
    from asciivla import env as env_mod

    e = env_mod.ManipEnv(regime=REGIME, split="train")
    obs, _ = e.reset(options={"scene_seed": SEED})
    if profile in prompts.EARLIER_RASTERS:  # the observation dict has no earlier rasters: refused, not guessed
        with pytest.raises(ValueError, match="earlier rasters"):
            env_mod.prompt(obs, "actions", profile)
        return
    got = []
    for s in log.steps:
        assert e.observation_space.contains(obs)
        got.append(env_mod.prompt(obs, "actions", profile))
        obs, *_ = e.step(s.raw)
    assert got == rollout


@pytest.mark.parametrize("history", ["frames:2", "frames:1"])
def test_frames_dataset_trains_with_the_earlier_rasters_of_the_rollout(history, tmp_path):
    """The fast engine rebuilds a frames:K prompt from the dataset's columns, earlier rasters included,
    byte for byte as the rollout showed it (a prompt parsed back from text would have lost them)."""
    pytest.importorskip("pyarrow")
    pytest.importorskip("torch")
    from asciivla.data import dataset
    from asciivla.training import fast

    log, seen = _rollout()
    rollout = [prompts.messages(ob.instruction, ob.ascii, history, ob.actions, ob.frames, profile="paper")
               for ob in seen]
    assert sum("Earlier image" in m[-1]["content"] for m in rollout) >= 3  # the earlier rasters are shown
    dataset.write_dataset(tmp_path, [log], history=history, rgb=False)
    assert [r["prompt"] for r in dataset.read_records(tmp_path)] == rollout
    stored = fast.read_rows([tmp_path])
    assert [r["action"] for r in stored] == [s.action for s in log.steps]
    for profile in ("paper", "ways"):
        rebuilt = [prompts.messages(r["obs"].instruction, r["obs"].ascii, history, r["obs"].actions,
                                    r["obs"].frames, profile=profile) for r in stored]
        assert rebuilt == [prompts.messages(ob.instruction, ob.ascii, history, ob.actions, ob.frames, profile=profile)
                           for ob in seen]


def test_an_episode_with_a_missing_step_is_refused(tmp_path):
    pytest.importorskip("pyarrow")
    pytest.importorskip("torch")
    from asciivla.data import dataset
    from asciivla.training import fast

    log, _ = _rollout()
    del log.steps[2]
    dataset.write_dataset(tmp_path, [log], rgb=False)
    with pytest.raises(ValueError, match="cannot be rebuilt"):
        fast.read_rows([tmp_path])


def test_play_and_deploy_histories_match_the_rollout(tmp_path):
    log, seen = _rollout()
    from asciivla.apps.play import PlaySession

    play = PlaySession(SEED, REGIME)
    for s in log.steps:
        play.act(s.raw)
    assert [s.actions_before for s in play.episode_log().steps] == [s.actions_before for s in log.steps]
    assert [s.raster for s in play.episode_log().steps] == [s.raster for s in log.steps]

    pytest.importorskip("cv2")
    import yaml

    from asciivla.real.camera import SyntheticCamera
    from asciivla.real.deploy import DeployConfig, run_deploy
    from asciivla.real.robot import SimRobot
    from asciivla.real.synthetic import SyntheticRig

    SyntheticRig(seed=SEED).true_parallax().save(tmp_path / "parallax.json")
    (tmp_path / "real.yaml").write_text(yaml.safe_dump({"format_version": 1, "parallax": "parallax.json"}))
    cfg = DeployConfig(camera="synthetic", robot="sim", policy="teacher", config=tmp_path / "real.yaml",
                       log_dir=tmp_path / "run", seed=SEED, regime=REGIME)
    robot = SimRobot(generate_scene(SEED, REGIME))
    rec = Recorder(TeacherPolicy())
    res = run_deploy(cfg, camera=SyntheticCamera(robot, seed=SEED), robot=robot, policy=rec, log=lambda *_: None)
    assert res.outcome == "success"
    # the camera's raster is perceived (not the simulator's), but the history is built the same way
    n = min(len(rec.seen), len(seen))
    assert [ob.actions for ob in rec.seen[:n]] == [ob.actions for ob in seen[:n]]
