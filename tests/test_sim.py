from dataclasses import replace

import pytest

from asciivla.core import dsl, sim
from asciivla.core.scene import GRASP_THRESHOLD, Obstacle, Subgoal, grid_to_px, px_to_grid
from asciivla.core.scenes import generate_scene

SEED = 0  # a simple scene with one object (blue) and three targets: the tests below need >= 1 and >= 2


def bare_scene(**kw):
    s = generate_scene(SEED, "simple")
    return replace(s, obstacles=(), **kw)


def test_move_goes_to_cell_centre_and_carries_nothing_by_default():
    s = bare_scene()
    st, res = sim.step(s, sim.initial_state(s), "MOVE(10,20)")
    assert st.gripper == grid_to_px(10, 20) and res.event is sim.Event.MOVED and st.t == 1


def test_swept_disk_collision_ends_episode():
    wall = Obstacle("rect", 960.0, 540.0, 20.0, 2000.0, (45, 45, 50))
    s = replace(bare_scene(), obstacles=(wall,))
    st = replace(sim.initial_state(s), gripper=(500.0, 540.0))
    # the straight line crosses the wall: collision even though both ends are free
    st2, res = sim.step(s, st, "MOVE(140,54)")
    assert res.outcome is sim.Outcome.COLLISION and st2.gripper == st.gripper
    # grazing: the centre path stays 40 px away, but the 45 px disk touches
    assert sim.swept_collides(s, (500.0, 100.0), (905.0, 100.0), 45.0)
    assert not sim.swept_collides(s, (500.0, 100.0), (900.0, 100.0), 45.0)


def test_pick_drop_and_place_subgoal():
    s = bare_scene()
    assert s.objects, f"seed {SEED} lost its objects: pin another"
    o, t = s.objects[0], s.targets[0]
    s = replace(s, plan=(Subgoal("place", t.color, o.color),), label="REACHABLE")
    st = sim.initial_state(s)
    st, res = sim.step(s, st, "GRIP(PICK)")
    assert res.event is sim.Event.PICK_MISSED and st.held is None  # too far: a recorded no-op
    st = replace(st, gripper=(o.x + GRASP_THRESHOLD - 1, o.y))
    st, res = sim.step(s, st, "GRIP(PICK)")
    assert res.event is sim.Event.PICKED and st.held == o.color
    gx, gy = px_to_grid(t.x, t.y)
    st, res = sim.step(s, st, f"MOVE({gx},{gy})")
    assert st.object_pos(o.color) == st.gripper  # carried
    st, res = sim.step(s, st, "GRIP(DROP)")
    assert res.subgoal_done and st.outcome is sim.Outcome.SUCCESS and res.success


def test_drop_off_target_is_not_success():
    s = bare_scene()
    assert s.objects, f"seed {SEED} lost its objects: pin another"
    o, t = s.objects[0], s.targets[0]
    s = replace(s, plan=(Subgoal("place", t.color, o.color),))
    st = replace(sim.initial_state(s), gripper=(o.x, o.y))
    st, _ = sim.step(s, st, "GRIP(PICK)")
    st, res = sim.step(s, st, "GRIP(DROP)")
    assert res.event is sim.Event.DROPPED and not res.success and st.outcome is sim.Outcome.RUNNING


def test_visit_is_checked_in_plan_order():
    s = bare_scene()
    assert len(s.targets) >= 2, f"seed {SEED} has fewer than two targets: pin another"
    a, b = s.targets[:2]
    s = replace(s, plan=(Subgoal("visit", a.color), Subgoal("visit", b.color)))
    st = sim.initial_state(s)
    st, res = sim.step(s, st, "MOVE({},{})".format(*px_to_grid(b.x, b.y)))
    assert st.progress == 0  # b first does not count
    st, res = sim.step(s, st, "MOVE({},{})".format(*px_to_grid(a.x, a.y)))
    assert st.progress == 1
    st, res = sim.step(s, st, "MOVE({},{})".format(*px_to_grid(b.x, b.y)))
    assert res.success and st.outcome is sim.Outcome.SUCCESS


@pytest.mark.parametrize("text,err", [("MOVE(500,1)", "OutOfRange"), ("hello", "MalformedAction"), ("JUMP(1)", "UnknownCommand")])
def test_invalid_action_is_a_recorded_failure(text, err):
    s = bare_scene()
    st, res = sim.step(s, sim.initial_state(s), text)
    assert st.outcome is sim.Outcome.INVALID and res.error.startswith(err) and not res.success


def test_unreachable_declaration():
    s = generate_scene(3, "blocked")
    st, res = sim.step(s, sim.initial_state(s), "UNREACHABLE(BLOCKED)")
    assert st.outcome is sim.Outcome.UNREACHABLE and res.success
    st, res = sim.step(s, sim.initial_state(s), "UNREACHABLE(NARROW)")
    assert st.outcome is sim.Outcome.UNREACHABLE and not res.success
    r = generate_scene(3, "simple")
    st, res = sim.step(r, sim.initial_state(r), dsl.Unreachable("BLOCKED"))
    assert not res.success


def test_horizon_times_out():
    s = bare_scene()
    st = sim.initial_state(s)
    gx, gy = px_to_grid(*st.gripper)
    for _ in range(sim.HORIZON):
        st, res = sim.step(s, st, "GRIP(DROP)")
    assert st.outcome is sim.Outcome.TIMEOUT and st.t == sim.HORIZON
    with pytest.raises(ValueError):
        sim.step(s, st, "GRIP(DROP)")


def test_batched_collision_check_matches_single():
    s = generate_scene(9, "complex")
    import numpy as np

    rng = np.random.default_rng(0)
    ends = rng.uniform([0, 0], [1920, 1080], (200, 2))
    p0 = (s.gripper.x, s.gripper.y)
    many = sim.swept_collides_many(s, p0, ends, 45.0)
    assert list(many) == [sim.swept_collides(s, p0, tuple(e), 45.0) for e in ends]
    assert many.any() and not many.all()
