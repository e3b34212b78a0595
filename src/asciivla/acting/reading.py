"""The reading task: what a language model can read from an ASCII raster, scored against the simulator.

A reading lists what the prompt's entity lines (`prompts.slot_view`) list, in their vocabulary: the
gripper's cell, each object and each target with its colour word and its centre, and each obstacle with
its box, all in action-grid cells (192x108; one raster column or row is 2 cells):

    Gripper: 85,93
    Objects: red 134,46; green 168,74; blue 53,39
    Targets: red 9,9; green 135,9; blue 175,32
    Obstacles: 0-15,20-35; 80-91,30-43; 186-191,38-55

`reading_target` writes it from the simulator's ground truth, never from the raster: entity centres are
the grid cells of their exact positions (`scene.px_to_grid`), and the obstacle boxes are those of the
blobs of raster cells that the exact obstacle polygons cover by at least `ascii.MIN_SHARE` (the share at
which the raster shows a cell): obstacles that touch are one blob, as the raster shows them. A
model that reads perfectly therefore writes what `slot_view` would print for a flawless raster (its
"n<cells>", "edge" and "closed" notes left out). An entity the raster hides (an object on the target of
its own colour, which merges into it) is still in the truth: the reading scores what is there.

`parse_reading` reads a model's text (or `slot_view`'s own) tolerantly, `score_reading` compares two
readings, `aggregate` sums the scores of many states. `reading_states` draws states along teacher
rollouts, `ENCODINGS` are the ways the raster is shown to the reader (`encode`), and
`reading_prompt`/`reading_records` build the prompt and the prompt-completion training records.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from ..core.ascii import CLASS_CHARS, DEFAULT_COLS, DEFAULT_ROWS, MIN_SHARE
from ..core.scene import COLORS, HEIGHT, WIDTH, Scene, px_to_grid
from ..core.sim import State
from ..core.ways import CELLS_X, CELLS_Y
from . import prompts

INSTRUCTION = "List the gripper, objects, targets and obstacles."
TOLERANCE = 2  # grid cells (one raster cell) an entity may be off and still count as read
NEAR = 8  # grid cells (four raster cells): an entity this close counts as roughly placed ("near")
IOU_GOOD = 0.8  # an obstacle box read this well counts as read
MAX_NEW_TOKENS = 192  # a model's generation budget per reading (a ground-truth reading is 60-164 SmolLM2 tokens)


# ---- readings: the entity list, its text, its parser --------------------------------------------------


@dataclass(frozen=True)
class Reading:
    """An entity list in action-grid cells. Entities are (colour, x, y); obstacles (x0, x1, y0, y1), inclusive."""

    gripper: tuple[int, int] | None = None
    objects: tuple[tuple[str, int, int], ...] = ()
    targets: tuple[tuple[str, int, int], ...] = ()
    obstacles: tuple[tuple[int, int, int, int], ...] = ()


def _slots(found: tuple[tuple[str, int, int], ...]) -> str:
    """`slot_view`'s colour slots: red, green, blue, each with its centres or "none"."""
    return "; ".join(w + " " + (" ".join(f"{x},{y}" for c, x, y in sorted(found, key=lambda e: (e[2], e[1]))
                                         if c == w) or "none") for w in COLORS)


def format_reading(r: Reading) -> str:
    """The four lines of a reading, in `slot_view`'s order and form."""
    return "\n".join([
        f"Gripper: {r.gripper[0]},{r.gripper[1]}" if r.gripper else "Gripper: not seen",
        "Objects: " + _slots(r.objects),
        "Targets: " + _slots(r.targets),
        "Obstacles: " + ("; ".join(f"{x0}-{x1},{y0}-{y1}" for x0, x1, y0, y1 in r.obstacles) or "none"),
    ])


_KEY = re.compile(r"\b(gripper|objects?|targets?|obstacles?)\s*:", re.I)
# at most 6 digits: int() of a very long digit string raises, and no grid number has more than 3
_PAIR = r"(?<![\d-])(\d{1,6})\s*,\s*(\d{1,6})(?![\d-])"  # x,y (not a piece of a box x0-x1,y0-y1)
_ENTITY = re.compile(r"\b(red|green|blue)\b|" + _PAIR, re.I)
_OBSTACLE = re.compile(r"(\d{1,6})\s*-\s*(\d{1,6})\s*,\s*(\d{1,6})\s*-\s*(\d{1,6})")


