"""The teacher's planning primitives: grid A*, nearest free cell, shortcutting, inflated free space."""

from dataclasses import replace

import numpy as np
import pytest
import shapely

from asciivla.core import planner as pl
from asciivla.core import sim
from asciivla.core.scene import GRID_H, GRID_W, GRIPPER_RADIUS, Obstacle, grid_to_px
from asciivla.core.scenes import generate_scene


def test_astar_finds_a_shortest_path_through_the_only_gap():
    free = np.ones((7, 9), bool)
    free[:6, 4] = False  # a wall down column 4, open only in the bottom row
    path = pl.astar(free, (0, 0), (0, 8))
    assert path[0].tolist() == [0, 0] and path[-1].tolist() == [0, 8]
    steps = np.abs(np.diff(path, axis=0))
    assert (steps.max(axis=1) == 1).all()  # 8-connected, one cell at a time
    assert free[path[:, 0], path[:, 1]].all() and [6, 4] in path.tolist()
    assert len(path) == 13  # 6 moves down to the gap, 6 back up: no shorter way exists
    assert len(pl.astar(np.ones((7, 9), bool), (0, 0), (6, 3))) == 7  # open grid: Chebyshev distance + 1


def test_astar_is_none_when_walled_off_and_leaves_a_blocked_start():
    free = np.ones((7, 9), bool)
    free[:, 4] = False
    assert pl.astar(free, (0, 0), (0, 8)) is None
    free = np.ones((7, 9), bool)
    free[3, 3] = False  # a learner may stand inside the inflated margin: it can still leave
    assert len(pl.astar(free, (3, 3), (3, 8))) == 6


def test_nearest_free_cell():
    free = np.zeros((GRID_H, GRID_W), bool)
    p = grid_to_px(10, 10)  # centre of column 10, row 10
    assert pl.nearest_free_cell(free, p) is None
    free[10, 12] = True  # 20 px away: exactly the default reach
    assert pl.nearest_free_cell(free, p) == (10, 12)
    free[11, 11] = True  # 14.1 px away: nearer
    assert pl.nearest_free_cell(free, p) == (11, 11)
    assert pl.nearest_free_cell(free, p, max_px=10.0) is None
    assert pl.nearest_free_cell(np.ones((GRID_H, GRID_W), bool), (57.0, 23.0)) == (2, 5)  # the cell holding p


def _around_wall():
    """A wall at x 950-970, y 300-1100, and a grid path from (505, 705) up, right over it, then down."""
    wall = Obstacle("rect", 960.0, 700.0, 20.0, 800.0, (45, 45, 50))
    scene = replace(generate_scene(0, "simple"), obstacles=(wall,))
    up = [(r, 50) for r in range(70, 15, -1)]
    right = [(15, c) for c in range(50, 140)]
    down = [(r, 140) for r in range(15, 71)]
    return scene, np.array(up + right + down), len(up), len(up) + len(right)


def test_shortcut_takes_the_farthest_straight_clear_move():
    scene, path, top_start, down_start = _around_wall()
    start = grid_to_px(50, 70)
    k = pl.shortcut_first(scene, start, path, GRIPPER_RADIUS)
    pts = [grid_to_px(int(c), int(r)) for r, c in path]
    assert top_start < k < down_start  # past the corner, but not behind the wall
    assert not sim.swept_collides(scene, start, pts[k], GRIPPER_RADIUS)
    assert sim.swept_collides(scene, start, pts[k + 1], GRIPPER_RADIUS)
    assert pl.shortcut_first(scene, start, path, GRIPPER_RADIUS + 40) < k  # a wider disk gets less far
    assert pl.shortcut_first(replace(scene, obstacles=()), start, path, GRIPPER_RADIUS) == len(path) - 1
    assert pl.shortcut_first(scene, (940.0, 700.0), path, GRIPPER_RADIUS) is None  # the disk already touches the wall


@pytest.mark.parametrize("seed,regime", [(2, "complex"), (4, "narrow")])
def test_inflated_free_cells_keep_the_gripper_clear(seed, regime):
    scene = generate_scene(seed, regime)
    cs = pl.CSpace.of(scene)
    cols, rows = np.meshgrid(np.arange(GRID_W), np.arange(GRID_H))
    exact = shapely.distance(scene.obstacle_union, shapely.points(cols * 10 + 5.0, rows * 10 + 5.0))  # px, per cell
    plan = cs.grid_free(GRIPPER_RADIUS + pl.PLAN_MARGIN)
    assert 0.3 < plan.mean() < 0.95  # the scene has obstacles, and room between them
    assert (exact[plan] > GRIPPER_RADIUS).all()  # every cell the teacher plans through clears the disk
    # and the field is tight: a cell refused at a radius lies within two field cells of it
    for radius in (pl.POINT_RADIUS, GRIPPER_RADIUS):
        assert (exact[~cs.grid_free(radius)] <= radius + 2 * pl.FIELD_PX).all()
