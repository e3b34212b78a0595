"""The ASCII-space safety shield: detours around walls, stops at sealed targets, decisions from the raster alone."""

import json
import math
from dataclasses import replace

import pytest

from asciivla.acting.policy import RandomPolicy, TeacherPolicy
from asciivla.acting.rollout import run_episodes
from asciivla.core import dsl, render, sim
from asciivla.core.scene import Obstacle, grid_to_px
from asciivla.core.scenes import generate_scene
from asciivla.core.shield import RasterMap, Shield
from asciivla.evaluation.evaluate import cli_main as eval_main
from asciivla.evaluation.evaluate import compute_metrics, episode_record, episode_specs
from asciivla.evaluation.replay import resimulate

DARK = (45, 45, 50)
START = (500.0, 540.0)
GOAL = "MOVE(140,54)"  # (1405, 545): straight across the workspace from START


def scene_with(*obstacles, gripper=START):
    """A bare scene (no objects, no targets, nothing that could hide an obstacle cell) and its state."""
    s = replace(generate_scene(0, "simple"), obstacles=obstacles, objects=(), targets=())
    return s, replace(sim.initial_state(s), gripper=gripper)


def raster(scene, state):
    return render.encode_scene(scene, state)


def drive(scene, state, proposal, shield, steps=10):
    """Propose the same move again and again through the shield; returns the final state and decisions."""
    mv = dsl.parse(proposal)
    decisions = []
    for _ in range(steps):
        d = shield.decide(raster(scene, state), proposal)
        decisions.append(d)
        if d.kind == "stop":
            state, _ = sim.stop(scene, state)
            break
        state, res = sim.step(scene, state, d.executed)
        assert res.event is sim.Event.MOVED, f"{d} ended in {res.event}"
        if state.gripper == grid_to_px(mv.x, mv.y):
            break
    return state, decisions


WALL = Obstacle("rect", 960.0, 540.0, 40.0, 700.0, DARK)  # x 940..980, y 190..890: open above and below


def test_a_wall_between_gripper_and_target_gives_a_detour_not_a_collision():
    scene, st = scene_with(WALL)
    assert sim.swept_collides(scene, st.gripper, grid_to_px(140, 54), scene.gripper.radius), "the straight move must collide"
    d = Shield().decide(raster(scene, st), GOAL)
    assert d.kind == "detour" and d.proposed == GOAL and d.executed != GOAL
    end, decisions = drive(scene, st, GOAL, Shield())
    assert end.outcome is sim.Outcome.RUNNING and end.gripper == grid_to_px(140, 54)
    assert decisions[-1].kind in ("pass", "detour") and len(decisions) >= 2


def test_a_grip_right_after_a_short_detour_waits_until_the_move_arrives():
    scene, st = scene_with(WALL)
    first = Shield().decide(raster(scene, st), GOAL)
    assert first.kind == "detour" and first.heading == GOAL  # the waypoint is short of the target
    st, _ = sim.step(scene, st, first.executed)
    ras = raster(scene, st)
    # without the detour before it (or after a pass) a GRIP passes as it came
    assert Shield().decide(ras, "GRIP(PICK)").kind == "pass"
    assert Shield().decide(ras, "GRIP(PICK)", Shield().decide(ras, "MOVE(30,80)")).kind == "pass"
    prev, deferred = first, 0
    for _ in range(10):  # the policy grips again and again: the shield moves on to GOAL first
        d = Shield().decide(raster(scene, st), "GRIP(PICK)", prev)
        if d.kind == "pass":
            break
        assert d.kind == "detour" and d.proposed == "GRIP(PICK)" and d.executed.startswith("MOVE(")
        assert "deferred" in d.reason and d.record()["proposed"] == "GRIP(PICK)"
        st, res = sim.step(scene, st, d.executed)
        assert res.event is sim.Event.MOVED
        prev, deferred = d, deferred + 1
    assert deferred >= 1 and d.kind == "pass" and d.executed == "GRIP(PICK)"
    assert st.gripper == grid_to_px(140, 54) and prev.heading is None  # arrived, and only then the grip