def _entities(text: str) -> tuple[tuple[str, int, int], ...]:
    """Colour words and the x,y pairs after each ("red 1,2 3,4; green none"); pairs before any colour are dropped."""
    out, colour = [], None
    for m in _ENTITY.finditer(text):
        if m.group(1):
            colour = m.group(1).lower()
        elif colour is not None:
            out.append((colour, int(m.group(2)), int(m.group(3))))
    return tuple(out)


def parse_reading(text: object) -> Reading:
    """A reading from a model's text (or `slot_view`'s): each of the four sections ("Gripper:" up to the
    next key, on one line or several; the first of each) where it is found, with whatever is readable in
    it; anything else, or no text at all, parses to less, never to an error. Notes after an entry
    ("n36 edge left", "blocked", "ways ...") are ignored."""
    if not isinstance(text, str):
        return Reading()
    keys = list(_KEY.finditer(text))
    found: dict[str, str] = {}
    for m, after in zip(keys, keys[1:] + [None]):  # a section runs to the next key, on its line or a later one
        found.setdefault(m.group(1).lower().rstrip("s"), text[m.end():after.start() if after else len(text)])
    grip = None
    if "gripper" in found:
        m = re.search(_PAIR, found["gripper"])
        grip = (int(m.group(1)), int(m.group(2))) if m else None
    boxes = []
    for part in found.get("obstacle", "").split(";"):
        m = _OBSTACLE.search(part)
        if m:
            x0, x1, y0, y1 = map(int, m.groups())
            boxes.append((min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1)))
    return Reading(grip, _entities(found.get("object", "")), _entities(found.get("target", "")), tuple(boxes))


# ---- the ground truth ---------------------------------------------------------------------------------


_SHIFT = 4  # fixed-point bits of the polygon vertices, as the renderer draws them


