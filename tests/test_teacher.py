"""The expert solves every task, from the start and from perturbed learner states."""

from dataclasses import replace

import numpy as np
import pytest

from asciivla.core import dsl, sim
from asciivla.core.scene import REGIME_LABEL, REGIMES, grid_to_px
from asciivla.core.scenes import generate_scene
from asciivla.core.splits import split_seed
from asciivla.core.teacher import Teacher

SEEDS = [split_seed("test", i) for i in range(40)]


def run(scene, state=None, teacher=None):
    teacher = teacher or Teacher(scene)
    st = state or sim.initial_state(scene)
    moves = []
    while not st.done:
        a = teacher.act(st)
        prev = st
        st, res = sim.step(scene, st, a)
        if isinstance(res.action, dsl.Move):
            # every teacher MOVE clears obstacles by the gripper radius + the verify margin
            assert not sim.swept_collides(scene, prev.gripper, st.gripper, scene.gripper.radius + 3.9)
            moves.append(a)
    return st, res, moves


@pytest.mark.parametrize("regime", REGIMES)
def test_teacher_solves_every_seed(regime):
    for seed in SEEDS:
        s = generate_scene(seed, regime)
        st, res, _ = run(s)
        assert res.success, (regime, seed, st.outcome)
        if REGIME_LABEL[regime] != "REACHABLE":
            assert st.t == 1 and st.declared == REGIME_LABEL[regime]  # declared at the first step


def test_teacher_uses_few_moves():
    counts = []
    for seed in SEEDS[:20]:
        s = generate_scene(seed, "complex")
        _, _, moves = run(s)
        legs = sum(2 if g.kind == "place" else 1 for g in s.plan)
        counts.append(len(moves) / legs)
    assert np.mean(counts) < 2.5  # shortcut paths: one MOVE per free leg, a few around clutter


def _random_free_point(scene, rng, clearance):
    for _ in range(1000):
        gx, gy = int(rng.integers(5, 187)), int(rng.integers(5, 103))
        p = grid_to_px(gx, gy)
        if not sim.swept_collides(scene, p, p, clearance):
            return p
    raise AssertionError("no free point")


@pytest.mark.parametrize("regime", ["simple", "complex"])
def test_recovers_from_perturbed_states(regime):
    rng = np.random.default_rng(0)
    checked = 0
    for seed in SEEDS[:25]:
        s = generate_scene(seed, regime)
        t = Teacher(s)
        st = sim.initial_state(s)
        # walk a few teacher steps, then perturb like a learner would
        for _ in range(int(rng.integers(0, 4))):
            if st.done:
                break
            st, _ = sim.step(s, st, t.act(st))
        if st.done:
            continue
        kind = rng.integers(4)
        objs = dict(st.objects)
        if kind == 0:  # wandered off mid-path (also close to obstacles)
            st = replace(st, gripper=_random_free_point(s, rng, s.gripper.radius + 1))
            if st.held:
                objs[st.held] = st.gripper
        elif kind == 1 and objs:  # holding the wrong object
            wrong = [c for c in objs if all(g.obj != c for g in s.plan[st.progress:])] or list(objs)
            c = wrong[0]
            st = replace(st, held=c, gripper=objs[c])
        elif kind == 2 and objs:  # an object dropped off target somewhere else
            c = list(objs)[int(rng.integers(len(objs)))]
            objs[c] = _random_free_point(s, rng, s.gripper.radius + 1)
            st = replace(st, held=None)
        else:  # a failed grasp: next to the object but not within reach
            st = replace(st, held=None)
        st = replace(st, objects=tuple(objs.items()))
        final, res, _ = run(s, st, t)
        assert res.success, (regime, seed, kind, final.outcome)
        checked += 1
    assert checked >= 15


def test_teacher_rejects_finished_episode():
    s = generate_scene(1, "blocked")
    st, _ = sim.step(s, sim.initial_state(s), "UNREACHABLE(BLOCKED)")
    with pytest.raises(ValueError):
        Teacher(s).act(st)


def test_obstacles_beyond_the_workspace_edge_count():
    """Regression: seed 673 (complex) has an obstacle just above the top edge that the overhanging
    gripper disk would touch; the teacher once looped on a no-progress MOVE there."""
    s = generate_scene(673, "complex")
    st, res, _ = run(s)
    assert res.success and st.t < 15


