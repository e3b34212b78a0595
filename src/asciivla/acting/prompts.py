"""The one prompt format, shared by data generation, training, inference and serving.

A chat of three messages: a system message that defines the action DSL and the raster legend, a user
message with the instruction, the optional history and the ASCII raster, and the assistant's single
action. Records keep the prompt and the action apart (conversational prompt-completion form); both
training engines, the Hugging Face `Trainer` with `training.trainer.TextCollator` and `training.fast`, mask the
prompt and compute the loss on the action only.

History modes (a single frame cannot tell a visited target from an unvisited one, nor whether the
gripper holds the object under it):
- "none": the paper's single-step formulation;
- "actions" (default): the episode's previous actions, oldest first;
- "frames:K": the previous actions plus the last K earlier rasters.

Prompt profiles (how the raster and the rules are shown; a fine-tuned adapter records its profile in
meta.json, and eval, serve, play and deploy apply the same one):
- "paper" (default): the system prompt with the DSL and legend, then the 96x54 raster as 54 lines;
- "compact": the same raster without the constant system prompt (236 tokens fewer per step): a
  fine-tuned model has learnt the rules and the legend from its data;
- "sparse": no system prompt; the raster as its non-blank rows, each labelled with its action-grid y
  and listing each run of one class character with the action-grid x of its first cell (edge
  characters are left out: they follow from the classes). It holds exactly the raster's class map,
  so it is lossless; it lets a small model copy coordinates instead of counting columns.
- "blobs": no system prompt; the raster read as a list of its blobs, each in action-grid units:
  the gripper's centre, every coloured blob with its centre and its kind (a small filled blob is an
  object, a larger or longer one a target, as the legend says), and every obstacle blob as its
  bounding box and cell count. It is computed from the raster alone (any camera frame has one), so
  it is a view of the same ASCII image, not ground truth: a blob hidden in the raster is missing
  here too. A MOVE to an entity then copies two numbers from the prompt.
- "slots": the blobs view in a fixed form that a small model can check instead of search: objects and
  targets each as one slot per colour, in the order red, green, blue, holding the colour's centres or
  "none", so an instruction naming an absent entity points at a "none"; and each obstacle blob with
  the raster borders it touches ("edge top+left") and "closed" when it encloses free floor that the
  border cannot reach (a ring). Still read from the raster alone: no planner, no path.
- "slots-tail": the "slots" lines in another order: what stays put in an episode first (the
  instruction, the obstacles, the targets), then what changes from step to step (the previous
  actions, the objects, which move while held, and the gripper). The same facts as "slots"; a
  decoder that keeps the keys and values of the episode's previous prompt (`inference.lean`,
  llama.cpp) then prefills only the changed tail at each step instead of most of the prompt.
- "slots-placed": the "slots-tail" lines and one more before the objects, `Placed:`, naming each object
  that sits on a target ("green on blue"; `placed_view`): the task state a multi-clause instruction
  needs, read from the raster as any camera user could (an object's centre within `PLACED_CELLS` of a
  target's), with the one it carries left out (the last grip in "Previous actions" was a PICK: the line
  is then read from the raster of that PICK, since only the carried object has moved since). An object on the target of its own colour merges with it into one blob
  of the raster, so it is named by its absence: its colour's object was a blob of its own in the
  episode's first raster and is none now, while its colour's target is there.
- "slots-via": the "slots-tail" lines and one more before the gripper, `Ways:`, the way the gripper
  shown in the raster takes to each object and target it cannot reach in a straight line: "blue target
  24,66 via 17,41" (the first waypoint of the path planned on the raster's obstacle squares, the one the
  safety shield would run for MOVE(24,66)), or "no way" when the raster holds none; "all straight" when
  every entity is. Read from the raster alone, as any camera user could (`route_entries`); the teacher
  of this profile's data (`--teacher via`) moves to the listed via point whenever its goal is listed
  and that move is safe, so a detour is a number the model copies, not geometry it must work out.
- "slots-next": the "slots-via" lines and one more after the previous actions, `Next:`, the clause of
  the instruction still to do and its place in it ("Next: put blue on green target (2 of 3)"): the
  task state of a multi-clause instruction, kept for the model. The instruction is split into its
  clauses (the connectors "then", "and then", "Next,", "after that"; a clause naming two colours is a
  place, one colour a visit), and the episode is replayed from its rasters and previous actions as a
  camera user sees it (`clause_progress`): a visit is done when the gripper shown after a MOVE sits on
  that target, a place when a DROP happens on the target while the gripper holds that object (the
  object nearest the gripper at the last PICK). The clauses count in order, as the task does.
- "slots-goal": the "slots-next" lines with two cues more, both read from the rasters alone. The `Next:`
  line ends with the entity the clause needs next and its cell, copyable as a via point is: "Next: put
  blue on green target (2 of 3), to blue object 30,40" while the clause's object is not held (the last
  PICK did not take it), "to green target 60,20" once it is ("blue object not seen" when the raster
  shows none: an instruction naming an absent entity). And a `Ways:` entry with no way says what cuts it
  off: "no way (narrow gap)" when a point could still get through the raster's free floor (the `#`
  squares leave a passage narrower than the gripper), "no way (blocked)" when not even a point can
  (`via_view(raster, gaps=True)`). On the certified scenes the point test separates the narrow regime from the blocked one
  on 396 of 400 and 397 of 400 train scenes.
- "slots-facts": the "slots-goal" lines less the `Next:` line, and two lines in its place that hold
  nothing of the instruction: `Events:`, what the episode's rasters show happened, in order ("at red
  target; put blue on green target"; `episode_events`), and `Holding:`, the object the gripper took at
  its last PICK ("blue object", "nothing"). Every line but `Instruction:` is perception and geometry
  over the rasters: the entity list, the ways and gap verdicts for every entity, what happened and what
  is held. Which entity each clause names, which clauses are done, when to grip and when to declare
  UNREACHABLE is the model's reading of the instruction, the language the model is for: two wordings
  of one plan give prompts that differ in the `Instruction:` line only. "slots-next" and "slots-goal"
  (`READS_INSTRUCTION`) parse the instruction with the template grammar instead (`wording.template_clauses`);
  they stay for the adapters trained on them, and the prompt-rule policy (`acting.rule`) is that
  grammar on the "slots-facts" prompt, the baseline that says what the model adds.
- "raster": no system prompt; the 96x54 raster itself with its edge characters left out and each row's
  trailing blanks trimmed (`class_raster`). The edges follow from the class characters and the width
  is fixed, so `full_raster` gives back the exact raster: a lossless view at about 30 % of the
  tokens (the outline characters split the space runs that the tokenizer otherwise merges).
- "slots+raster": no system prompt; the "raster" view and then the "slots" lines: the picture, in
  which obstacle shapes, gaps and walls can be read, beside the entity list a small model copies
  coordinates from.
- "ways": the "slots+raster" view whose obstacle slots also list their way-round points (`way_points`:
  each corner of the obstacle's box moved `WAY_CELLS` cells out on both axes, kept where the gripper
  fits on the raster's free floor) and whose object and target slots say "blocked" when the gripper's
  straight way there, read off the raster, crosses obstacle cells. A detour is then a MOVE to a listed
  point (the `ways` teacher picks its detours from the same list), so a small model copies it instead of
  inventing coordinates. Still read from the raster alone: the cues are geometry of the picture, the
  choice of way is the model's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from ..core import dsl
from ..core.ascii import DEFAULT_COLS, DEFAULT_ROWS
from ..core.scene import GRID_H, GRID_W
from ..core.wording import template_clauses
from ..core.ways import CELLS_X, CELLS_Y, blobs, straight_way_blocked, way_points_of

PROMPT_VERSION = 1
DEFAULT_HISTORY = "actions"
PROFILES = ("paper", "compact", "sparse", "blobs", "slots", "slots-tail", "slots-placed", "slots-via", "slots-next",
            "slots-goal", "slots-facts", "raster", "slots+raster", "ways")
DEFAULT_PROFILE = "paper"
EARLIER_RASTERS = ("slots-placed", "slots-next", "slots-goal", "slots-facts")  # profiles whose prompt reads the episode's earlier rasters too
# profiles with a line computed from the instruction's words (legacy: the language is the model's, no new one)
READS_INSTRUCTION = ("slots-next", "slots-goal")
# what a model reading each profile sees, in words (the demo, eval and the model card say it)
READS = {
    "paper": "the 96x54 ASCII raster (after the paper's system prompt)",
    "compact": "the 96x54 ASCII raster",
    "sparse": "the ASCII raster's non-blank rows, run-length coded with grid coordinates",
    "blobs": "a list of entities parsed from the ASCII raster, with grid coordinates",
    "slots": "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), not the raster itself",
    "slots-tail": "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), "
                  "not the raster itself, with what changes each step last",
    "slots-placed": "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), "
                    "not the raster itself, with what changes each step last and which objects sit on a target",
    "slots-via": "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), "
                 "not the raster itself, with what changes each step last and, for each entity the straight "
                 "way misses, the first waypoint of a path planned on the raster",
    "slots-next": "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), "
                  "not the raster itself, with what changes each step last, the first waypoint of a path planned "
                  "on the raster for each entity the straight way misses, and the instruction's next clause, "
                  "tracked over the episode's rasters",
    "slots-goal": "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), "
                  "not the raster itself, with what changes each step last, the first waypoint of a path planned "
                  "on the raster for each entity the straight way misses (or whether a narrow gap or a wall cuts "
                  "it off), and the instruction's next clause with the cell it needs next, tracked over the "
                  "episode's rasters",
    "slots-facts": "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), "
                   "not the raster itself, with the first waypoint of a path planned on the raster for each entity "
                   "the straight way misses (or whether a narrow gap or a wall cuts it off), and what the episode's "
                   "rasters show happened (targets reached, objects picked and put down, what the gripper holds); "
                   "the instruction verbatim",
    "raster": "the 96x54 ASCII raster (its class characters; the outline, which follows from them, left out)",
    "slots+raster": "the 96x54 ASCII raster (class characters) and an entity list parsed from it",
    "ways": "the 96x54 ASCII raster (class characters) and an entity list parsed from it, with way-round "
            "points beside each obstacle and which entities the straight way reaches",
}

_SEEN_ASCII = (
    f"You control a robot gripper seen from above. Each turn you get an instruction and an ASCII image of the "
    f"{DEFAULT_COLS}x{DEFAULT_ROWS} workspace: '@' is the white gripper, 'R' 'G' 'B' are red, green and blue entities "
    "(small filled blobs are objects, larger X shapes are targets), '#' are obstacles, '-' '|' '/' '\\' outline "
    "entities, spaces are free floor."
)
# The VLM variant sees the 96x54 frame instead (paper: "standardize the effective visual resolution").
_SEEN_IMAGE = (
    f"You control a robot gripper seen from above. Each turn you get an instruction and a {DEFAULT_COLS}x{DEFAULT_ROWS} "
    "colour image of the workspace: the large white disk is the gripper, small red, green and blue disks are objects, "
    "red, green and blue X shapes are targets, other colours are obstacles, grey is free floor."
)


def _rules(scale: str) -> str:
    return (
        "Answer with exactly one action:\n"
        f"MOVE(x,y) moves the gripper in a straight line to grid cell x,y (0<=x<{GRID_W}, 0<=y<{GRID_H}; {scale});\n"
        "GRIP(PICK) grasps the object under the gripper; GRIP(DROP) releases it;\n"
        "UNREACHABLE(BLOCKED) if obstacles cut off a needed entity, UNREACHABLE(NARROW) if the only way is a gap "
        "narrower than the gripper, UNREACHABLE(UNDEFINED) if the instruction names an entity that is not there.\n"
        "Touching an obstacle ends the episode."
    )


SYSTEM_PROMPT = _SEEN_ASCII + "\n" + _rules("one ASCII column is 2 grid cells, one row is 2 grid cells")
SYSTEM_PROMPT_VISION = _SEEN_IMAGE + "\n" + _rules("one image pixel is 2x2 grid cells")


@dataclass(frozen=True)
class HistorySpec:
    mode: str = "actions"  # "none", "actions" or "frames"
    frames: int = 0

    @classmethod
    def parse(cls, text: str) -> "HistorySpec":
        if text in ("none", "actions"):
            return cls(text, 0)
        if text.startswith("frames:") and text[7:].isdigit() and int(text[7:]) > 0:
            return cls("frames", int(text[7:]))
        raise ValueError(f"history must be 'none', 'actions' or 'frames:K', got {text!r}")

    def __str__(self) -> str:
        return f"frames:{self.frames}" if self.mode == "frames" else self.mode


def check_profile(profile: str) -> str:
    if profile not in PROFILES:
        raise ValueError(f"prompt profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    return profile


_EDGE = set("-|/\\")


def sparse_raster(raster: str) -> str:
    """The "sparse" view of a raster: `y<Y>: <X>=<run> ...` for each row that holds an entity.

    X and Y are action-grid coordinates of the run's first cell (raster column c -> x = 2c, row r ->
    y = 2r), so a MOVE to an entity copies numbers read off the prompt. Blank rows are left out, and
    so are edge characters (background cells that touch an entity)."""
    out = []
    for r, line in enumerate(raster.split("\n")):
        runs, c, n = [], 0, len(line)
        while c < n:
            ch = line[c]
            if ch == " " or ch in _EDGE:
                c += 1
                continue
            e = c
            while e < n and line[e] == ch:
                e += 1
            runs.append(f"{c * CELLS_X}={line[c:e]}")
            c = e
        if runs:
            out.append(f"y{r * CELLS_Y}: " + " ".join(runs))
    return "\n".join(out) if out else "(empty)"


def class_raster(raster: str) -> str:
    """The "raster" view: the raster without its edge characters, each row's trailing blanks trimmed.

    Lossless: `full_raster(class_raster(r)) == r` for every raster `ascii.encode` makes."""
    from ..core.ascii import cells_from_raster, raster_from_cells

    plain = raster_from_cells(cells_from_raster(raster), edges=False)
    return "\n".join(line.rstrip() for line in plain.split("\n"))


def full_raster(view: str, cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS) -> str:
    """The raster a `class_raster` view came from: rows padded to `cols`, edge characters redrawn."""
    from ..core.ascii import cells_from_raster, raster_from_cells

    lines = view.split("\n")
    if len(lines) != rows or any(len(line) > cols for line in lines):
        raise ValueError(f"a class raster has {rows} rows of at most {cols} characters")
    return raster_from_cells(cells_from_raster("\n".join(line.ljust(cols) for line in lines)))


def slots_and_raster(raster: str) -> str:
    """The "slots+raster" view: the class raster, then the slot lines."""
    return class_raster(raster) + "\n" + slot_view(raster)


def ways_view(raster: str) -> str:
    """The "ways" view: the class raster, then the slot lines with way points and blocked marks."""
    return class_raster(raster) + "\n" + slot_view(raster, ways=True)


# A coloured blob is a target when it has at least this many cells or spans this many columns or
# rows (objects are discs of 2-6 cells at 96x54; targets are X shapes of 9-18 cells, 5-8 across).
_TARGET_CELLS, _TARGET_SPAN = 7, 4


def _read_blobs(raster: str):
    """The raster's entities in action-grid units: gripper centre (or None), objects and targets as
    (y, x, colour word) sorted by position, obstacle blobs as (cells, cols, rows), and the cell map."""
    import numpy as np

    from ..core.ascii import BLUE, CLASS_NAMES, GREEN, GRIPPER, OBSTACLE, RED, cells_from_raster

    cells = cells_from_raster(raster)
    g = np.nonzero(cells == GRIPPER)
    grip = None
    if len(g[0]):  # the gripper disc's bounding-box centre: objects drawn over it leave holes, not shifts
        grip = ((int(g[1].min()) + int(g[1].max()) + 1) * CELLS_X // 2,
                (int(g[0].min()) + int(g[0].max()) + 1) * CELLS_Y // 2)
    objects, targets = [], []
    for cls in (RED, GREEN, BLUE):
        word = CLASS_NAMES[cls]  # the colour words of the instructions
        for n, cc, rr in blobs(cells == cls, join=True):
            x = int(round(float(cc.mean()) * CELLS_X + CELLS_X / 2 - 0.5))
            y = int(round(float(rr.mean()) * CELLS_Y + CELLS_Y / 2 - 0.5))
            span = max(int(cc.max() - cc.min()), int(rr.max() - rr.min())) + 1
            (targets if n >= _TARGET_CELLS or span >= _TARGET_SPAN else objects).append((y, x, word))
    return grip, sorted(objects), sorted(targets), blobs(cells == OBSTACLE, join=False), cells


PLACED_CELLS = 4  # grid cells from an object's centre to a target's: it sits there (the place rule's 3, plus rounding)


def placed_view(raster: str, actions: tuple[str, ...] = (), frames: tuple[str, ...] = ()) -> str:
    """The `Placed:` line of the "slots-placed" profile: each object that sits on a target, as
    "<object colour> on <target colour>", read from the rasters (see the module docstring).

    `actions` and `frames`: the episode's previous actions and the rasters they were taken from. While
    the gripper carries an object, nothing else moves, so the line is read from the raster of the last
    PICK with the picked object left out: the carried object can hide another one or merge with a target."""

    last = max((i for i, a in enumerate(actions) if a.startswith("GRIP(")), default=None)
    carrying = last is not None and actions[last] == "GRIP(PICK)"
    if carrying and last < len(frames):
        raster = frames[last]
    grip, objects, targets, _, _ = _read_blobs(raster)

    def under(x, y):
        return carrying and grip is not None and math.hypot(x - grip[0], y - grip[1]) <= PLACED_CELLS

    found = [(w, tw) for y, x, w in objects if not under(x, y)
             for ty, tx, tw in targets if tw != w and math.hypot(x - tx, y - ty) <= PLACED_CELLS]
    if frames:  # on its own colour's target an object merges into the target's blob: it is gone
        gone = {w for _, _, w in _read_blobs(frames[0])[1]} - {w for _, _, w in objects}
        found += [(tw, tw) for ty, tx, tw in targets if tw in gone and not under(tx, ty)]
    return "Placed: " + ("; ".join(f"{o} on {t}" for o, t in sorted(found)) or "none")


# how far from an entity's cell the gripper may stop (px): the teacher's reach, the grasp/visit/place
# thresholds less its 8 px of slack
ROUTE_REACH = 22.0


@lru_cache(maxsize=256)
def route_entries(raster: str) -> tuple[tuple[str, str, int, int, str, tuple[int, int] | None], ...]:
    """Each object and target of the raster as (colour, "object"|"target", x, y, way, via): way is
    "straight" (the straight MOVE there is clear of the raster's obstacle squares, or the gripper is
    within `ROUTE_REACH` already), "via" (`via` is the first waypoint of the raster path, the safety
    shield's detour for that MOVE) or "none" (the raster holds no way). Without a gripper in the
    raster nothing is routed: every way is "straight"."""
    from ..core.shield import Shield

    grip, objects, targets, _, _ = _read_blobs(raster)
    shield = Shield()
    out = []
    for kind, found in (("object", objects), ("target", targets)):
        for y, x, word in sorted(found, key=lambda e: (_COLOUR_ORDER[e[2]], e[0], e[1])):
            way, via = "straight", None
            if grip is not None:
                dec = shield.route(raster, x, y, ROUTE_REACH)
                if dec.kind == "detour":
                    waypoint = dsl.parse(dec.executed)
                    way, via = "via", (waypoint.x, waypoint.y)
                elif dec.kind == "stop" and dec.gripper is not None:
                    way = "none"
            out.append((word, kind, x, y, way, via))
    return tuple(out)


_COLOUR_ORDER = {"red": 0, "green": 1, "blue": 2}


def via_view(raster: str, gaps: bool = False) -> str:
    """The `Ways:` line of the "slots-via" profile (see the module docstring); with `gaps` (the
    "slots-goal" profile's), each "no way" also says what cuts it off: "(narrow gap)" or "(blocked)"."""
    def no_way(x, y):
        return "no way" + ((" (narrow gap)" if point_reachable(raster, x, y) else " (blocked)") if gaps else "")

    parts = [f"{w} {k} {x},{y} " + (f"via {v[0]},{v[1]}" if way == "via" else no_way(x, y))
             for w, k, x, y, way, v in route_entries(raster) if way != "straight"]
    return "Ways: " + ("; ".join(parts) or "all straight")


POINT_CLEAR = 1.0  # px: a grid cell a point can stand on lies this far outside the raster's `#` squares


@lru_cache(maxsize=64)
def _floor_labels(raster: str):
    """The raster's free floor for a point (action-grid cells `POINT_CLEAR` px outside the `#` squares),
    8-connected components, and the label of the gripper's cell (0 without a gripper): once per raster."""
    import cv2
    import numpy as np

    from ..core.scene import px_to_grid
    from ..core.shield import _raster_map

    rm = _raster_map(raster)
    _, lab = cv2.connectedComponents((rm.grid >= POINT_CLEAR).astype(np.uint8), connectivity=8)
    if rm.gripper is None:
        return lab, 0
    col, row = px_to_grid(*rm.gripper)
    return lab, int(lab[row, col])


def point_reachable(raster: str, x: int, y: int) -> bool:
    """Could a point (not the gripper) get from the gripper shown in `raster` to grid cell (x, y) over the
    raster's free floor, 8-connected on the action grid? False without a gripper in the raster."""
    lab, here = _floor_labels(raster)
    return bool(here) and here == lab[min(max(int(y), 0), GRID_H - 1), min(max(int(x), 0), GRID_W - 1)]


def _box(n, cc, rr) -> str:
    return (f"{int(cc.min()) * CELLS_X}-{int(cc.max()) * CELLS_X + CELLS_X - 1},"
            f"{int(rr.min()) * CELLS_Y}-{int(rr.max()) * CELLS_Y + CELLS_Y - 1} n{n}")


def blob_view(raster: str) -> str:
    """The "blobs" view of a raster (see the module docstring): three or four short lines."""
    grip, objects, targets, obstacles, _ = _read_blobs(raster)
    lines = [f"Gripper: {grip[0]},{grip[1]}" if grip else "Gripper: not seen"]
    lines.append("Objects: " + ("; ".join(f"{w} {x},{y}" for y, x, w in objects) or "none"))
    lines.append("Targets: " + ("; ".join(f"{w} {x},{y}" for y, x, w in targets) or "none"))
    lines.append("Obstacles: " + ("; ".join(_box(*b) for b in obstacles) or "none"))
    return "\n".join(lines)


def _enclosed(cells):
    """Cells of free floor (anything but obstacle) that no 4-connected path of free floor joins to the
    raster's border: the inside of a closed ring (a pocket a wall cuts off against the border is not:
    it reaches the border)."""
    import cv2
    import numpy as np

    from ..core.ascii import OBSTACLE

    free = (cells != OBSTACLE).astype(np.uint8)
    n, lab = cv2.connectedComponents(free, connectivity=4)
    border = set(np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))) - {0}
    inside = np.zeros(cells.shape, bool)
    for i in range(1, n):
        if i not in border:
            inside |= lab == i
    return inside


