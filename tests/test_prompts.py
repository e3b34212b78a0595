"""The prompt views: the "blobs" profile reads the raster into entities that match the scene."""

from __future__ import annotations

import math
import re

import pytest

from asciivla import prompts
from asciivla.generate import generate_scene
from asciivla.splits import split_seed
from asciivla.render import encode_scene
from asciivla.scene import CELL_PX, REGIMES
from asciivla.sim import initial_state, step
from asciivla.teacher import Teacher

TOL = 2.0  # action-grid cells: one raster column is 2 cells, so a centre is known to about one


def _listed(view: str) -> dict[str, list[tuple[str, int, int]]]:
    out = {}
    for line in view.split("\n"):
        head, body = line.split(": ", 1)
        out[head] = [(w, int(a), int(b)) for w, a, b in re.findall(r"(\w+) (\d+),(\d+)", body)]
    return out


def _near(truth, listed) -> bool:
    return len(truth) == len(listed) and all(
        min((math.dist((x / CELL_PX, y / CELL_PX), (a, b)) for w, a, b in listed if w == c), default=math.inf) <= TOL
        for c, x, y in truth)


@pytest.mark.parametrize("regime", REGIMES)
def test_blob_view_lists_the_scene_entities_where_they_are(regime):
    hits = 0
    for k in range(20):
        scene = generate_scene(split_seed("test", 4100 + k), regime)
        view = prompts.blob_view(encode_scene(scene))
        got = _listed(view)
        assert list(got) == ["Gripper", "Objects", "Targets", "Obstacles"]
        gx, gy = map(int, re.match(r"Gripper: (\d+),(\d+)\n", view).groups())
        assert math.dist((scene.gripper.x / CELL_PX, scene.gripper.y / CELL_PX), (gx, gy)) <= TOL
        assert _near([(o.color, o.x, o.y) for o in scene.objects], got["Objects"]), view
        hits += _near([(t.color, t.x, t.y) for t in scene.targets], got["Targets"])
        assert ("Obstacles: none" in view) == (not scene.obstacles)
    assert hits >= 19  # a target clipped at the border may sit a little more than TOL off


def test_blob_view_follows_a_teacher_episode():
    """Along a whole episode the carried object stays an object at the gripper, and a placed
    object on a target of another colour stays visible."""
    scene = generate_scene(split_seed("test", 4200), "simple")
    teacher, state = Teacher(scene), initial_state(scene)
    views = []
    while not state.done:
        views.append(prompts.blob_view(encode_scene(scene, state)))
        state, _ = step(scene, state, teacher.act(state))
    assert len(views) >= 2
    for view in views:
        got = _listed(view)
        assert got["Objects"], view
        assert len(got["Targets"]) <= len(scene.targets)


def test_blob_view_of_an_empty_raster_says_so():
    blank = "\n".join(" " * 96 for _ in range(54))
    assert prompts.blob_view(blank) == "Gripper: not seen\nObjects: none\nTargets: none\nObstacles: none"


def test_every_profile_builds_from_the_same_fields():
    scene = generate_scene(split_seed("test", 4300), "complex")
    raster = encode_scene(scene)
    for profile in prompts.PROFILES:
        msgs = prompts.messages(scene.instruction, raster, "actions", ("MOVE(1,2)",), profile=profile)
        user = msgs[-1]["content"]
        assert user.startswith(f"Instruction: {scene.instruction}\nPrevious actions: MOVE(1,2)\nImage:\n")
        assert (msgs[0]["role"] == "system") == (profile == "paper")
    with pytest.raises(ValueError, match="prompt profile"):
        prompts.messages("x", raster, profile="bogus")


def test_history_entry_canonicalises_parsable_actions_only():
    assert prompts.history_entry("MOVE( 3, 4 )") == "MOVE(3,4)"
    assert prompts.history_entry("move(3,4)") == "move(3,4)"  # the DSL is case-sensitive: kept raw
    assert prompts.history_entry("  nonsense \n") == "nonsense"
    assert prompts.history_entry(None) == ""