def test_a_rollout_defers_the_grip_and_its_history_shows_what_ran():
    from asciivla.acting.observation import observe_scene
    from asciivla.acting.rollout import EpisodeLog, EpisodeSpec, _step

    scene, st = scene_with(WALL)
    log, shield = EpisodeLog(EpisodeSpec("simple", 0), scene), Shield()
    for raw in (GOAL, "GRIP(PICK)"):
        st = _step(log, st, observe_scene(scene, st, log.steps), raw, None, shield)
    first, second = log.steps
    assert first.shield.kind == "detour" and second.shield.kind == "detour" and "deferred" in second.shield.reason
    assert second.raw == "GRIP(PICK)" and second.event == "moved" and second.action == second.shield.executed
    assert tuple(observe_scene(scene, st, log.steps).actions) == (first.action, second.action)


def test_a_clear_move_passes_unchanged_and_non_moves_pass_through():
    scene, st = scene_with(WALL)
    ras = raster(scene, st)
    d = Shield().decide(ras, "MOVE(30,80)")  # down-left, away from the wall
    assert (d.kind, d.executed) == ("pass", "MOVE(30,80)")
    for text in ("GRIP(PICK)", "GRIP(DROP)", "UNREACHABLE(BLOCKED)"):
        assert (Shield().decide(ras, text).kind, Shield().decide(ras, text).executed) == ("pass", text)
    bad = Shield().decide(ras, "MOVE(500,3)")  # out of range: the simulator records it as invalid
    assert bad.kind == "pass" and bad.executed == "MOVE(500,3)"


def test_a_sealed_target_gives_a_shield_stop():
    ring = Obstacle("arc", 1405.0, 545.0, 200.0, 150.0, DARK)  # a full ring around the target cell
    scene, st = scene_with(ring)
    d = Shield().decide(raster(scene, st), GOAL)
    assert d.kind == "stop" and d.executed is None and "path" in d.reason
    st2, res = sim.stop(scene, st)
    assert st2.outcome is sim.Outcome.SHIELD_STOP and st2.gripper == st.gripper and res.event is sim.Event.STOPPED
    assert not res.success


def test_a_target_inside_an_obstacle_gives_a_shield_stop():
    scene, st = scene_with(WALL)
    d = Shield().decide(raster(scene, st), "MOVE(96,54)")  # the wall's own cells
    assert d.kind == "stop" and "within" in d.reason


def test_decisions_depend_only_on_the_raster(monkeypatch):
    # Scene B's wall is 3 px off scene A's and 2 px thinner: other hidden geometry, the same raster.
    other = Obstacle("rect", 962.0, 541.0, 38.0, 698.0, DARK)
    a, sa = scene_with(WALL)
    b, sb = scene_with(other)
    ra, rb = raster(a, sa), raster(b, sb)
    assert ra == rb and a.obstacle_union.symmetric_difference(b.obstacle_union).area > 1000
    # and no privileged geometry may be read while deciding
    def privileged(*_a, **_k):
        raise AssertionError("the shield read the simulator's geometry")

    monkeypatch.setattr(sim, "swept_collides", privileged)
    monkeypatch.setattr(sim, "swept_collides_many", privileged)
    monkeypatch.setattr("asciivla.core.planner.CSpace.of", privileged)
    for text in (GOAL, "MOVE(30,80)", "MOVE(96,54)", "MOVE(140,10)"):
        assert Shield().decide(ra, text) == Shield().decide(rb, text)


@pytest.mark.parametrize("xy", [(963.4, 540.2), (5.0, 5.0), (1915.0, 1075.0), (15.0, 540.0), (800.0, 1075.0)])
def test_gripper_is_found_from_the_raster(xy):
    scene, st = scene_with(gripper=xy)
    g = RasterMap.of(raster(scene, st)).gripper
    assert g is not None and math.dist(g, xy) <= 4.0, (g, xy)


def test_no_gripper_in_the_raster_is_a_stop():
    scene, st = scene_with(WALL)
    ras = raster(scene, st).replace("@", " ")
    assert Shield().decide(ras, GOAL).kind == "stop"