def _jittered_collisions(seeds, cells: int, margins=None) -> float:
    """Share of reachable episodes that collide when every teacher MOVE lands up to `cells` grid cells
    off (a learner's copying error), with a fixed random stream."""
    from asciivla.core import planner as pl
    from asciivla.core.scene import GRID_H, GRID_W

    rng = np.random.default_rng(0)
    hit = n = 0
    saved = pl.SAFE_PLAN_MARGIN, pl.SAFE_VERIFY_MARGIN
    try:
        if margins is not None:
            pl.SAFE_PLAN_MARGIN, pl.SAFE_VERIFY_MARGIN = margins
        for regime in ("simple", "complex"):
            for seed in seeds:
                scene = generate_scene(seed, regime)
                teacher, st = Teacher(scene), sim.initial_state(scene)
                while not st.done:
                    a = teacher.action(st)
                    if isinstance(a, dsl.Move):
                        dx, dy = rng.integers(-cells, cells + 1, 2)
                        a = dsl.Move(int(np.clip(a.x + dx, 0, GRID_W - 1)), int(np.clip(a.y + dy, 0, GRID_H - 1)))
                    st, _ = sim.step(scene, st, a)
                n += 1
                hit += st.outcome is sim.Outcome.COLLISION
    finally:
        pl.SAFE_PLAN_MARGIN, pl.SAFE_VERIFY_MARGIN = saved
    return hit / n


def test_a_move_copied_a_cell_off_still_clears():
    # The teacher keeps a berth of ~2 grid cells where the scene allows it. Measured on 150 test seeds
    # per reachable regime: one-cell jitter collides in 1.0 % of episodes (16.0 % with the old 4 px
    # clearance), two-cell jitter in 4.3 % (27.7 %).
    assert _jittered_collisions(SEEDS, 1) <= 0.03
    from asciivla.core import planner as pl

    old = (pl.PLAN_MARGIN, pl.VERIFY_MARGIN)  # the berth tier made equal to the next: the old teacher
    assert _jittered_collisions(SEEDS, 1, margins=old) >= 0.1


def test_ways_teacher_solves_every_seed_and_detours_through_listed_points():
    from asciivla.core.render import encode_scene
    from asciivla.core.ways import way_points

    listed = moves_n = 0
    for seed in SEEDS[:25]:
        for regime in ("complex", "simple"):
            s = generate_scene(seed, regime)
            teacher = Teacher(s, ways=True)
            pts = {p for ps in way_points(encode_scene(s)) for p in ps}
            st, res, moves = run(s, teacher=teacher)
            assert res.success, (regime, seed, st.outcome)
            assert st.t <= 30
            for m in moves:
                a = dsl.parse(m)
                moves_n += 1
                listed += (a.x, a.y) in pts
    assert listed > 0.2 * moves_n  # detours copy the prompt's way points (about half the complex moves)


def test_ways_teacher_is_the_astar_teacher_without_obstacles():
    s = generate_scene(SEEDS[0], "simple")
    s = replace(s, obstacles=())
    a, w = Teacher(s), Teacher(s, ways=True)
    st = sim.initial_state(s)
    while not st.done:
        assert a.act(st) == w.act(st)
        st, _ = sim.step(s, st, a.act(st))


def test_via_teacher_moves_to_the_listed_via_point_and_still_succeeds():
    """The "via" teacher (the labels of the slots-facts profile's data) heads for the Ways line's via point
    of the entity it is after whenever the prompt lists one and that move is safe, else it is the A*
    teacher; along complex val rollouts it still succeeds without collisions."""
    import math

    from asciivla.acting import prompts
    from asciivla.acting.policy import VIA_MATCH, teacher_policy
    from asciivla.acting.rollout import EpisodeSpec, run_episodes
    from asciivla.core import dsl
    from asciivla.core.scene import px_to_grid
    from asciivla.core.splits import split_seed

    specs = [EpisodeSpec("complex", split_seed("val", 7_500 + i)) for i in range(30)]
    via_teacher = teacher_policy("via")
    logs = run_episodes(via_teacher, specs, batch_size=30)
    assert sum(log.success for log in logs) >= 29 and not any(log.outcome == "collision" for log in logs)
    copied = moves = 0
    for spec, log in zip(specs, logs):
        for st, ob in zip(log.steps, log.observations()):
            action = dsl.parse(st.action)
            if not isinstance(action, dsl.Move):
                continue
            moves += 1
            teacher = via_teacher.teacher_for(ob.scene)
            gx, gy = px_to_grid(*teacher.goal_point(ob.state))
            near = min(prompts.route_entries(ob.ascii), key=lambda e: math.hypot(e[2] - gx, e[3] - gy))
            listed = near[4] == "via" and math.hypot(near[2] - gx, near[3] - gy) <= VIA_MATCH
            if listed and (action.x, action.y) == near[5]:
                copied += 1
            elif not listed:  # nothing listed for its goal: the A* teacher's own move
                assert st.action == dsl.format_action(teacher.action(ob.state)), (spec.seed, st.action)
    assert moves >= 150 and copied >= 0.3 * moves, (copied, moves)
    with pytest.raises(ValueError, match="astar, ways, via"):
        teacher_policy("bogus")
