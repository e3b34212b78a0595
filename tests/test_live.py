"""The live terminal view: in-place redraw on a TTY, plain sequential frames elsewhere, --no-color."""

import io

from asciivla.acting.rollout import run_episodes
from asciivla.evaluation.evaluate import episode_specs
from asciivla.evaluation.live import HOME_CLEAR, LiveView
from asciivla.policies import load_policy


class FakeTTY(io.StringIO):
    def isatty(self):
        return True


def _episode(policy="teacher", regime="simple"):
    return run_episodes(load_policy(policy), episode_specs("test", 1, (regime,)))[0]


def test_non_tty_prints_plain_sequential_frames():
    log = _episode()
    buf = io.StringIO()
    LiveView(buf).show_episode(log)
    out = buf.getvalue()
    assert "\x1b[" not in out  # no colours, no cursor control in a pipe
    assert out.count(" frame ") == len(log.steps) + 1
    assert log.scene.instruction in out
    assert log.steps[0].raster in out
    for s in log.steps:
        assert s.raw in out and s.action in out
    assert "SUCCESS" in out


def test_tty_redraws_in_place_with_colour():
    log = _episode()
    buf = FakeTTY()
    view = LiveView(buf)
    assert view.color and view.in_place
    view.show_episode(log)
    out = buf.getvalue()
    assert out.count(HOME_CLEAR) == len(log.steps) + 1
    assert "\x1b[97;1m@" in out  # the gripper in bold white


def test_no_color_on_a_tty_keeps_redraw_but_drops_colours():
    buf = FakeTTY()
    view = LiveView(buf, no_color=True)
    view.update("@@ R\n#  G", "go to the red target", 0, "MOVE(1,2)", "MOVE(1,2)", "running")
    out = buf.getvalue()
    assert out.startswith(HOME_CLEAR)
    assert "\x1b[9" not in out and "\x1b[0m" not in out
    assert "@@ R" in out and "MOVE(1,2)" in out


def test_invalid_output_is_shown_not_raised():
    log = _episode()
    buf = io.StringIO()
    LiveView(buf).update(log.steps[0].raster, "x", 3, "go left please", None, "invalid", error="MalformedAction: nope")
    out = buf.getvalue()
    assert "INVALID (MalformedAction: nope)" in out and "'go left please'" in out and "INVALID" in out.split("outcome:")[1]