def shielded_random(n=6):
    return run_episodes(RandomPolicy(0), episode_specs("test", n, ("complex",)), shield=Shield())


def test_history_shows_what_ran_and_metrics_replays_count_the_shield():
    logs = shielded_random()
    detours = [(e, i) for e in logs for i, s in enumerate(e.steps) if s.shield.kind == "detour" and i + 1 < len(e.steps)]
    assert detours, "no detour in these episodes: pick other seeds"
    for e, i in detours:
        s = e.steps[i]
        assert s.action == s.shield.executed != dsl.format_action(dsl.parse(s.raw))
        assert e.observations()[i + 1].actions[i] == s.shield.executed  # the prompt shows the waypoint, not the raw MOVE
    m = compute_metrics(logs)
    assert m["shield.detours"] == sum(e.n_detours for e in logs) > 0
    assert m["shield.stops"] == sum(e.outcome == "shield_stop" for e in logs)
    assert "shield.detours" not in compute_metrics(run_episodes(RandomPolicy(0), episode_specs("test", 2, ("complex",))))
    stops = [e for e in logs if e.outcome == "shield_stop"]
    assert stops, "no shield stop in these episodes: pick other seeds"
    for e in stops:  # the stop ends the episode in place of a valid MOVE, and is no invalid output
        last = e.steps[-1]
        assert (last.shield.kind, last.event, last.action, last.error) == ("stop", "stopped", None, None)
        assert isinstance(dsl.try_parse(last.raw)[0], dsl.Move)
        assert e.n_invalid == sum(s.error is not None for s in e.steps)
    steps = [s for e in logs for s in e.steps]
    assert m["invalid_action_rate"] == 100.0 * sum(s.error is not None for s in steps) / len(steps)
    for e in logs:  # replays re-simulate the executed actions
        rec = json.loads(json.dumps(episode_record(e)))
        rep = resimulate(rec, with_teacher=False)
        assert rep.outcome == e.outcome and rep.states[-1].gripper == e.final.gripper


class _MoveThenGrip:
    """Proposes one long MOVE across the workspace, then GRIP(PICK) at every later step."""

    def act(self, batch):
        return ["MOVE(180,100)" if not ob.actions else "GRIP(PICK)" for ob in batch]


def test_deferred_grips_are_counted_apart_and_replay():
    from asciivla.evaluation.replay import draw_frame

    logs = run_episodes(_MoveThenGrip(), episode_specs("test", 8, ("complex",)), shield=Shield())
    deferred = [(e, i) for e in logs for i, s in enumerate(e.steps)
                if s.shield.kind == "detour" and s.raw == "GRIP(PICK)"]
    assert deferred, "no GRIP deferred in these episodes: pick other seeds"
    for e, i in deferred:  # each runs a MOVE, right after a detour that stopped short of MOVE(180,100)
        assert e.steps[i].action.startswith("MOVE(") and e.steps[i - 1].shield.heading == "MOVE(180,100)"
    m = compute_metrics(logs)
    assert m["shield.deferred"] == len(deferred)
    assert m["shield.detours"] == sum(e.n_detours for e in logs) == sum(
        1 for e in logs for s in e.steps if s.shield.kind == "detour" and s.raw.startswith("MOVE("))
    for e in {id(e): e for e, _ in deferred}.values():
        rep = resimulate(json.loads(json.dumps(episode_record(e))), with_teacher=False)
        assert rep.outcome == e.outcome
        for i in range(len(e.steps)):
            assert draw_frame(rep, i).ndim == 3  # a deferred GRIP has no proposed destination to draw


