"""Seeded, certified scene generation for the five regimes, and the instruction templates.

One integer seed fixes one scene family (paper, Fig. "Reachability regimes"):

1. reachable-simple: a sampled task (1-3 clauses), its entities placed apart, 0-3 obstacles kept
   clear of every entity; certified connected for the gripper radius + `REACH_MARGIN`.
2. reachable-complex: the simple scene plus 3-6 clutter obstacles dropped around the nominal A* path,
   still certified connected with the same margin.
3. unreachable-blocked: the complex scene plus one separating barrier that cuts the nominal path, either
   a straight bar spanning the workspace or a ring centred on a path-endpoint entity whose radius is the
   distance to a sampled path point; certified disconnected even for a disk of `BLOCK_RADIUS`.
4. unreachable-narrow: the blocked scene with the barrier partly removed: one gap of 26-52 px (the
   gripper is 90 px wide); certified connected for a disk of `POINT_RADIUS` but disconnected for the
   gripper radius - `NARROW_MARGIN`.
5. unreachable-undefined: the simple scene with a referenced object or target removed, or the
   instruction rewritten to name a colour that has no such entity.

A family member that fails its certificate is re-sampled from the same random stream, so generation is
deterministic. Seeds carry their split (`splits.py`).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from . import planner as pl
from .planner import CSpace
from .scene import (
    COLORS,
    GRIPPER_RADIUS,
    HEIGHT,
    REGIMES,
    WIDTH,
    Gripper,
    MovableObject,
    Obstacle,
    Scene,
    Subgoal,
    Target,
)
from .splits import split_of

MIXTURE = {"simple": 8000, "complex": 2000, "blocked": 2000, "narrow": 2000, "undefined": 2000}

NOMINAL_RGB = {"red": (215, 45, 45), "green": (50, 175, 70), "blue": (50, 90, 215)}
OBSTACLE_RGB = ((45, 45, 50), (210, 185, 40), (125, 50, 165))
BACKGROUND_RGB = (128, 128, 120)
GRIPPER_RGB = (240, 240, 240)

ENTITY_CLEAR = GRIPPER_RADIUS + pl.REACH_MARGIN + 15.0  # obstacle-free radius around every entity centre
START_CLEAR = GRIPPER_RADIUS + pl.REACH_MARGIN + 10.0
ENTITY_SEP = 160.0  # minimum distance between entity centres
MAX_TRIES = 200


class GenerationError(RuntimeError):
    """No certified scene could be drawn within the retry budget (should not happen)."""


# ---- instructions --------------------------------------------------------------------------------

VISIT_TEMPLATES = (
    "head to the {t} target",
    "go to the {t} target point",
    "move to the {t} X marker",
    "visit the {t} target",
    "reach the {t} target",
    "navigate to the {t} X",
)
PLACE_TEMPLATES = (
    "put the {o} object on the {t} target",
    "pick the {o} object and place it at the {t} target",
    "move the {o} ball onto the {t} X",
    "bring the {o} object to the {t} target",
    "place the {o} circle on the {t} marker",
    "carry the {o} object over to the {t} target",
)
CONNECTORS = (", then ", ", and then ", ". Next, ", ", after that ", " and then ")


def compose_instruction(plan: tuple[Subgoal, ...], rng: np.random.Generator) -> str:
    parts = []
    for g in plan:
        if g.kind == "visit":
            parts.append(VISIT_TEMPLATES[rng.integers(len(VISIT_TEMPLATES))].format(t=g.target))
        else:
            parts.append(PLACE_TEMPLATES[rng.integers(len(PLACE_TEMPLATES))].format(o=g.obj, t=g.target))
    text = parts[0]
    for p in parts[1:]:
        conn = CONNECTORS[rng.integers(len(CONNECTORS))]
        text += conn + p
    return text[0].upper() + text[1:] + "."


def sample_plan(rng: np.random.Generator) -> tuple[Subgoal, ...]:
    n = int(rng.choice([1, 2, 3], p=[0.4, 0.4, 0.2]))
    plan: list[Subgoal] = []
    used_objects: set[str] = set()
    while len(plan) < n:
        if rng.random() < 0.4:
            g = Subgoal("visit", str(rng.choice(COLORS)))
        else:
            free = [c for c in COLORS if c not in used_objects]
            if not free:
                continue
            g = Subgoal("place", str(rng.choice(COLORS)), str(rng.choice(free)))
        if plan and plan[-1] == g:
            continue
        if g.kind == "place":
            used_objects.add(g.obj)
        plan.append(g)
    return tuple(plan)


def plan_points(scene: Scene) -> list[tuple[float, float]] | None:
    """Gripper start then every entity the plan visits, in order; None if one is missing."""
    pts = [(scene.gripper.x, scene.gripper.y)]
    for g in scene.plan:
        if g.kind == "place":
            o = scene.object(g.obj)
            if o is None:
                return None
            pts.append((o.x, o.y))
        t = scene.target(g.target)
        if t is None:
            return None
        pts.append((t.x, t.y))
    return pts


def missing_entities(scene: Scene) -> list[str]:
    out = []
    for g in scene.plan:
        if g.kind == "place" and scene.object(g.obj) is None:
            out.append(f"{g.obj} object")
        if scene.target(g.target) is None:
            out.append(f"{g.target} target")
    return out


# ---- labels, independent of how a scene was built ------------------------------------------------


def label_scene(scene: Scene, cs: CSpace | None = None) -> str:
    """Ground-truth feasibility label from the geometry alone (no generator bookkeeping)."""
    pts = plan_points(scene)
    if pts is None:
        return "UNDEFINED"
    cs = cs or CSpace.of(scene)
    if not all(cs.connected(pl.BLOCK_RADIUS, pts[0], pts[1:])):
        return "BLOCKED"
    if not all(cs.connected(scene.gripper.radius, pts[0], pts[1:])):
        return "NARROW"
    return "REACHABLE"


def certify(scene: Scene, cs: CSpace | None = None) -> bool:
    """Does the scene carry its label with the documented margins?"""
    pts = plan_points(scene)
    if scene.label == "UNDEFINED":
        return pts is None
    if pts is None:
        return False
    cs = cs or CSpace.of(scene)
    r = scene.gripper.radius
    if scene.label == "REACHABLE":
        return all(cs.connected(r + pl.REACH_MARGIN, pts[0], pts[1:]))
    if scene.label == "BLOCKED":
        return not all(cs.connected(pl.BLOCK_RADIUS, pts[0], pts[1:]))
    if scene.label == "NARROW":
        return all(cs.connected(pl.POINT_RADIUS, pts[0], pts[1:])) and not all(
            cs.connected(r - pl.NARROW_MARGIN, pts[0], pts[1:])
        )
    return False


# ---- sampling ---------------------------------------------------------------------------------


def _jitter(rgb, rng: np.random.Generator, amount: int) -> tuple[int, int, int]:
    return tuple(int(v) for v in np.clip(np.asarray(rgb) + rng.integers(-amount, amount + 1, 3), 0, 255))


def _entity_points(scene: Scene) -> list[tuple[float, float]]:
    return [(o.x, o.y) for o in scene.objects] + [(t.x, t.y) for t in scene.targets]


def _clear_of_entities(ob: Obstacle, scene: Scene) -> bool:
    import shapely

    geom = ob.polygon
    pts = _entity_points(scene)
    if pts and shapely.distance(geom, shapely.points(pts)).min() < ENTITY_CLEAR:
        return False
    return shapely.distance(geom, shapely.Point(scene.gripper.x, scene.gripper.y)) >= START_CLEAR


def _random_obstacle(rng: np.random.Generator, x: float, y: float) -> Obstacle:
    kind = str(rng.choice(["rect", "circle", "ellipse"]))
    rgb = _jitter(OBSTACLE_RGB[rng.integers(len(OBSTACLE_RGB))], rng, 12)
    angle = float(rng.uniform(0, 180))
    if kind == "rect":
        w, h = float(rng.uniform(60, 260)), float(rng.uniform(30, 120))
    elif kind == "circle":
        w = h = float(rng.uniform(60, 170))
        angle = 0.0
    else:
        w, h = float(rng.uniform(90, 250)), float(rng.uniform(45, 120))
    return Obstacle(kind, round(x, 2), round(y, 2), round(w, 2), round(h, 2), rgb, angle=round(angle, 2))


def _sample_layout(rng: np.random.Generator) -> Scene:
    plan = sample_plan(rng)
    referenced_o = {g.obj for g in plan if g.kind == "place"}
    referenced_t = {g.target for g in plan}
    obj_colors = [c for c in COLORS if c in referenced_o or rng.random() < 0.6]
    tgt_colors = [c for c in COLORS if c in referenced_t or rng.random() < 0.6]
    points: list[tuple[float, float]] = []

    def place(margin: float, sep: float) -> tuple[float, float]:
        for _ in range(MAX_TRIES):
            p = (float(rng.uniform(margin, WIDTH - margin)), float(rng.uniform(margin, HEIGHT - margin)))
            if all(math.dist(p, q) >= sep for q in points):
                points.append(p)
                return round(p[0], 2), round(p[1], 2)
        raise GenerationError("could not place entities apart")

    gx, gy = place(GRIPPER_RADIUS + 30, ENTITY_SEP + 10)
    objects = []
    for c in obj_colors:
        x, y = place(70, ENTITY_SEP)
        objects.append(MovableObject(c, x, y, round(float(rng.uniform(15, 21)), 2), _jitter(NOMINAL_RGB[c], rng, 18)))
    targets = []
    for c in tgt_colors:
        x, y = place(70, ENTITY_SEP)
        targets.append(
            Target(
                c,
                x,
                y,
                size=round(float(rng.uniform(55, 70)), 2),
                thickness=round(float(rng.uniform(8, 11)), 2),
                angle=round(float(rng.uniform(0, 90)), 2),
                rgb=_jitter(NOMINAL_RGB[c], rng, 18),
            )
        )
    return Scene(
        gripper=Gripper(gx, gy, GRIPPER_RADIUS, _jitter(GRIPPER_RGB, rng, 8)),
        objects=tuple(objects),
        targets=tuple(targets),
        obstacles=(),
        background=_jitter(BACKGROUND_RGB, rng, 12),
        instruction=compose_instruction(plan, rng),
        plan=plan,
    )


def _add_obstacles(scene: Scene, rng: np.random.Generator, n: int, centres) -> Scene:
    obs = list(scene.obstacles)
    for _ in range(n):
        for _ in range(30):
            x, y = centres()
            ob = _random_obstacle(rng, x, y)
            if _clear_of_entities(ob, scene):
                obs.append(ob)
                break
    return replace(scene, obstacles=tuple(obs))


def _simple(rng: np.random.Generator) -> Scene:
    for _ in range(MAX_TRIES):
        base = _sample_layout(rng)
        n = int(rng.integers(0, 4))
        s = _add_obstacles(base, rng, n, lambda: (rng.uniform(0, WIDTH), rng.uniform(0, HEIGHT)))
        s = replace(s, regime="simple", label="REACHABLE")
        if certify(s):
            return s
    raise GenerationError("no certified simple scene")


def _path_for(scene: Scene) -> np.ndarray | None:
    cs = CSpace.of(scene)
    path = pl.nominal_path(scene, cs, plan_points(scene), scene.gripper.radius + pl.PLAN_MARGIN)
    return path if path is not None and len(path) >= 2 else None


def _complex(simple: Scene, path: np.ndarray, rng: np.random.Generator) -> Scene:
    for _ in range(MAX_TRIES):
        n = int(rng.integers(3, 7))

        def near_path():
            p = path[rng.integers(len(path))]
            return p[0] + rng.normal(0, 130), p[1] + rng.normal(0, 130)

        s = _add_obstacles(simple, rng, n, near_path)
        s = replace(s, regime="complex", label="REACHABLE")
        if len(s.obstacles) > len(simple.obstacles) and certify(s):
            return s
    raise GenerationError("no certified complex scene")


def _barrier(scene: Scene, path: np.ndarray, rng: np.random.Generator) -> tuple[Obstacle, dict]:
    """A separating barrier that cuts the nominal path, and how to open a gap in it."""
    rgb = _jitter(OBSTACLE_RGB[rng.integers(len(OBSTACLE_RGB))], rng, 12)
    thick = float(rng.uniform(24, 40))
    k = int(rng.integers(1, len(path) - 1)) if len(path) > 2 else 0
    q = path[k]
    if rng.random() < 0.5:
        d = path[min(k + 1, len(path) - 1)] - path[max(k - 1, 0)]
        heading = math.degrees(math.atan2(d[1], d[0]))
        angle = heading + 90.0 + float(rng.uniform(-55, 55))  # across the path, never along it
        ob = Obstacle("rect", round(float(q[0]), 2), round(float(q[1]), 2), 4400.0, round(thick, 2), rgb, angle=round(angle % 180, 2), role="barrier")
        return ob, {"kind": "straight", "q": (float(q[0]), float(q[1]))}
    pts = plan_points(scene)
    # endpoint entities of the path legs: the start and every plan entity
    c = pts[int(rng.integers(len(pts)))]
    rad = math.dist(c, q)
    ob = Obstacle(
        "arc", round(c[0], 2), round(c[1], 2), round(rad + thick / 2, 2), round(max(rad - thick / 2, 1.0), 2), rgb, role="barrier"
    )
    return ob, {"kind": "ring", "q": (float(q[0]), float(q[1]))}


def _open_gap(bar: Obstacle, info: dict, rng: np.random.Generator) -> list[Obstacle]:
    gap = float(rng.uniform(26, 52))
    qx, qy = info["q"]
    if info["kind"] == "straight":
        a = math.radians(bar.angle)
        ux, uy = math.cos(a), math.sin(a)
        t0 = (qx - bar.x) * ux + (qy - bar.y) * uy + float(rng.uniform(-150, 150))  # gap centre along the bar
        half = bar.w / 2
        pieces = []
        for lo, hi in ((-half, t0 - gap / 2), (t0 + gap / 2, half)):
            mid, length = (lo + hi) / 2, hi - lo
            pieces.append(replace(bar, x=round(bar.x + ux * mid, 2), y=round(bar.y + uy * mid, 2), w=round(length, 2)))
        return pieces
    phi = math.degrees(2 * math.asin(min(gap / (2 * bar.h), 1.0)))  # angular gap so the inner chord is `gap`
    centre = math.degrees(math.atan2(qy - bar.y, qx - bar.x)) + float(rng.uniform(-40, 40))
    return [replace(bar, a0=round(centre + phi / 2, 2), a1=round(centre - phi / 2 + 360, 2))]


def generate_scene(seed: int, regime: str = "simple") -> Scene:
    """The certified scene of `regime` for integer `seed` (deterministic)."""
    if regime not in REGIMES:
        raise ValueError(f"unknown regime {regime!r}; choose from {', '.join(REGIMES)}")
    split_of(seed)
    rng = np.random.default_rng(seed)
    for _ in range(MAX_TRIES):
        simple = _simple(rng)
        if regime == "simple":
            return replace(simple, seed=seed)
        if regime == "undefined":
            return replace(_undefined(simple, rng), seed=seed)
        path = _path_for(simple)
        if path is None:
            continue
        cplx = _complex(simple, path, rng)
        if regime == "complex":
            return replace(cplx, seed=seed)
        for _ in range(40):
            bar, info = _barrier(simple, path, rng)
            if not _clear_of_entities(bar, cplx):
                continue
            blocked = replace(cplx, obstacles=cplx.obstacles + (bar,), regime="blocked", label="BLOCKED")
            if not certify(blocked):
                continue
            if regime == "blocked":
                return replace(blocked, seed=seed)
            for _ in range(10):
                pieces = _open_gap(bar, info, rng)
                narrow = replace(cplx, obstacles=cplx.obstacles + tuple(pieces), regime="narrow", label="NARROW")
                if all(_clear_of_entities(p, cplx) for p in pieces) and certify(narrow):
                    return replace(narrow, seed=seed)
    raise GenerationError(f"no certified {regime} scene for seed {seed}")


def _undefined(simple: Scene, rng: np.random.Generator) -> Scene:
    referenced = []
    for g in simple.plan:
        if g.kind == "place":
            referenced.append(("object", g.obj))
        referenced.append(("target", g.target))
    absent_targets = [c for c in COLORS if simple.target(c) is None]
    if absent_targets and rng.random() < 0.4:
        # rewrite one clause to name a target colour the scene lacks
        i = int(rng.integers(len(simple.plan)))
        plan = list(simple.plan)
        plan[i] = replace(plan[i], target=str(rng.choice(absent_targets)))
        plan = tuple(plan)
        s = replace(simple, plan=plan, instruction=compose_instruction(plan, rng))
    else:
        kind, color = referenced[int(rng.integers(len(referenced)))]
        if kind == "object":
            s = replace(simple, objects=tuple(o for o in simple.objects if o.color != color))
        else:
            s = replace(simple, targets=tuple(t for t in simple.targets if t.color != color))
    s = replace(s, regime="undefined", label="UNDEFINED", meta={"missing": missing_entities(s)})
    assert certify(s)
    return s
