"""The progress guard (acting/guard.py): no MOVE twice from the same place, read from the raster."""

from __future__ import annotations

from asciivla.acting.guard import EpisodeGuard
from asciivla.acting.rollout import EpisodeSpec, run_episodes
from asciivla.core.scene import px_to_grid
from asciivla.core.splits import split_seed


class Stuck:
    """Always MOVEs to where the gripper already is: nothing ever changes (a loop to the step limit)."""

    name = "stuck"

    def __init__(self, with_alternatives: bool):
        self.calls = []
        if not with_alternatives:
            self.alternatives = None

    def act(self, batch):
        return ["MOVE({},{})".format(*px_to_grid(*ob.state.gripper)) for ob in batch]

    def alternatives(self, batch, avoid, accept):  # noqa: F811 - replaced by None above where not offered
        self.calls.append([list(a) for a in avoid])
        out = []
        for a, ok in zip(avoid, accept):
            x, y = map(int, a[0][5:-1].split(","))
            # the model's candidates, best first: a grip, a cell away, then four cells away
            out.append(next((c for c in ("GRIP(PICK)", f"MOVE({x + 1},{y})", f"MOVE({x},{min(y + 5, 107)})") if ok(c)), None))
        return out


def _spec():
    return EpisodeSpec("simple", split_seed("val", 3))


def test_a_repeated_move_from_the_same_place_is_replaced():
    policy = Stuck(with_alternatives=True)
    log = run_episodes(policy, [_spec()], guard=True)[0]
    first, second = log.steps[0], log.steps[1]
    assert first.guard is None  # the first proposal from a place is never replaced
    assert second.guard is not None
    assert second.guard.proposed == first.raw and second.raw == second.guard.chosen != first.raw
    x, y = map(int, first.raw[5:-1].split(","))
    assert second.guard.chosen == f"MOVE({x},{min(y + 5, 107)})"  # neither the grip nor the move a cell away
    assert second.action == second.guard.chosen  # what ran, and what the next prompt's history shows
    assert policy.calls[0] == [[first.raw]]
    assert log.n_guarded >= 1


def test_without_the_guard_or_alternatives_the_loop_runs_to_the_limit():
    for policy, guard in ((Stuck(with_alternatives=True), False), (Stuck(with_alternatives=False), True)):
        log = run_episodes(policy, [_spec()], guard=guard)[0]
        assert log.outcome == "timeout" and log.n_guarded == 0
        assert len({s.raw for s in log.steps}) == 1


def test_the_place_is_the_gripper_cell_and_the_grips_done():
    from asciivla.acting.observation import observe_scene
    from asciivla.core import sim
    from asciivla.core.scenes import generate_scene

    scene = generate_scene(split_seed("val", 3), "simple")
    st = sim.initial_state(scene)
    ob = observe_scene(scene, st, [])
    g = EpisodeGuard()
    x, y, grips = g.place(ob.ascii, ())
    assert (x, y) == (int(st.gripper[0] // 20), int(st.gripper[1] // 20)) and grips == 0
    assert g.place(ob.ascii, ("GRIP(PICK)", "MOVE(3,4)"))[2] == 1
    assert g.repeated(ob.ascii, (), "MOVE(5,5)") is None
    assert g.repeated(ob.ascii, (), "GRIP(PICK)") is None  # grips are never guarded
    assert g.repeated(ob.ascii, (), "MOVE(5,5)") == ((x, y, 0), ["MOVE(5,5)"])
    assert g.repeated(ob.ascii, ("GRIP(PICK)",), "MOVE(5,5)") is None  # after a grip it is another place


def test_a_replacement_is_a_move_away_from_the_gripper_and_the_tried_targets():
    from asciivla.acting.observation import observe_scene
    from asciivla.core import sim
    from asciivla.core.scenes import generate_scene

    scene = generate_scene(split_seed("val", 3), "simple")
    st = sim.initial_state(scene)
    ob = observe_scene(scene, st, [])
    x, y = px_to_grid(*st.gripper)
    ok = EpisodeGuard.acceptable(ob.ascii, [f"MOVE({x + 20},{y})"])
    assert not ok("GRIP(PICK)") and not ok("UNREACHABLE(BLOCKED)")
    assert not ok(f"MOVE({x + 1},{y})")  # the gripper is there already
    assert not ok(f"MOVE({x + 21},{y})")  # next to a target tried from here
    assert ok(f"MOVE({x + 10},{y})") and ok(f"MOVE({x},{min(y + 10, 107)})")


def test_the_search_is_bounded_and_then_the_episode_stops_without_motion():
    """A controller that never stops repeating itself gets MAX_SEARCHES searches, then a guard stop:
    the episode ends where it stands, short of the step limit, and the metrics count it."""
    from asciivla.acting.guard import MAX_SEARCHES
    from asciivla.evaluation.evaluate import compute_metrics

    policy = Stuck(with_alternatives=True)
    log = run_episodes(policy, [_spec()], guard=True)[0]
    assert len(policy.calls) == MAX_SEARCHES and log.n_guarded == MAX_SEARCHES
    last = log.steps[-1]
    assert log.outcome == "guard_stop" and last.guard.stop and last.action is None and last.event == "stopped"
    assert last.state.gripper == log.final.gripper and len(log.steps) < 30
    assert last.guard.record()["stop"] is True and "chosen" not in last.guard.record()
    m = compute_metrics([log])
    assert m["guard.stops"] == 1 and m["guard.replaced"] == MAX_SEARCHES and m["reachable.guard_stop"] == 100.0
    assert m["invalid_action_rate"] == 0.0


class StuckWithNotes(Stuck):
    """The same loop from a model that writes a note before each action (`core.notes`)."""

    NOTE = "Now: visit red target"

    def act(self, batch):
        return [f"{self.NOTE}\n{raw}" for raw in super().act(batch)]


def test_a_noting_models_repeated_move_is_replaced_and_keeps_its_note():
    policy = StuckWithNotes(with_alternatives=True)
    log = run_episodes(policy, [_spec()], guard=True)[0]
    first, second = log.steps[0], log.steps[1]
    assert first.guard is None and second.guard is not None
    assert second.guard.proposed == first.action  # the actions are compared, not the notes
    assert policy.calls[0] == [[first.action]]
    assert second.raw == f"{policy.NOTE}\n{second.guard.chosen}" and second.action == second.guard.chosen
    assert log.n_guarded >= 1