def _covered_cells(scene: Scene, cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS):
    """Boolean rows x cols map of the raster cells whose pixels the obstacles' exact polygons cover by at
    least `MIN_SHARE` (the polygons filled at the workspace's full 1920x1080 pixels, holes left open)."""
    import cv2
    import numpy as np

    ch, cw = HEIGHT // rows, WIDTH // cols
    out = np.zeros((rows, cols), bool)
    if not scene.obstacles:
        return out
    canvas = np.zeros((HEIGHT, WIDTH), np.uint8)
    for ob in scene.obstacles:
        geom = ob.polygon
        rings = [geom.exterior, *geom.interiors]  # one call per obstacle: the parity fill leaves a ring's hole open
        cv2.fillPoly(canvas, [np.round(np.asarray(r.coords)[:-1] * (1 << _SHIFT)).astype(np.int32) for r in rings],
                     1, cv2.LINE_8, _SHIFT)
    # count only the cells under the obstacles' bounds (a pass over the whole canvas is most of the time)
    x0, y0, x1, y1 = np.array([ob.polygon.bounds for ob in scene.obstacles]).T
    c0, c1 = max(int(x0.min() // cw), 0), min(int(x1.max() // cw), cols - 1)
    r0, r1 = max(int(y0.min() // ch), 0), min(int(y1.max() // ch), rows - 1)
    if c0 <= c1 and r0 <= r1:
        crop = canvas[r0 * ch:(r1 + 1) * ch, c0 * cw:(c1 + 1) * cw]
        n = crop.reshape(r1 - r0 + 1, ch, c1 - c0 + 1, cw).sum(axis=(1, 3), dtype=np.int32)
        out[r0:r1 + 1, c0:c1 + 1] = n >= MIN_SHARE * ch * cw
    return out


def _obstacle_boxes(scene: Scene) -> tuple[tuple[int, int, int, int], ...]:
    """The boxes, in grid cells, of the blobs (8-connected, as `slot_view` reads them) of the raster cells
    that the obstacles cover (`_covered_cells`): obstacles that touch make one blob, and an obstacle that
    the raster's border or a gap cuts makes several. In `slot_view`'s order (top row first, then left)."""
    from ..core.ways import blobs

    return tuple((int(cc.min()) * CELLS_X, int(cc.max()) * CELLS_X + CELLS_X - 1,
                  int(rr.min()) * CELLS_Y, int(rr.max()) * CELLS_Y + CELLS_Y - 1)
                 for _, cc, rr in blobs(_covered_cells(scene), join=False))


def truth_reading(scene: Scene, state: State) -> Reading:
    """The reading of a state from the simulator's ground truth (module docstring); entities in the order
    `format_reading` writes them (red, green, blue; top first), so `parse_reading` gives it back equal."""
    def order(e):
        return COLORS.index(e[0]), e[2], e[1]

    objects = tuple(sorted(((c, *px_to_grid(*p)) for c, p in state.objects), key=order))
    targets = tuple(sorted(((t.color, *px_to_grid(t.x, t.y)) for t in scene.targets), key=order))
    return Reading(px_to_grid(*state.gripper), objects, targets, _obstacle_boxes(scene))


def reading_target(scene: Scene, state: State) -> str:
    """The text a perfect reader writes for a state: `format_reading(truth_reading(scene, state))`."""
    return format_reading(truth_reading(scene, state))


# ---- scores -------------------------------------------------------------------------------------------


def _iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """IoU of two inclusive grid-cell boxes (x0, x1, y0, y1)."""
    w = min(a[1], b[1]) - max(a[0], b[0]) + 1
    h = min(a[3], b[3]) - max(a[2], b[2]) + 1
    inter = max(w, 0) * max(h, 0)
    area = lambda r: (r[1] - r[0] + 1) * (r[3] - r[2] + 1)  # noqa: E731
    return inter / (area(a) + area(b) - inter) if inter else 0.0


def _kinded(r: Reading) -> list[tuple[str, str, int, int]]:
    """(kind, colour, x, y) of every entity; the gripper's colour is "white"."""
    out = [("gripper", "white", *r.gripper)] if r.gripper else []
    return out + [("object", *e) for e in r.objects] + [("target", *e) for e in r.targets]


def _match(truth, pred, same, tol: int = TOLERANCE) -> list[tuple[int, int]]:
    """Greedy one-to-one pairs (i, j) of true and predicted entities within `tol` grid cells on both axes
    for which `same(t, p)` holds, nearest first (ties: the right colour first, then list order)."""
    pairs = sorted((math.hypot(t[2] - p[2], t[3] - p[3]), t[1] != p[1], i, j)
                   for i, t in enumerate(truth) for j, p in enumerate(pred)
                   if same(t, p) and abs(t[2] - p[2]) <= tol and abs(t[3] - p[3]) <= tol)
    used_t, used_p, out = set(), set(), []
    for _, _, i, j in pairs:
        if i not in used_t and j not in used_p:
            used_t.add(i)
            used_p.add(j)
            out.append((i, j))
    return out


def score_reading(pred: Reading, truth: Reading) -> dict:
    """How well `pred` reads `truth`: counts, so that `aggregate` can sum them over states.

    Returns:
        entities/found (and per kind: gripper, objects, targets with _found): true entities, and those a
            predicted entity of the same kind and colour stands for within `TOLERANCE` grid cells on each
            axis (one-to-one, nearest first); missing (true entities not found) and extra (predicted ones
            that stand for none); near: true entities matched the same way within `NEAR` grid cells (four
            raster cells), the roughly placed ones;
        colour_checked/colour_right: true objects and targets that a predicted entity of the same kind
            lies within the tolerance of, whatever its colour, and how many of those have the right colour;
        obstacles, obstacle_iou (one IoU per true obstacle box, 0 when none matches; boxes paired
            greedily by IoU), obstacles_missing, obstacles_extra; perfect: every entity found, no extra
            entity, every obstacle read to IoU >= `IOU_GOOD` and no extra obstacle.
    """
    t, p = _kinded(truth), _kinded(pred)
    same = lambda a, b: a[0] == b[0] and a[1] == b[1]  # noqa: E731
    hits = _match(t, p, same)
    found = [t[i][0] for i, _ in hits]
    tt, pp = [e for e in t if e[0] != "gripper"], [e for e in p if e[0] != "gripper"]
    placed = _match(tt, pp, lambda a, b: a[0] == b[0])  # the right place, whatever the colour
    pairs = sorted(((_iou(a, b), i, j) for i, a in enumerate(truth.obstacles) for j, b in enumerate(pred.obstacles)),
                   key=lambda x: (-x[0], x[1], x[2]))
    ious, used = [0.0] * len(truth.obstacles), set()
    for v, i, j in pairs:
        if v > 0 and ious[i] == 0.0 and j not in used:
            ious[i] = v
            used.add(j)
    s = {
        "entities": len(t), "found": len(hits), "missing": len(t) - len(hits), "extra": len(p) - len(hits),
        "near": len(_match(t, p, same, NEAR)),
        "gripper": int(truth.gripper is not None), "gripper_found": found.count("gripper"),
        "objects": len(truth.objects), "objects_found": found.count("object"),
        "targets": len(truth.targets), "targets_found": found.count("target"),
        "colour_checked": len(placed), "colour_right": sum(tt[i][1] == pp[j][1] for i, j in placed),
        "obstacles": len(truth.obstacles), "obstacle_iou": [round(v, 4) for v in ious],
        "obstacles_missing": sum(v == 0.0 for v in ious), "obstacles_extra": len(pred.obstacles) - len(used),
    }
    s["perfect"] = (s["missing"] == 0 and s["extra"] == 0 and s["obstacles_extra"] == 0
                    and all(v >= IOU_GOOD for v in ious))
    return s


def span_overlaps(pred: Reading, truth: Reading) -> list[tuple[float, float]]:
    """(x, y) for each true obstacle box: the best overlap (1-D IoU, in grid cells) of its x span with any
    predicted box's x span and, separately, of its y span. `score_reading`'s IoU needs both axes at once; a
    reader that finds a box's rows and not its columns scores high in y and low in x here. A span is `_iou`'s
    box one cell thick on the other axis."""
    return [(max((_iou((x0, x1, 0, 0), (b[0], b[1], 0, 0)) for b in pred.obstacles), default=0.0),
             max((_iou((0, 0, y0, y1), (0, 0, b[2], b[3])) for b in pred.obstacles), default=0.0))
            for x0, x1, y0, y1 in truth.obstacles]


def position_errors(pred: Reading, truth: Reading) -> list[tuple[str, int, int]]:
    """(kind, |dx|, |dy|) in grid cells from each true entity to the nearest predicted entity of the same
    kind and colour (Chebyshev distance, not one-to-one); true entities with no such prediction are left
    out. How far off a reading is where `score_reading`'s one-cell tolerance counts it as missing."""
    p = _kinded(pred)
    out = []
    for kind, colour, x, y in _kinded(truth):
        near = [(max(abs(x - q[2]), abs(y - q[3])), abs(x - q[2]), abs(y - q[3])) for q in p
                if q[0] == kind and q[1] == colour]
        if near:
            _, dx, dy = min(near)
            out.append((kind, dx, dy))
    return out


_COUNTS = ("entities", "found", "near", "missing", "extra", "gripper", "gripper_found", "objects", "objects_found",
           "targets", "targets_found", "colour_checked", "colour_right", "obstacles", "obstacles_missing",
           "obstacles_extra")


def aggregate(scores: list[dict]) -> dict:
    """The scores of many states summed: the counts, and the rates (None where nothing was there to count).

    Returns:
        states, the summed counts of `score_reading`, entity_share (found / entities; near_share: near /
        entities, the share roughly placed, within four raster cells; and per kind
        gripper_share, objects_share, targets_share), colour_accuracy, obstacle_iou_median,
        obstacle_iou_good (share of true obstacles read to IoU >= `IOU_GOOD`), perfect (share of states).
    """
    import numpy as np

    out: dict = {"states": len(scores), **{k: int(sum(s[k] for s in scores)) for k in _COUNTS}}

    def rate(a, b):
        return out[a] / out[b] if out[b] else None

    ious = [v for s in scores for v in s["obstacle_iou"]]
    out.update(entity_share=rate("found", "entities"), near_share=rate("near", "entities"),
               gripper_share=rate("gripper_found", "gripper"), objects_share=rate("objects_found", "objects"),
               targets_share=rate("targets_found", "targets"),
               colour_accuracy=rate("colour_right", "colour_checked"),
               obstacle_iou_median=float(np.median(ious)) if ious else None,
               obstacle_iou_good=sum(v >= IOU_GOOD for v in ious) / len(ious) if ious else None,
               perfect=sum(bool(s["perfect"]) for s in scores) / len(scores) if scores else None)
    return out


# ---- states to read -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReadingState:
    """One state to read: where it comes from, its complexity (regime, obstacle count), and its raster."""

    id: str
    regime: str
    seed: int
    t: int
    n_obstacles: int
    scene: Scene
    state: State
    raster: str


def reading_states(split: str = "val", n: int = 200, start: int = 0, batch_size: int = 16) -> list[ReadingState]:
    """`n` states along teacher rollouts, the regimes in turn (state k from regime `REGIMES[k % 5]`): each
    regime's states are every step, in order, of its episodes on the seeds `split_seed(split, start + j)`,
    j = 0, 1, ... (the seeds `asciivla eval` gives each regime). An unreachable scene's episode is one
    state (the teacher declares at once), a reachable one several."""
    import math

    from ..core.scene import REGIMES
    from ..core.splits import split_seed
    from .policy import TeacherPolicy
    from .rollout import EpisodeSpec, run_episodes

    teacher = TeacherPolicy()
    per_regime = []
    for k, regime in enumerate(REGIMES):
        need = n // len(REGIMES) + (k < n % len(REGIMES))
        got: list[ReadingState] = []
        j = 0
        while len(got) < need:
            rate = len(got) / j if j else 1.0  # states per episode so far: run about as many episodes as needed
            specs = [EpisodeSpec(regime, split_seed(split, start + i))
                     for i in range(j, j + min(batch_size, math.ceil((need - len(got)) / max(rate, 1.0))))]
            j += len(specs)
            for log in run_episodes(teacher, specs, batch_size=len(specs)):
                got += [ReadingState(f"{regime}-{log.spec.seed}-t{s.t}", regime, log.spec.seed, s.t,
                                     len(log.scene.obstacles), log.scene, s.state, s.raster) for s in log.steps]
        per_regime.append(got[:need])
    return [per_regime[k % len(REGIMES)][k // len(REGIMES)] for k in range(n)]


# ---- encodings of the raster --------------------------------------------------------------------------

# "cells": one symbol per raster cell, separated by spaces. With the byte-level pre-tokenizers of
# SmolLM2 and Qwen3 each " x" is a token of its own and never merges with its neighbour (a run "RRRR"
# without spaces is two tokens "RR" "RR", "####" one), so every cell is exactly one token
# (tests/test_reading.py checks it with SmolLM2's tokenizer).
CELL_CHARS = (".",) + CLASS_CHARS[1:]  # background, gripper, red, green, blue, obstacle
_CELL_CLASS = {ch: k for k, ch in enumerate(CELL_CHARS)}


def paper_encoding(raster: str) -> str:
    """The "paper" encoding: the 96x54 raster itself, 54 lines (what the paper profile shows)."""
    return raster


def cells_encoding(raster: str) -> str:
    """The "cells" encoding: the raster's class map, one space-separated symbol per cell (`CELL_CHARS`)."""
    from ..core.ascii import cells_from_raster

    return "\n".join(" ".join(CELL_CHARS[k] for k in row) for row in cells_from_raster(raster).tolist())


def decode_cells(text: str):
    """The class map (rows x cols uint8) a "cells" or "cells-48" encoding holds."""
    import numpy as np

    return np.asarray([[_CELL_CLASS[ch] for ch in line.split(" ")] for line in text.split("\n")], np.uint8)


def coarse_cells(cells, factor: int = 2):
    """The class map at 1/`factor` of its size: each block of factor x factor cells takes the raster's own
    vote (`ascii.CLASS_WEIGHT`-weighted cell counts, the largest wins if it holds `MIN_SHARE` of the block)."""
    import numpy as np

    from ..core.ascii import CLASS_WEIGHT, N_CLASSES

    rows, cols = cells.shape[0] // factor, cells.shape[1] // factor
    blocks = cells[:rows * factor, :cols * factor].reshape(rows, factor, cols, factor).transpose(0, 2, 1, 3)
    counts = np.stack([(blocks == k).sum(axis=(2, 3)) for k in range(N_CLASSES)], axis=-1)
    best = (counts * CLASS_WEIGHT).argmax(axis=-1)  # background weighs 0: an empty block stays background
    keep = np.take_along_axis(counts, best[..., None], -1)[..., 0] >= MIN_SHARE * factor * factor
    return np.where(keep, best, 0).astype(np.uint8)


def cells48_encoding(raster: str) -> str:
    """The "cells-48" encoding: "cells" on a 48x27 grid (each symbol 2x2 raster cells, 4x4 grid cells)."""
    from ..core.ascii import cells_from_raster

    return "\n".join(" ".join(CELL_CHARS[k] for k in row) for row in coarse_cells(cells_from_raster(raster)).tolist())


RULER_WIDTH = 4  # characters of the row label ("106 ") before each raster row
RULER_EVERY = 5  # raster columns between two x labels (10 grid cells)


def rulers_encoding(raster: str) -> str:
    """The "rulers" encoding: the class raster (`prompts.class_raster`: edges left out, trailing blanks
    trimmed) under a header line holding the grid x of every `RULER_EVERY`-th column above it, each row
    after its grid y, so that a position is read off rather than counted. Lossless (`decode_rulers`)."""
    header = [" "] * (RULER_WIDTH + DEFAULT_COLS)
    for c in range(0, DEFAULT_COLS, RULER_EVERY):
        label = str(c * CELLS_X)
        header[RULER_WIDTH + c:RULER_WIDTH + c + len(label)] = label
    rows = [f"{r * CELLS_Y:>{RULER_WIDTH - 1}} {line}".rstrip() for r, line in
            enumerate(prompts.class_raster(raster).split("\n"))]
    return "\n".join(["".join(header).rstrip(), *rows])


def decode_rulers(text: str) -> str:
    """The raster a "rulers" encoding came from."""
    return prompts.full_raster("\n".join(line[RULER_WIDTH:] for line in text.split("\n")[1:]))


ENCODINGS = {"paper": paper_encoding, "cells": cells_encoding, "cells-48": cells48_encoding,
             "rulers": rulers_encoding}
LEGENDS = {
    "paper": "The image is the 96x54 ASCII raster: '@' is the white gripper, 'R' 'G' 'B' are red, green and blue "
             "entities (small filled blobs are objects, larger X shapes are targets), '#' are obstacles, "
             "'-' '|' '/' '\\' outline entities, spaces are free floor. One character is 2x2 grid cells.",
    "cells": "The image is 54 rows of 96 cells separated by spaces: '.' free floor, '@' the white gripper, 'R' 'G' 'B' "
             "red, green and blue entities (small blobs are objects, larger X shapes are targets), '#' obstacles. "
             "One cell is 2x2 grid cells.",
    "cells-48": "The image is 27 rows of 48 cells separated by spaces: '.' free floor, '@' the white gripper, 'R' 'G' "
                "'B' red, green and blue entities (small blobs are objects, larger X shapes are targets), '#' "
                "obstacles. One cell is 4x4 grid cells.",
    "rulers": "The image is the 96x54 ASCII raster without outlines: '@' the white gripper, 'R' 'G' 'B' red, green "
              "and blue entities (small blobs are objects, larger X shapes are targets), '#' obstacles, spaces free "
              "floor. The first line gives the grid x of every fifth column, each row starts with its grid y; one "
              "character is 2x2 grid cells.",
}
ANSWER = ("Answer with four lines in action-grid cells (x 0-191 to the right, y 0-107 down): 'Gripper: x,y', "
          "'Objects: red x,y; green x,y; blue x,y', 'Targets:' the same (none for a colour that is not there), "
          "'Obstacles: x0-x1,y0-y1; ...' (each obstacle's box, or none).")


def check_encoding(encoding: str) -> str:
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    return encoding


def encode(raster: str, encoding: str) -> str:
    """The raster in one of `ENCODINGS`."""
    return ENCODINGS[check_encoding(encoding)](raster)


def reading_prompt(raster: str, encoding: str) -> list[dict]:
    """The reading prompt of a raster: one user message, the instruction, the answer's form, the
    encoding's legend and the encoded raster."""
    text = encode(raster, encoding)
    return [{"role": "user", "content": f"Instruction: {INSTRUCTION}\n{ANSWER}\n{LEGENDS[encoding]}\nImage:\n{text}"}]


def reading_records(states: list[ReadingState], encoding: str) -> list[dict]:
    """Conversational prompt-completion records (`prompts.record`) of the reading task: the reading
    prompt of each state's raster, and its ground-truth reading as the completion."""
    return [prompts.record(reading_prompt(s.raster, encoding), reading_target(s.scene, s.state)) for s in states]