def slot_view(raster: str, ways: bool = False) -> str:
    """The "slots" view of a raster (see the module docstring): the blobs view with one slot per colour
    for objects and for targets ("none" when the raster shows none), and each obstacle blob with the
    raster borders it touches and whether it closes off free floor. With `ways` (the "ways" profile),
    each obstacle also lists its way points and each entity the gripper's straight way cannot take
    says "blocked"."""
    import cv2
    import numpy as np

    from ..core.ascii import BLUE, CLASS_NAMES, GREEN, RED

    grip, objects, targets, obstacles, cells = _read_blobs(raster)
    words = [CLASS_NAMES[c] for c in (RED, GREEN, BLUE)]

    def at(x, y):
        if ways and grip is not None and straight_way_blocked(cells, grip, (x, y)):
            return f"{x},{y} blocked"
        return f"{x},{y}"

    def slots(found):
        return "; ".join(w + " " + (" ".join(at(x, y) for y, x, c in found if c == w) or "none") for w in words)

    lines = [f"Gripper: {grip[0]},{grip[1]}" if grip else "Gripper: not seen",
             "Objects: " + slots(objects), "Targets: " + slots(targets)]
    inside = _enclosed(cells)
    around = cv2.dilate(inside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    rows, cols = cells.shape
    obs = []
    for n, cc, rr in obstacles:
        sides = [name for name, hit in (("top", rr.min() == 0), ("bottom", rr.max() == rows - 1),
                                        ("left", cc.min() == 0), ("right", cc.max() == cols - 1)) if hit]
        text = _box(n, cc, rr) + (" edge " + "+".join(sides) if sides else "")
        if around[rr, cc].any():
            text += " closed"
        obs.append(text)
    if ways:
        obs = [t + " ways " + (" ".join(f"{x},{y}" for x, y in pts) or "none")
               for t, pts in zip(obs, way_points_of(obstacles, cells))]
    lines.append("Obstacles: " + ("; ".join(obs) or "none"))
    return "\n".join(lines)


def history_entry(raw: object) -> str:
    """How one earlier model output appears in "Previous actions": its canonical DSL text when it
    parses (`MOVE( 3, 4 )` -> `MOVE(3,4)`), else the raw text stripped. `observation.history` applies
    it on every path, so a state gets the same prompt on every path."""

    action, _ = dsl.try_parse(raw)
    if action is not None:
        return dsl.format_action(action)
    return raw.strip() if isinstance(raw, str) else ""


# grid cells (10 px): the task's 30 px visit and place distances (core.scene); the grasp one plus the raster's rounding
VISIT_CELLS = PLACE_CELLS = 3
GRASP_CELLS = 5


def _near(points, x: float, y: float, reach: float) -> str | None:
    """The colour of the point of (y, x, colour) `points` nearest (x, y), if within `reach` cells."""
    best = min(((math.hypot(px - x, py - y), w) for py, px, w in points), default=None)
    return best[1] if best is not None and best[0] <= reach else None


def clause_progress(instruction: str, raster: str, actions: tuple[str, ...] = (),
                    frames: tuple[str, ...] = ()) -> int | None:
    """How many clauses of the instruction are done (`clause_state`'s first value), None where it reads none."""
    state = clause_state(instruction, raster, actions, frames)
    return None if state is None else state[0]


def clause_state(instruction: str, raster: str, actions: tuple[str, ...] = (),
                 frames: tuple[str, ...] = ()) -> tuple[int, str | None] | None:
    """(clauses done, colour of the object held or None): how many clauses of the instruction are done,
    read from the episode as the controller saw it: `frames` are the rasters the previous `actions` were taken from (oldest first), `raster` the current
    one. The gripper is where the last MOVE went (the first raster's gripper before any); the targets are
    read from the first raster (they do not move). A visit counts when a MOVE ends within `VISIT_CELLS`
    of the clause's target, a place when a DROP is made within `PLACE_CELLS` of it while holding the
    clause's object: the object nearest the gripper (within `GRASP_CELLS`) at the last PICK, or one
    hidden in its own colour's target there. In order: a clause done before its turn does not count, as
    in the task. None for an instruction `wording.template_clauses` does not read, or when the rasters of the
    previous actions are missing."""
    clauses = template_clauses(instruction)
    if clauses is None or len(frames) != len(actions):
        return None
    first = _read_blobs(frames[0] if frames else raster)
    targets = {w: (x, y) for y, x, w in first[2]}
    start_objects = {w for _, _, w in first[1]}
    grip, done, held = first[0], 0, None
    for i, action in enumerate(actions):
        if done == len(clauses):
            break
        kind, obj, tgt = clauses[done]
        at = targets.get(tgt)
        if action.startswith("MOVE("):
            m, _ = dsl.try_parse(action)
            grip = (m.x, m.y)
            if kind == "visit" and at is not None and math.dist(grip, at) <= VISIT_CELLS:
                done += 1
        elif action == "GRIP(PICK)" and held is None and grip is not None:
            held = _held_at_pick(frames[i], grip, targets, start_objects)
        elif action == "GRIP(DROP)":
            if kind == "place" and held == obj and grip is not None and at is not None \
                    and math.dist(grip, at) <= PLACE_CELLS:
                done += 1
            held = None
    return done, held


def _held_at_pick(frame: str, grip, targets: dict, start_objects: set) -> str | None:
    """The colour of the object a PICK from `grip` takes in `frame`: the object nearest the gripper within
    `GRASP_CELLS`, or one hidden in its own colour's target there (an object on the target of its colour is
    one blob with it)."""
    objects = _read_blobs(frame)[1]
    held = _near(objects, *grip, GRASP_CELLS)
    if held is None:
        shown = {w for _, _, w in objects}
        held = _near([(y, x, w) for w, (x, y) in targets.items() if w in start_objects and w not in shown],
                     *grip, GRASP_CELLS)
    return held


def episode_events(raster: str, actions: tuple[str, ...] = (),
                   frames: tuple[str, ...] = ()) -> tuple[tuple[tuple[str, ...], ...], str | None] | None:
    """What the episode's rasters show happened, in order, and the colour of the object held now (or None).

    Read as a camera user reads it, with no word of the instruction: `frames` are the rasters the previous
    `actions` were taken from (oldest first), `raster` the current one. The targets are those of the first
    raster (they do not move); the gripper is where the last MOVE went. Events: ("at", target colour) when a
    MOVE with nothing held ends within `VISIT_CELLS` of a target (once while it stays there); ("put",
    object, target) when a DROP of the held object is within `PLACE_CELLS` of a target, else ("dropped",
    object). The held object: the one a PICK took (the object nearest the gripper within `GRASP_CELLS`, or
    one hidden in its own colour's target), until a DROP. None when the rasters of the previous actions are missing."""
    if len(frames) != len(actions):
        return None
    first = _read_blobs(frames[0] if frames else raster)
    targets = {w: (x, y) for y, x, w in first[2]}
    start_objects = {w for _, _, w in first[1]}
    grip, held, events = first[0], None, []
    for i, action in enumerate(actions):
        if action.startswith("MOVE("):
            m, _ = dsl.try_parse(action)
            if m is None:
                continue
            grip = (m.x, m.y)
            if held is None:  # carried to a target, the object's DROP says what happened there
                events += [("at", w) for w, at in targets.items()
                           if math.dist(grip, at) <= VISIT_CELLS and (not events or events[-1] != ("at", w))]
        elif action == "GRIP(PICK)" and held is None and grip is not None:
            held = _held_at_pick(frames[i], grip, targets, start_objects)  # the Holding line says it
        elif action == "GRIP(DROP)" and held is not None:
            on = [w for w, at in targets.items() if grip is not None and math.dist(grip, at) <= PLACE_CELLS]
            events.append(("put", held, on[0]) if on else ("dropped", held))
            held = None
    return tuple(events), held


def _event_text(ev: tuple[str, ...]) -> str:
    if ev[0] == "at":
        return f"at {ev[1]} target"
    if ev[0] == "put":
        return f"put {ev[1]} on {ev[2]} target"
    return f"{ev[0]} {ev[1]}"


def facts_view(raster: str, actions: tuple[str, ...] = (), frames: tuple[str, ...] = ()) -> tuple[str, str]:
    """The `Events:` and `Holding:` lines of the "slots-facts" profile (`episode_events`), e.g.
    "Events: at red target; put blue on green target" and "Holding: nothing"."""
    read = episode_events(raster, actions, frames)
    if read is None:
        return "Events: unknown", "Holding: unknown"
    events, held = read
    return ("Events: " + ("; ".join(_event_text(e) for e in events) or "none"),
            "Holding: " + (f"{held} object" if held else "nothing"))


def _clause_text(kind: str, obj: str | None, tgt: str) -> str:
    return f"visit {tgt} target" if kind == "visit" else f"put {obj} on {tgt} target"


def next_view(instruction: str, raster: str, actions: tuple[str, ...] = (), frames: tuple[str, ...] = (),
              goal: bool = False) -> str:
    """The `Next:` line of the "slots-next" profile: the clause still to do, "(k of n)"; with `goal` (the
    "slots-goal" profile's), also the entity the clause needs next with its cell in the current raster
    (see the module docstring)."""
    clauses = template_clauses(instruction)
    state = clause_state(instruction, raster, actions, frames)
    if clauses is None or state is None:
        return "Next: unknown"
    done, held = state
    if done >= len(clauses):
        return "Next: done"
    kind, obj, tgt = clauses[done]
    line = f"Next: {_clause_text(kind, obj, tgt)} ({done + 1} of {len(clauses)})"
    if not goal:
        return line
    grip, objects, targets, _, _ = _read_blobs(raster)
    if kind == "place" and held != obj:
        found = [(x, y) for y, x, w in objects if w == obj]
        if not found:  # an object on its own colour's target is one blob with it (as clause_state reads)
            start = {w for _, _, w in _read_blobs(frames[0] if frames else raster)[1]}
            found = [(x, y) for y, x, w in targets if w == obj and obj in start]
        word = f"{obj} object"
    else:
        found = [(x, y) for y, x, w in targets if w == tgt]
        word = f"{tgt} target"
    if not found:
        return f"{line}, {word} not seen"
    if len(found) > 1 and grip is not None:  # several blobs of one colour: the nearest to the gripper shown
        found.sort(key=lambda p: math.dist(p, grip))
    return f"{line}, to {word} {found[0][0]},{found[0][1]}"


def user_message(instruction: str, raster: str, history: str | HistorySpec = DEFAULT_HISTORY,
                 actions: tuple[str, ...] = (), frames: tuple[str, ...] = (), profile: str = DEFAULT_PROFILE) -> str:
    """Text of the user turn."""
    spec = history if isinstance(history, HistorySpec) else HistorySpec.parse(history)
    profile = check_profile(profile)
    view = {"sparse": sparse_raster, "blobs": blob_view, "slots": slot_view, "slots-tail": slot_view,
            "slots-placed": slot_view, "slots-via": slot_view, "slots-next": slot_view, "slots-goal": slot_view,
            "slots-facts": slot_view,
            "raster": class_raster, "slots+raster": slots_and_raster, "ways": ways_view}.get(profile)
    placed = placed_view(raster, actions, frames) if profile == "slots-placed" else None
    ways = via_view(raster, gaps=profile in ("slots-goal", "slots-facts")) \
        if profile in ("slots-via", "slots-next", "slots-goal", "slots-facts") else None
    task = next_view(instruction, raster, actions, frames, goal=profile == "slots-goal") \
        if profile in READS_INSTRUCTION else None
    facts = facts_view(raster, actions, frames) if profile == "slots-facts" else None
    frames = frames[-spec.frames:] if spec.mode == "frames" else ()  # the only earlier rasters shown
    if view is not None:
        raster, frames = view(raster), tuple(view(f) for f in frames)
    history_lines = ["Previous actions: " + (" ".join(actions) if actions else "none")] if spec.mode != "none" else []
    history_lines += [f"Earlier image {i + 1}:\n{f}" for i, f in enumerate(frames)]
    if profile == "slots-tail":  # the episode's fixed lines first, what changes each step last
        grip, objects, targets, obstacles = raster.split("\n")
        return "\n".join([f"Instruction: {instruction}", obstacles, targets, *history_lines, objects, grip])
    if profile == "slots-placed":  # slots-tail with the task state before the lines that move
        grip, objects, targets, obstacles = raster.split("\n")
        return "\n".join([f"Instruction: {instruction}", obstacles, targets, *history_lines, placed, objects, grip])
    if profile == "slots-via":  # slots-tail with the ways, which change with the gripper, before it
        grip, objects, targets, obstacles = raster.split("\n")
        return "\n".join([f"Instruction: {instruction}", obstacles, targets, *history_lines, objects, ways, grip])
    if profile in ("slots-next", "slots-goal"):  # slots-via with the task state after the history
        grip, objects, targets, obstacles = raster.split("\n")
        return "\n".join([f"Instruction: {instruction}", obstacles, targets, *history_lines, task, objects, ways, grip])
    if profile == "slots-facts":  # slots-goal's lines less the instruction-derived Next line, and the episode's facts
        grip, objects, targets, obstacles = raster.split("\n")
        return "\n".join([f"Instruction: {instruction}", obstacles, targets, *history_lines, *facts, objects, ways, grip])
    return "\n".join([f"Instruction: {instruction}", *history_lines, f"Image:\n{raster}"])


def messages(instruction: str, raster: str, history: str | HistorySpec = DEFAULT_HISTORY,
             actions: tuple[str, ...] = (), frames: tuple[str, ...] = (), profile: str = DEFAULT_PROFILE) -> list[dict]:
    """The messages of one decision step (the prompt): system + user, or user only for the
    profiles without the system prompt. Every path reaches it through `observation.prompt`."""
    user = {"role": "user", "content": user_message(instruction, raster, history, actions, frames, profile)}
    if profile == "paper":
        return [{"role": "system", "content": SYSTEM_PROMPT}, user]
    return [user]


def vision_messages(messages: list[dict]) -> list[dict]:
    """The VLM form of a prompt: the user turn's final ASCII raster becomes one image part.

    The frame itself travels separately (the processor's `images`), one per prompt.
    """
    out = []
    for m in messages:
        content = m["content"]
        if m["role"] == "system" and content == SYSTEM_PROMPT:
            content = SYSTEM_PROMPT_VISION
        if m["role"] == "user" and isinstance(content, str) and "Image:\n" in content:
            head = content[: content.rindex("Image:\n")]
            content = [{"type": "text", "text": head + "Image:"}, {"type": "image"}]
        out.append({"role": m["role"], "content": content})
    return out


def record(prompt: list[dict], action: str) -> dict:
    """A conversational prompt-completion record: the dataset's `prompt` and `completion` columns."""
    return {"prompt": prompt, "completion": [{"role": "assistant", "content": action}]}
