"""The renderer: frame shape and colours, the class-id fast path, and the draw order."""

from dataclasses import replace

import numpy as np
import pytest

from asciivla.core import ascii as A
from asciivla.core import render, sim
from asciivla.core.scene import Obstacle
from asciivla.core.scenes import generate_scene

# each of these has objects and obstacles
CASES = [(1, "simple"), (2, "complex"), (5, "blocked"), (4, "narrow"), (7, "undefined")]


def carrying(scene, at):
    """The initial state with the first object picked up and the gripper moved to `at`."""
    o = scene.objects[0]
    st = sim.initial_state(scene)
    return replace(st, gripper=at, held=o.color, objects=tuple((c, at if c == o.color else p) for c, p in st.objects))


@pytest.mark.parametrize("scale", [1.0, 0.5, 0.25])
def test_frame_shape_dtype_and_colours(scale):
    s = generate_scene(3, "simple")
    img = render.render(s, scale=scale)
    h, w = round(1080 * scale), round(1920 * scale)
    assert img.shape == (h, w, 3) and img.dtype == np.uint8
    assert render.render_classes(s, scale=scale).shape == (h, w)
    assert (img == s.background).all(axis=-1).mean() > 0.8  # mostly table
    gx, gy = round(s.gripper.x * scale), round(s.gripper.y * scale)
    assert tuple(img[gy, gx]) == s.gripper.rgb  # the start is clear of every other entity
    assert np.array_equal(img, render.render(s, scale=scale))  # a pure function of (scene, state)


@pytest.mark.parametrize("seed,regime", CASES)
def test_fast_path_equals_encoding_the_frame(seed, regime):
    s = generate_scene(seed, regime)
    assert s.objects and s.obstacles, f"{regime} seed {seed} lost its objects or obstacles: pick another"
    ob = s.obstacles[0]
    for st in (None, sim.initial_state(s), carrying(s, (ob.x, ob.y))):  # the last one carries over an obstacle
        fast, slow = render.encode_scene(s, st), A.encode(render.render(s, st))
        assert fast == slow, f"{(A.cells_from_raster(fast) != A.cells_from_raster(slow)).sum()} cells differ"


def test_draw_order_keeps_what_lies_under_or_in_the_gripper_visible():
    s = generate_scene(3, "simple")  # three objects, three targets; none of the others near the middle
    wall = Obstacle("rect", 960.0, 540.0, 300.0, 300.0, (45, 45, 50))
    t = replace(s.targets[0], x=930.0, y=540.0, angle=0.0)
    s = replace(s, obstacles=(wall,), targets=(t,) + s.targets[1:])
    carried, other = s.objects[:2]
    st = carrying(s, (960.0, 540.0))
    st = replace(st, objects=tuple((c, (960.0, 570.0) if c == other.color else q) for c, q in st.objects))
    img = render.render(s, st)  # indexed [y, x]
    assert tuple(img[540, 1060]) == wall.rgb  # the obstacle around the gripper
    assert tuple(img[540, 1000]) == s.gripper.rgb  # the gripper over the obstacle
    assert tuple(img[526, 944]) == t.rgb  # a target's bar under the gripper
    assert tuple(img[570, 960]) == other.rgb  # an object under the gripper
    assert tuple(img[540, 960]) == carried.rgb  # the carried object, drawn last


def test_a_target_x_is_filled_where_its_bars_cross():
    s = generate_scene(0, "simple")
    img = render.render(s)
    assert all(tuple(img[round(t.y), round(t.x)]) == t.rgb for t in s.targets)
