"""Scene generation: determinism, split seeds, and labels checked by an independent method."""

import cv2
import numpy as np
import pytest
import shapely

from asciivla.core import planner as pl
from asciivla.core.scene import REGIME_LABEL, REGIMES
from asciivla.core.scenes import certify, generate_scene, label_scene, missing_entities, plan_points
from asciivla.core.splits import SPLIT_SIZE, split_of, split_seed

STEP = 4.0  # px, the independent check's grid


def independent_connected(scene, radius: float) -> bool:
    """Free space = workspace minus the obstacles buffered by `radius` (exact shapely buffer, then
    sampled on a 4-px grid); every plan entity must share the start's 8-connected component."""
    xs = np.arange(STEP / 2, scene.width, STEP)
    ys = np.arange(STEP / 2, scene.height, STEP)
    gx, gy = np.meshgrid(xs, ys)
    if scene.obstacles:
        grown = shapely.union_all([o.geometry() for o in scene.obstacles]).buffer(radius, quad_segs=16)
        shapely.prepare(grown)
        blocked = shapely.contains_xy(grown, gx.ravel(), gy.ravel()).reshape(gx.shape)
    else:
        blocked = np.zeros(gx.shape, bool)
    n, lab = cv2.connectedComponents((~blocked).astype(np.uint8), connectivity=8)
    pts = plan_points(scene)

    def comps(p, tol):
        near = (gx - p[0]) ** 2 + (gy - p[1]) ** 2 <= tol**2
        return set(np.unique(lab[near & ~blocked]))

    start = comps(pts[0], STEP * 1.5)
    return bool(start) and all(comps(p, pl.GOAL_TOL) & start for p in pts[1:])


def independent_label(scene) -> str:
    if plan_points(scene) is None:
        return "UNDEFINED"
    if not independent_connected(scene, 2.0):
        return "BLOCKED"
    if not independent_connected(scene, scene.gripper.radius):
        return "NARROW"
    return "REACHABLE"


@pytest.mark.parametrize("regime", REGIMES)
def test_labels_agree_with_an_independent_feasibility_check(regime):
    for i in range(12):
        s = generate_scene(split_seed("test", 500 + i), regime)
        assert s.label == REGIME_LABEL[regime]
        assert independent_label(s) == s.label, (regime, s.seed)
        assert label_scene(s) == s.label


@pytest.mark.parametrize("regime", ["simple", "complex"])
def test_reachable_passages_have_margin(regime):
    for i in range(8):
        s = generate_scene(split_seed("val", i), regime)
        assert independent_connected(s, s.gripper.radius + pl.REACH_MARGIN - 2)


def test_narrow_gaps_are_clearly_narrow():
    for i in range(8):
        s = generate_scene(split_seed("val", i), "narrow")
        assert independent_connected(s, pl.POINT_RADIUS - 2)
        assert not independent_connected(s, s.gripper.radius - pl.NARROW_MARGIN + 2)


def test_undefined_names_a_missing_entity():
    for i in range(20):
        s = generate_scene(i, "undefined")
        assert missing_entities(s) and s.meta["missing"] == missing_entities(s)


@pytest.mark.parametrize("regime", REGIMES)
def test_deterministic(regime):
    assert generate_scene(77, regime).to_json() == generate_scene(77, regime).to_json()
    assert generate_scene(77, regime).to_json() != generate_scene(78, regime).to_json()


def test_families_share_a_layout():
    simple, blocked, cplx = (generate_scene(42, r) for r in ("simple", "blocked", "complex"))
    assert simple.instruction == blocked.instruction == cplx.instruction
    assert set(simple.obstacles) <= set(cplx.obstacles)
    assert set(cplx.obstacles) < set(blocked.obstacles)
    assert [o.role for o in blocked.obstacles if o not in cplx.obstacles] == ["barrier"]


def test_split_seed_spaces_are_disjoint():
    assert split_of(split_seed("train", SPLIT_SIZE - 1)) == "train"
    assert split_of(split_seed("val", 0)) == "val"
    assert split_of(split_seed("test", 5)) == "test"
    with pytest.raises(ValueError):
        split_of(3 * SPLIT_SIZE)
    with pytest.raises(ValueError):
        split_seed("train", SPLIT_SIZE)
    train = {generate_scene(split_seed("train", i)).fingerprint() for i in range(30)}
    test = {generate_scene(split_seed("test", i)).fingerprint() for i in range(30)}
    assert not train & test


def test_certify_rejects_wrong_labels():
    from dataclasses import replace

    s = generate_scene(8, "blocked")
    assert certify(s)
    assert not certify(replace(s, label="REACHABLE"))
    assert not certify(replace(s, label="NARROW"))


def test_instructions_vary_and_have_one_to_three_clauses():
    plans = [generate_scene(i).plan for i in range(200)]
    assert {len(p) for p in plans} == {1, 2, 3}
    texts = {generate_scene(i).instruction.split(" ")[0] for i in range(200)}
    assert len(texts) >= 6  # paraphrase variety
    kinds = {g.kind for p in plans for g in p}
    assert kinds == {"visit", "place"}
