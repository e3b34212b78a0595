"""The one prompt format, shared by data generation, training, inference and serving.

A chat of one or two messages: for the "paper" profile a system message that defines the action DSL and
the raster legend, then a user message with the instruction, the optional history and what the raster
shows; the assistant answers with a single action. Records keep the prompt and the action apart
(conversational prompt-completion form); both training engines, the Hugging Face `Trainer` with
`training.trainer.TextCollator` and `training.fast`, mask the prompt and compute the loss on the action only.

History modes (a single frame cannot tell a visited target from an unvisited one, nor whether the
gripper holds the object under it):
- "none": the paper's single-step formulation;
- "actions" (default): the episode's previous actions, oldest first;
- "frames:K": the previous actions plus the last K earlier rasters.

Where each line comes from. A user message is a sequence of named parts (`PARTS`), and every part says
what it derives from (`SOURCES`):
- "raster": the current ASCII raster alone. The entity lines, the class raster, the ways and gap verdicts
  are perception and geometry tools: code re-encodes what the picture shows, as it would for any camera
  frame (`slot_view`, `via_view`, `ways_view`, `class_raster`);
- "earlier rasters": the episode's rasters before this one, read the same way (`episode_events`: which
  targets the gripper stopped on, which object it put where, what it holds);
- "history": the DSL text of the actions that ran (`history_entry`);
- "instruction verbatim": the user's words, copied as they came. No part is computed from them.
The language is the model's: which entity each clause names, the order of the clauses, which are done,
when to grip and when to declare UNREACHABLE is the model's reading of the instruction. The one script
that reads the instruction with code is the prompt-rule baseline (`acting.rule`, the template grammar
on the "slots-facts" prompt), whose score says what the model adds.

Profiles (`PROFILE_SPECS`, the one place the parts are composed; a fine-tuned adapter records its
profile in meta.json, and eval, serve, play and deploy apply the same one):
- "paper" (the default for a model with no adapter): the system prompt, then the instruction, the
  history and the 96x54 raster as 54 lines: the paper's formulation;
- "ways" (`models/smollm2-135m-ascii-raster`): no system prompt; the raster with its edge characters
  left out and each row's trailing blanks trimmed (`class_raster`: lossless, `full_raster` gives the
  raster back, at about 30 % of the tokens), then the entity lines, whose obstacle entries also list
  their way-round points (`ways.way_points`: each corner of the obstacle's box moved `WAY_CELLS` out,
  kept where the gripper fits) and whose object and target entries say "blocked" when the gripper's
  straight way there crosses obstacle cells (the `ways` teacher picks its detours from the same list);
- "slots-facts" (the shipped default, `models/smollm2-135m-ascii`): no raster, the entity list read from
  it, in the order that keeps an episode's fixed lines first (instruction, obstacles, targets) and what
  changes each step last, so a decoder keeping the previous prompt's keys and values (`inference.lean`,
  llama.cpp) prefills only the tail. Objects and targets one slot per colour (red, green, blue) holding
  the colour's centres or "none"; each obstacle with the raster borders it touches ("edge top+left")
  and "closed" when it encloses free floor the border cannot reach; `Events:` and `Holding:`, what the
  episode's rasters show happened ("at red target; put blue on green target") and what the gripper took
  at its last PICK; `Ways:`, for each entity the straight way misses, the first waypoint of the path
  planned on the raster (the one the safety shield runs) or "no way (narrow gap)" / "no way (blocked)"
  (a point could still pass the `#` squares, or not even a point can); "all straight" when none.
Two wordings of one plan give "slots-facts" prompts that differ in the `Instruction:` line only
(tests/test_wording.py checks it along teacher episodes of every regime).

Retired: the profiles compact, sparse, blobs, slots, slots-tail, slots-placed, slots-via, slots-next,
slots-goal, raster and slots+raster, which no shipped or documented adapter reads (docs/ledger.md keeps
their increments' figures). "slots-next" and "slots-goal" had a `Next:` line parsed from the instruction;
that grammar now lives in `wording.template_clauses` for the prompt-rule policy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Callable

from ..core import dsl
from ..core.ascii import DEFAULT_COLS, DEFAULT_ROWS
from ..core.scene import GRID_H, GRID_W
from ..core.ways import CELLS_X, CELLS_Y, blobs, straight_way_blocked, way_points_of

PROMPT_VERSION = 1
DEFAULT_HISTORY = "actions"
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


def class_raster(raster: str) -> str:
    """The class raster (the "ways" profile's picture): the raster without its edge characters, each
    row's trailing blanks trimmed.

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
    """The `Ways:` line: "blue target 24,66 via 17,41" for each object and target the straight way misses
    (`route_entries`), "no way" when the raster holds none; with `gaps` (the "slots-facts" profile's),
    each "no way" also says what cuts it off: "(narrow gap)" or "(blocked)" (`point_reachable`)."""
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
    """The entity lines of a raster, read from it alone: "Gripper: x,y" (or "not seen"), one slot per
    colour for objects and for targets, each holding the colour's blob centres in grid cells or "none"
    (an instruction naming an absent entity points at a "none"), and each obstacle blob as its box and
    cell count with the raster borders it touches and whether it closes off free floor. With `ways` (the "ways" profile),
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


SOURCES = ("instruction verbatim", "history", "raster", "earlier rasters")


class _Step:
    """One decision step as the parts read it: the instruction, the current raster, the episode's
    previous actions and the rasters they were taken from (all of them, oldest first), the history mode
    and how the profile writes a raster. Each reading is made once per message."""

    def __init__(self, instruction: str, raster: str, actions: tuple[str, ...], frames: tuple[str, ...],
                 spec: HistorySpec, view: Callable[[str], str]):
        self.instruction, self.raster, self.actions, self.frames = instruction, raster, actions, frames
        self.spec, self.view = spec, view

    @cached_property
    def entities(self) -> dict[str, str]:
        """The `slot_view` lines by their heading: Gripper, Objects, Targets, Obstacles."""
        return {line.split(":", 1)[0]: line for line in slot_view(self.raster).split("\n")}

    @cached_property
    def facts(self) -> tuple[str, str]:
        return facts_view(self.raster, self.actions, self.frames)


@dataclass(frozen=True)
class Part:
    """A named piece of the user message: what it derives from (`SOURCES`) and its lines."""

    name: str
    sources: tuple[str, ...]
    lines: Callable[[_Step], list[str]]


def _previous_actions(s: _Step) -> list[str]:
    return [] if s.spec.mode == "none" else ["Previous actions: " + (" ".join(s.actions) if s.actions else "none")]


def _earlier_images(s: _Step) -> list[str]:
    shown = s.frames[-s.spec.frames:] if s.spec.mode == "frames" else ()
    return [f"Earlier image {i + 1}:\n{s.view(f)}" for i, f in enumerate(shown)]


PARTS = {part.name: part for part in (
    Part("instruction", ("instruction verbatim",), lambda s: [f"Instruction: {s.instruction}"]),
    Part("previous actions", ("history",), _previous_actions),
    Part("earlier images", ("earlier rasters",), _earlier_images),  # with history frames:K only
    Part("image", ("raster",), lambda s: [f"Image:\n{s.view(s.raster)}"]),
    Part("gripper", ("raster",), lambda s: [s.entities["Gripper"]]),
    Part("objects", ("raster",), lambda s: [s.entities["Objects"]]),
    Part("targets", ("raster",), lambda s: [s.entities["Targets"]]),
    Part("obstacles", ("raster",), lambda s: [s.entities["Obstacles"]]),
    Part("events", ("earlier rasters", "history"), lambda s: [s.facts[0]]),
    Part("holding", ("earlier rasters", "history"), lambda s: [s.facts[1]]),
    Part("ways", ("raster",), lambda s: [via_view(s.raster, gaps=True)]),
)}


@dataclass(frozen=True)
class Profile:
    """A prompt profile: its parts in order, how it writes a raster (the current one in an `image` part,
    each earlier one shown), whether the system prompt comes first, and what a model reading it sees, in
    words (the demo, eval and the model card say it)."""

    name: str
    parts: tuple[str, ...]
    view: Callable[[str], str]
    system: bool
    reads: str


def _as_is(raster: str) -> str:
    return raster


PROFILE_SPECS = {p.name: p for p in (
    Profile("paper", ("instruction", "previous actions", "earlier images", "image"), _as_is, True,
            "the 96x54 ASCII raster (after the paper's system prompt)"),
    Profile("ways", ("instruction", "previous actions", "earlier images", "image"), ways_view, False,
            "the 96x54 ASCII raster (class characters) and an entity list parsed from it, with way-round "
            "points beside each obstacle and which entities the straight way reaches"),
    Profile("slots-facts", ("instruction", "obstacles", "targets", "previous actions", "earlier images", "events",
                            "holding", "objects", "ways", "gripper"), slot_view, False,
            "an entity list parsed from the ASCII raster (gripper, objects, targets, obstacle boxes), "
            "not the raster itself, with the first waypoint of a path planned on the raster for each entity "
            "the straight way misses (or whether a narrow gap or a wall cuts it off), and what the episode's "
            "rasters show happened (targets reached, objects picked and put down, what the gripper holds); "
            "the instruction verbatim"),
)}
PROFILES = tuple(PROFILE_SPECS)
DEFAULT_PROFILE = "paper"
READS = {name: p.reads for name, p in PROFILE_SPECS.items()}
# profiles whose prompt reads the episode's earlier rasters whatever the history mode (the rasters must travel with it)
EARLIER_RASTERS = tuple(name for name, p in PROFILE_SPECS.items()
                        if any("earlier rasters" in PARTS[n].sources for n in p.parts if n != "earlier images"))


RETIRED = ("compact", "sparse", "blobs", "slots", "slots-tail", "slots-placed", "slots-via", "slots-next", "slots-goal",
           "raster", "slots+raster")


def check_profile(profile: str) -> str:
    if profile in RETIRED:
        raise ValueError(f"prompt profile {profile!r} is retired (increment 22): an adapter trained on it runs with the "
                         f"asciivla commit that shipped it (docs/results.md, 'Reproduce'); profiles now: {', '.join(PROFILES)}")
    if profile not in PROFILE_SPECS:
        raise ValueError(f"prompt profile must be one of {', '.join(PROFILES)}, got {profile!r}")
    return profile


def user_message(instruction: str, raster: str, history: str | HistorySpec = DEFAULT_HISTORY,
                 actions: tuple[str, ...] = (), frames: tuple[str, ...] = (), profile: str = DEFAULT_PROFILE) -> str:
    """Text of the user turn: the profile's parts, in its order (`PROFILE_SPECS`)."""
    spec = history if isinstance(history, HistorySpec) else HistorySpec.parse(history)
    prof = PROFILE_SPECS[check_profile(profile)]
    step = _Step(instruction, raster, tuple(actions), tuple(frames), spec, prof.view)
    return "\n".join(line for name in prof.parts for line in PARTS[name].lines(step))


def messages(instruction: str, raster: str, history: str | HistorySpec = DEFAULT_HISTORY,
             actions: tuple[str, ...] = (), frames: tuple[str, ...] = (), profile: str = DEFAULT_PROFILE) -> list[dict]:
    """The messages of one decision step (the prompt): system + user, or user only for the
    profiles without the system prompt. Every path reaches it through `observation.prompt`."""
    user = {"role": "user", "content": user_message(instruction, raster, history, actions, frames, profile)}
    if PROFILE_SPECS[profile].system:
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