def test_a_shielded_dagger_rollout_trains_with_the_history_it_saw(tmp_path):
    pytest.importorskip("pyarrow")
    from asciivla.data import dataset

    logs = run_episodes(_MoveThenGrip(), episode_specs("train", 8, ("complex",)), shield=Shield(), label_with_teacher=True)
    assert any(s.shield.kind == "detour" and s.raw == "GRIP(PICK)" for e in logs for s in e.steps)
    dataset.write_dataset(tmp_path, logs, rgb=False)
    from asciivla.acting import prompts

    stored = list(dataset.read_records(tmp_path, ["step", "policy_action", "prompt"]))
    seen = [ob for e in logs for ob in e.observations()]
    steps = [s for e in logs for s in e.steps]
    assert [r["prompt"] for r in stored] == [prompts.messages(ob.instruction, ob.ascii, "actions", ob.actions) for ob in seen]
    # where the shield replaced the output, the row keeps what ran: a deferred GRIP's row holds its MOVE
    assert [r["policy_action"] for r in stored] == [s.shield.executed if s.shield.kind == "detour" else s.raw for s in steps]
    assert any(s.raw == "GRIP(PICK)" and r["policy_action"].startswith("MOVE(") for r, s in zip(stored, steps))
    pytest.importorskip("torch")
    from asciivla.training import fast

    rebuilt = fast.read_rows([tmp_path])  # the training engine's own history, from policy_action
    assert [r["obs"].actions for r in rebuilt] == [ob.actions for ob in seen]


def test_shielded_random_policy_does_not_collide():
    logs = shielded_random(10)
    assert not [e.spec for e in logs if e.outcome == "collision"]


def test_teacher_keeps_every_success_under_the_shield():
    specs = episode_specs("test", 10, ("simple", "complex"))
    logs = run_episodes(TeacherPolicy(), specs, shield=Shield())
    assert [e.spec for e in logs if not e.success] == []


def test_eval_cli_reports_shielded_results_under_their_own_name(tmp_path):
    out = tmp_path / "ev"
    assert eval_main(["--policy", "random", "--shield", "--episodes-per-regime", "2", "--regimes", "complex",
                      "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["policy"] == "random+shield" and "shield.detours" in m
    assert "random+shield" in (out / "metrics.md").read_text()
    rec = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert all("shield" in s for s in rec["steps"])


def test_what_runs_is_the_one_rule_for_sim_and_robot():
    from asciivla.core.shield import what_runs

    assert what_runs(" MOVE(3,4) ", None, None) == " MOVE(3,4) "  # no shield: the output as given
    assert what_runs("MOVE(3,4)", "pass", "MOVE(3,4)") == "MOVE(3,4)"
    assert what_runs("MOVE(3,4)", "detour", "MOVE(9,9)") == "MOVE(9,9)"
    assert what_runs("MOVE(3,4)", "stop", None) is None
    with pytest.raises(ValueError, match="waypoint"):
        what_runs("MOVE(3,4)", "detour", None)


@pytest.mark.parametrize("seed, ran, move", [(2000000025, ("MOVE(116,40)", "GRIP(PICK)"), "MOVE(148,41)"),
                                             (2000000040, ("MOVE(101,45)", "MOVE(108,53)"), "MOVE(113,66)")])
def test_on_a_perceived_raster_the_wider_margin_turns_a_grazing_move_into_a_clear_detour(seed, ran, move):
    """Two states of increment 22's camera eval (test, complex) where the MOVE grazed an obstacle by 1-3 px
    that the perceived raster's squares did not cover: the raster shield passes it, the perceived-raster
    shield detours to a waypoint that clears the true obstacle."""
    pytest.importorskip("cv2")
    from asciivla.real.camera_eval import SyntheticEpisodeCamera

    scene = generate_scene(seed, "complex")
    cam = SyntheticEpisodeCamera(seed, scene)
    state, grip = sim.initial_state(scene), None
    for act in ran:
        cam.raster(state, grip)
        state, _ = sim.step(scene, state, act)
        grip = act[5:-1] if act.startswith("GRIP") else None
    perceived = cam.raster(state, grip)
    assert sim.step(scene, state, move)[1].outcome == sim.Outcome.COLLISION
    assert Shield().decide(perceived, move).kind == "pass"
    wide = Shield.perceived().decide(perceived, move)
    assert wide.kind == "detour" and sim.step(scene, state, wide.executed)[1].outcome != sim.Outcome.COLLISION
