"""Scene (+ dynamic state) -> RGB frame, offscreen, with OpenCV.

Draw order: background, obstacles, gripper, targets, objects, the carried object last. Targets and
objects are drawn over the white gripper so that a single frame still shows what lies under it or
what it carries. Colours and sizes come from the scene (the generator jitters them from the seed),
so rendering is a pure function of (scene, state).

`render_classes` draws palette class ids instead of colours at reduced resolution; `encode_scene`
uses it as the simulator's fast path to the ASCII raster (benchmarked against the full-resolution
HSV reference in `benchmarks/bench_core.py`).
"""

from __future__ import annotations

import cv2
import numpy as np

from . import ascii as ascii_mod
from .ascii import BACKGROUND, COLOR_CLASS, GRIPPER, OBSTACLE
from .scene import Scene

_SHIFT = 4  # fixed-point bits for sub-pixel polygon vertices
_ONE = 1 << _SHIFT


def _pts(arr: np.ndarray, scale: float) -> np.ndarray:
    return np.round(np.asarray(arr) * scale * _ONE).astype(np.int32)


def _positions(scene: Scene, state):
    """Gripper centre, {colour: object centre} and the held colour for a state (None = initial)."""
    if state is None:
        return (scene.gripper.x, scene.gripper.y), {o.color: (o.x, o.y) for o in scene.objects}, None
    return state.gripper, dict(state.objects), state.held


def _draw(scene: Scene, state, canvas: np.ndarray, scale: float, paint) -> np.ndarray:
    """Shared draw routine; `paint(kind, entity)` gives the fill value for each entity."""
    gxy, objs, held = _positions(scene, state)
    for ob in scene.obstacles:
        geom = ob.polygon
        contours = [_pts(np.asarray(geom.exterior.coords)[:-1], scale)]
        contours += [_pts(np.asarray(r.coords)[:-1], scale) for r in geom.interiors]
        cv2.fillPoly(canvas, contours, paint("obstacle", ob), cv2.LINE_8, _SHIFT)
    g = scene.gripper
    cv2.circle(canvas, tuple(_pts(gxy, scale)), int(round(g.radius * scale * _ONE)), paint("gripper", g), -1, cv2.LINE_8, _SHIFT)
    for t in scene.targets:
        for bar in t.polygons():  # one call per bar: fillPoly fills by parity, so one call would leave the X's centre hollow
            cv2.fillPoly(canvas, [_pts(bar, scale)], paint("target", t), cv2.LINE_8, _SHIFT)
    carried = None
    for o in scene.objects:
        if o.color == held:
            carried = o
            continue
        x, y = objs[o.color]
        cv2.circle(canvas, tuple(_pts((x, y), scale)), int(round(o.radius * scale * _ONE)), paint("object", o), -1, cv2.LINE_8, _SHIFT)
    if carried is not None:
        cv2.circle(canvas, tuple(_pts(gxy, scale)), int(round(carried.radius * scale * _ONE)), paint("object", carried), -1, cv2.LINE_8, _SHIFT)
    return canvas


def render(scene: Scene, state=None, scale: float = 1.0) -> np.ndarray:
    """RGB frame (H x W x 3 uint8) of the scene at `scale` times the 1920x1080 workspace."""
    h, w = int(round(scene.height * scale)), int(round(scene.width * scale))
    canvas = np.empty((h, w * 3), np.uint8)
    canvas[:] = np.tile(np.asarray(scene.background, np.uint8), w)  # row broadcast: ~30x faster than canvas[:] = rgb
    canvas = canvas.reshape(h, w, 3)
    return _draw(scene, state, canvas, scale, lambda kind, e: tuple(int(c) for c in e.rgb))


def _class_of(kind: str, entity) -> int:
    if kind == "obstacle":
        return OBSTACLE
    if kind == "gripper":
        return GRIPPER
    return COLOR_CLASS[entity.color]


def render_classes(scene: Scene, state=None, scale: float = 1.0) -> np.ndarray:
    """Palette class ids (H x W uint8) drawn directly, at `scale` of the workspace."""
    h, w = int(round(scene.height * scale)), int(round(scene.width * scale))
    canvas = np.full((h, w), BACKGROUND, np.uint8)
    return _draw(scene, state, canvas, scale, lambda kind, e: int(_class_of(kind, e)))


def encode_scene(
    scene: Scene,
    state=None,
    cols: int = ascii_mod.DEFAULT_COLS,
    rows: int = ascii_mod.DEFAULT_ROWS,
    edges: bool = True,
    scale: float = 1.0,
) -> str:
    """Simulator fast path to the ASCII raster: draw class ids instead of colours, then the same vote.

    At scale 1.0 this equals `ascii.encode(render(scene, state))` cell for cell (the jittered colours
    never leave their palette class), without the colour drawing and the HSV classification.
    """
    ids = render_classes(scene, state, scale)
    return ascii_mod.raster_from_cells(ascii_mod.cells_from_counts(ascii_mod.cell_counts_from_ids(ids, cols, rows)), edges)


def downsample(rgb: np.ndarray, cols: int = ascii_mod.DEFAULT_COLS, rows: int = ascii_mod.DEFAULT_ROWS) -> np.ndarray:
    """Area-average an RGB frame to cols x rows: what a VLM sees in place of the ASCII."""
    return cv2.resize(rgb, (cols, rows), interpolation=cv2.INTER_AREA)
