"""Scene model: entities, exact geometry and versioned JSON.

A scene is the static description of one episode: the workspace, the gripper's start, the movable
objects, the X-shaped targets, the obstacles, every entity's (jittered) colour, and the task
(instruction, its compiled plan, the regime and the ground-truth feasibility label).

Coordinates are workspace pixels, x to the right and y down, in a 1920x1080 canvas. Obstacles are
the only solid entities; their exact shapely geometry is the ground truth for collisions and the
renderer fills exactly the same polygons, so what the camera sees and what the simulator checks agree.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import Polygon

FORMAT_VERSION = 1

WIDTH, HEIGHT = 1920, 1080
GRID_W, GRID_H = 192, 108
CELL_PX = 10  # one action-grid cell is a 10x10 pixel square

COLORS = ("red", "green", "blue")
GRIPPER_RADIUS = 45.0
GRASP_THRESHOLD = 30.0  # gripper centre to object centre, for GRIP(PICK)
VISIT_THRESHOLD = 30.0  # gripper centre to target centre, to visit it
PLACE_THRESHOLD = 30.0  # dropped object centre to target centre, to place it

OBSTACLE_KINDS = ("rect", "circle", "ellipse", "arc")
REGIMES = ("simple", "complex", "blocked", "narrow", "undefined")
REGIME_NAMES = {
    "simple": "reachable-simple",
    "complex": "reachable-complex",
    "blocked": "unreachable-blocked",
    "narrow": "unreachable-narrow",
    "undefined": "unreachable-undefined",
}
LABELS = ("REACHABLE", "BLOCKED", "NARROW", "UNDEFINED")
REGIME_LABEL = {
    "simple": "REACHABLE",
    "complex": "REACHABLE",
    "blocked": "BLOCKED",
    "narrow": "NARROW",
    "undefined": "UNDEFINED",
}

RGB = tuple[int, int, int]


class SceneFormatError(ValueError):
    """A scene JSON document that this version cannot read."""


def grid_to_px(gx: int, gy: int) -> tuple[float, float]:
    """Centre of action-grid cell (gx, gy) in workspace pixels."""
    return gx * CELL_PX + CELL_PX / 2, gy * CELL_PX + CELL_PX / 2


def px_to_grid(x: float, y: float) -> tuple[int, int]:
    """Action-grid cell that contains pixel (x, y), clipped to the grid."""
    gx = min(max(int(x // CELL_PX), 0), GRID_W - 1)
    gy = min(max(int(y // CELL_PX), 0), GRID_H - 1)
    return gx, gy


@dataclass(frozen=True)
class Gripper:
    x: float
    y: float
    radius: float = GRIPPER_RADIUS
    rgb: RGB = (240, 240, 240)


@dataclass(frozen=True)
class MovableObject:
    color: str
    x: float
    y: float
    radius: float
    rgb: RGB


@dataclass(frozen=True)
class Target:
    """An X marker: two bars of length 2*size and width `thickness`, rotated by `angle` degrees."""

    color: str
    x: float
    y: float
    size: float
    thickness: float
    angle: float
    rgb: RGB

    def polygons(self) -> list[np.ndarray]:
        return [_rect_corners(self.x, self.y, 2 * self.size, self.thickness, self.angle + a) for a in (45.0, 135.0)]


@dataclass(frozen=True)
class Obstacle:
    """A static solid.

    kind "rect": centre (x, y), size w x h, rotated by `angle` degrees.
    kind "circle": centre (x, y), radius w / 2 (h == w).
    kind "ellipse": centre (x, y), axes w x h, rotated by `angle` degrees.
    kind "arc": annulus sector centred at (x, y) with inner radius h and outer radius w, spanning
        angles [a0, a1) in degrees (a full ring is 0..360); used for circular barriers.
    """

    kind: str
    x: float
    y: float
    w: float
    h: float
    rgb: RGB
    angle: float = 0.0
    a0: float = 0.0
    a1: float = 360.0
    role: str = "clutter"  # "clutter" or "barrier" (the generator's bookkeeping, not geometry)

    @cached_property
    def polygon(self) -> Polygon:
        """The exact geometry, computed once per obstacle."""
        return self.geometry()

    def geometry(self) -> Polygon:
        """The exact polygon (with a hole for a full ring) used for collisions and for drawing."""
        if self.kind == "rect":
            return Polygon(_rect_corners(self.x, self.y, self.w, self.h, self.angle))
        if self.kind in ("circle", "ellipse"):
            t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
            ex, ey = self.w / 2 * np.cos(t), self.h / 2 * np.sin(t)
            c, s = math.cos(math.radians(self.angle)), math.sin(math.radians(self.angle))
            return Polygon(np.stack([self.x + c * ex - s * ey, self.y + s * ex + c * ey], axis=1))
        if self.kind == "arc":
            span = (self.a1 - self.a0) % 360.0 or 360.0
            if span >= 360.0:
                t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
                ring = lambda r: np.stack([self.x + r * np.cos(t), self.y + r * np.sin(t)], axis=1)  # noqa: E731
                return Polygon(ring(self.w), [ring(self.h)])
            t = np.radians(self.a0 + np.linspace(0, span, max(8, int(span / 3)) + 1))
            outer = np.stack([self.x + self.w * np.cos(t), self.y + self.w * np.sin(t)], axis=1)
            inner = np.stack([self.x + self.h * np.cos(t), self.y + self.h * np.sin(t)], axis=1)[::-1]
            return Polygon(np.concatenate([outer, inner]))
        raise ValueError(f"unknown obstacle kind {self.kind!r}")


def _rect_corners(cx: float, cy: float, w: float, h: float, angle_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    pts = np.array([[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]])
    return np.stack([cx + c * pts[:, 0] - s * pts[:, 1], cy + s * pts[:, 0] + c * pts[:, 1]], axis=1)


@dataclass(frozen=True)
class Subgoal:
    """One clause of the instruction's internal plan.

    kind "visit": bring the gripper to the target of colour `target`.
    kind "place": pick the object of colour `obj` and drop it on the target of colour `target`.
    """

    kind: str
    target: str
    obj: str | None = None


@dataclass(frozen=True)
class Scene:
    gripper: Gripper
    objects: tuple[MovableObject, ...]
    targets: tuple[Target, ...]
    obstacles: tuple[Obstacle, ...]
    background: RGB = (128, 128, 120)
    instruction: str = ""
    plan: tuple[Subgoal, ...] = ()
    regime: str = "simple"
    label: str = "REACHABLE"
    seed: int = -1
    width: int = WIDTH
    height: int = HEIGHT
    meta: dict = field(default_factory=dict, compare=False, hash=False)

    # ---- lookups -------------------------------------------------------------------------
    def object(self, color: str) -> MovableObject | None:
        return next((o for o in self.objects if o.color == color), None)

    def target(self, color: str) -> Target | None:
        return next((t for t in self.targets if t.color == color), None)

    @cached_property
    def obstacle_union(self):
        """Union of all obstacle polygons, prepared for fast repeated distance queries."""
        geom = shapely.union_all([o.polygon for o in self.obstacles]) if self.obstacles else shapely.Point()
        shapely.prepare(geom)
        return geom

    # ---- (de)serialization -----------------------------------------------------------------
    def to_dict(self) -> dict:
        d = asdict(self)
        d["format_version"] = FORMAT_VERSION
        return d

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> Scene:
        version = d.get("format_version")
        if version != FORMAT_VERSION:
            raise SceneFormatError(f"scene format_version {version!r} is not supported (this asciivla reads {FORMAT_VERSION})")
        try:
            return cls(
                gripper=Gripper(**{**d["gripper"], "rgb": tuple(d["gripper"]["rgb"])}),
                objects=tuple(MovableObject(**{**o, "rgb": tuple(o["rgb"])}) for o in d["objects"]),
                targets=tuple(Target(**{**t, "rgb": tuple(t["rgb"])}) for t in d["targets"]),
                obstacles=tuple(Obstacle(**{**o, "rgb": tuple(o["rgb"])}) for o in d["obstacles"]),
                background=tuple(d["background"]),
                instruction=d["instruction"],
                plan=tuple(Subgoal(**s) for s in d["plan"]),
                regime=d["regime"],
                label=d["label"],
                seed=d["seed"],
                width=d["width"],
                height=d["height"],
                meta=d.get("meta", {}),
            )
        except (KeyError, TypeError) as e:
            raise SceneFormatError(f"malformed scene document: {e}") from e

    @classmethod
    def from_json(cls, text: str) -> Scene:
        return cls.from_dict(json.loads(text))

    def fingerprint(self) -> str:
        """Short stable hash of the scene's content (geometry, colours and task)."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]
