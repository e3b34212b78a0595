"""Episode replays: exact re-simulation from episodes.jsonl, the teacher's path, divergence, GIF/MP4 output."""

import json

import imageio.v3 as iio
import numpy as np
import pytest

from asciivla.acting.rollout import run_episodes
from asciivla.evaluation import replay
from asciivla.evaluation.evaluate import episode_specs, write_results
from asciivla.policies import load_policy


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = {}
    for name in ("teacher", "random"):
        d = tmp_path_factory.mktemp(name)
        write_results(d, run_episodes(load_policy(name), episode_specs("test", 2)), name)
        out[name] = replay.read_jsonl(d / "episodes.jsonl")
    return out


def test_resimulation_reproduces_the_recorded_outcome(runs):
    for recs in runs.values():
        for r in recs:
            rep = replay.resimulate(r)
            assert rep.outcome == r["outcome"] and rep.success == r["success"]
            assert len(rep.states) == r["n_steps"] + 1


def test_resimulation_rejects_a_record_that_does_not_match(runs):
    r = json.loads(json.dumps(runs["teacher"][0]))
    r["steps"][1]["gripper"] = [5.0, 5.0]
    with pytest.raises(ValueError, match="re-simulates"):
        replay.resimulate(r)


def test_teacher_never_diverges_and_random_does(runs):
    assert all(replay.resimulate(r).divergence is None for r in runs["teacher"])
    divs = [replay.resimulate(r).divergence for r in runs["random"]]
    assert all(d is not None for d in divs)  # random MOVEs essentially never hit the teacher's exact cell
    r = runs["random"][0]
    rep = replay.resimulate(r)
    k = rep.divergence
    assert rep.actions[k] != rep.teacher_actions[k]
    assert all(a == b for a, b in zip(rep.actions[:k], rep.teacher_actions[:k]))


def test_teacher_path_ends_where_the_teacher_episode_ends(runs):
    r = runs["teacher"][0]
    rep = replay.resimulate(r)
    assert rep.teacher_path[0] == rep.states[0].gripper
    assert rep.teacher_path[-1] == rep.states[-1].gripper


def test_ascii_image_is_the_frame_shape_and_coloured(runs):
    rep = replay.resimulate(runs["teacher"][0])
    from asciivla.core.render import encode_scene

    img = replay.ascii_image(encode_scene(rep.scene, rep.states[0]), cell=5)
    assert img.shape == (54 * 5, 96 * 5, 3)
    red = (img[..., 0] > 200) & (img[..., 1] < 120)
    assert red.sum() > 10  # the red entities' characters are drawn in red


def test_frame_has_rgb_ascii_and_text_side_by_side(runs):
    rep = replay.resimulate(runs["random"][0])
    f = replay.draw_frame(rep, 0, scale=0.25)
    assert f.shape[1] == 480 + 480 and f.shape[0] > 270
    # The policy path (orange) or its next move is drawn over the frame once the gripper moved.
    last = replay.draw_frame(rep, len(rep.raws), scale=0.25)[:270, :480]
    orange = (last[..., 0] > 230) & (np.abs(last[..., 1].astype(int) - 150) < 30) & (last[..., 2] < 60)
    a, b = rep.states[0].gripper, rep.states[1].gripper
    assert a != b, "the random episode's first move must move the gripper: pick another episode"
    assert orange.sum() > 20
    x, y = (round((a[0] + b[0]) / 2 * 0.25), round((a[1] + b[1]) / 2 * 0.25))  # the path's first segment
    assert orange[y - 2:y + 3, x - 2:x + 3].any(), (a, b)
    cyan = (last[..., 0] < 40) & (last[..., 1] > 200) & (last[..., 2] > 230)
    assert cyan.sum() > 5  # the teacher's path (its start point at least)


@pytest.mark.parametrize("ext", ["gif", "mp4"])
def test_write_replay(runs, tmp_path, ext):
    r = runs["teacher"][2]
    path = tmp_path / f"ep.{ext}"
    rep = replay.write_replay(r, path, scale=0.2)
    assert path.stat().st_size > 1000
    if ext == "gif":
        frames = iio.imread(path, index=None)
        assert frames.shape[0] == len(rep.raws) + 1
        assert frames[0].std() > 10 and not np.array_equal(frames[0], frames[-1])


def test_replay_cli(runs, tmp_path):
    from asciivla.evaluation.replay import cli_main as replay_main

    d = tmp_path / "run"
    d.mkdir()
    with open(d / "episodes.jsonl", "w") as f:
        for r in runs["random"][:3]:
            f.write(json.dumps(r) + "\n")
    assert replay_main([str(d), "--episodes", "2", "--scale", "0.2"]) == 0
    gifs = sorted((d / "replays").glob("*.gif"))
    assert len(gifs) == 2 and all(g.stat().st_size > 1000 for g in gifs)
    assert replay_main([str(tmp_path / "nope")]) == 2
