"""`asciivla play` under SDL's dummy video driver: scripted clicks and keys drive a whole episode."""

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
pygame = pytest.importorskip("pygame")

from asciivla.apps.play import KEY_ACTIONS, PlaySession, compose, run_window  # noqa: E402
from asciivla.core import dsl, sim  # noqa: E402
from asciivla.core.scene import grid_to_px  # noqa: E402
from asciivla.core.teacher import Teacher  # noqa: E402
from asciivla.evaluation.evaluate import episode_specs  # noqa: E402

SCALE = 0.25


def _teacher_actions(scene):
    t, st, out = Teacher(scene), sim.initial_state(scene), []
    while not st.done:
        a = t.act(st)
        out.append(a)
        st, _ = sim.step(scene, st, a)
    return out


def _events(actions, frame_w, on_ascii=False):
    key_of = {v: k for k, v in KEY_ACTIONS.items()}
    evs = []
    for a in actions:
        act = dsl.parse(a)
        if isinstance(act, dsl.Move):
            x, y = grid_to_px(act.x, act.y)
            pos = (int(x * SCALE) + (frame_w if on_ascii else 0), int(y * SCALE))
            evs.append(pygame.event.Event(pygame.MOUSEBUTTONDOWN, pos=pos, button=1))
        else:
            evs.append(pygame.event.Event(pygame.KEYDOWN, key=getattr(pygame, f"K_{key_of[a]}")))
    return evs


def _key(name):
    return pygame.event.Event(pygame.KEYDOWN, key=getattr(pygame, f"K_{name}"))


@pytest.mark.parametrize("on_ascii", [False, True])
def test_scripted_teacher_episode_succeeds_and_saves(tmp_path, on_ascii):
    spec = episode_specs("train", 1, ("simple",))[0]
    s = PlaySession(spec.seed, spec.regime)
    actions = _teacher_actions(s.scene)
    frame_w = int(1920 * SCALE)
    evs = [_key("h")] + _events(actions, frame_w, on_ascii) + [_key("s"), _key("q")]
    saved = run_window(s, tmp_path, scale=SCALE, scripted=evs, max_frames=len(evs) + 20, fps=1000)
    assert s.state.outcome is sim.Outcome.SUCCESS
    assert [st.action for st in s.log.steps] == actions
    assert len(saved) == 1
    from asciivla.data import dataset

    table = list(dataset.read_records(saved[0]))
    assert [r["completion"][0]["content"] for r in table] == actions
    assert table[0]["prompt"][1]["content"].startswith(f"Instruction: {s.scene.instruction}")
    assert table[0]["ascii"] in table[0]["prompt"][1]["content"]


def test_keys_declare_unreachable_and_restart(tmp_path):
    spec = episode_specs("train", 1, ("blocked",))[0]
    s = PlaySession(spec.seed, spec.regime)
    saved = run_window(s, tmp_path, scale=SCALE, scripted=[_key("b")], max_frames=5, fps=1000)
    assert s.state.outcome is sim.Outcome.UNREACHABLE and sim.is_success(s.scene, s.state) and not saved
    assert "SUCCESS" in s.message
    assert s.act("GRIP(PICK)") is None  # the episode is over
    run_window(s, tmp_path, scale=SCALE, scripted=[_key("r"), _key("s")], max_frames=5, fps=1000)
    assert s.state.t == 0 and "not saved" in s.message  # nothing to save after a restart


def test_window_image_has_frame_raster_and_text():
    spec = episode_specs("train", 1, ("simple",))[0]
    s = PlaySession(spec.seed, spec.regime)
    img = compose(s, SCALE)
    assert img.shape[1] == 2 * int(1920 * SCALE) and img.shape[0] >= int(1080 * SCALE) + 100
    assert img[: int(1080 * SCALE), : int(1920 * SCALE)].std() > 5
