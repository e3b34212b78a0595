"""RGB frame -> fixed-size, colour-aware ASCII raster (the paper's ASCII-as-vision interface).

Any RGB image (simulator frame or camera photo, any size) is cut into `cols` x `rows` cells. Every
pixel is classified by HSV rules into one of six classes; each cell takes the class with the largest
weighted pixel share, provided that share reaches `MIN_SHARE` (so thin X strokes survive), else it is
background. Background cells that touch an entity become one of four edge characters, which outline
every entity. Background is a space. The classification rules are integer-exact, so the fast kernel
and the NumPy reference agree bit for bit.

Palette (H in degrees, S and V in 0..1; S = (max-min)/max, V = max/255 of the RGB channels):

| class      | char | rule (first match wins)                                   |
|------------|------|-----------------------------------------------------------|
| obstacle   | `#`  | V < 0.30 (dark)                                           |
| gripper    | `@`  | S < 0.25 and V >= 0.80 (white)                            |
| background | ` `  | S < 0.35 (grey, any other brightness)                     |
| red        | `R`  | H < 20 or H >= 335                                        |
| green      | `G`  | 85 <= H < 160                                             |
| blue       | `B`  | 200 <= H < 260                                            |
| obstacle   | `#`  | any other saturated hue (yellow, purple, orange, cyan...) |
| edges      | `-` `|` `/` `\\` | background cell next to an entity: `-` above/below it, `|` left/right of it, `/` and `\\` at its corners |
"""

from __future__ import annotations

import numpy as np

BACKGROUND, GRIPPER, RED, GREEN, BLUE, OBSTACLE = range(6)
N_CLASSES = 6
CLASS_NAMES = ("background", "gripper", "red", "green", "blue", "obstacle")
CLASS_CHARS = (" ", "@", "R", "G", "B", "#")
EDGE_CHARS = ("-", "|", "/", "\\")
COLOR_CLASS = {"red": RED, "green": GREEN, "blue": BLUE}
CHARSET = "".join(CLASS_CHARS) + "".join(EDGE_CHARS) + "\n"

# Thresholds, integer form (see the palette table).
V_DARK = 77  # 0.30 * 255
V_WHITE = 204  # 0.80 * 255
S_WHITE_PCT = 25
S_SAT_PCT = 35
MIN_SHARE = 0.25  # a cell needs at least 25% of its pixels in a class to show it
# Task colours outrank the gripper and obstacles when cells are shared, so an object carried over
# the white gripper, or a thin target stroke beside an obstacle, stays visible.
CLASS_WEIGHT = np.array([0.0, 1.0, 1.5, 1.5, 1.5, 1.0])

DEFAULT_COLS, DEFAULT_ROWS = 96, 54


class EncodeError(ValueError):
    """An image the encoder cannot take (wrong shape or dtype, smaller than the raster)."""


def _check_image(rgb: np.ndarray, cols: int, rows: int) -> np.ndarray:
    if cols < 1 or rows < 1:
        raise EncodeError(f"a raster needs at least 1 column and 1 row, got {cols}x{rows}")
    if not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise EncodeError(f"expected an HxWx3 RGB array, got {getattr(rgb, 'shape', type(rgb))}")
    if rgb.dtype != np.uint8:
        raise EncodeError(f"expected uint8 pixels, got {rgb.dtype}")
    if rgb.shape[0] < rows or rgb.shape[1] < cols:
        raise EncodeError(f"image {rgb.shape[1]}x{rgb.shape[0]} is smaller than the {cols}x{rows} raster")
    return np.ascontiguousarray(rgb)


# ---- per-pixel classification ------------------------------------------------------------------


def classify_pixels(rgb: np.ndarray) -> np.ndarray:
    """Reference per-pixel classifier (NumPy, full resolution): HxWx3 uint8 -> HxW class ids."""
    c = rgb.astype(np.int32)
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    d = mx - mn
    dd = np.maximum(d, 1)
    # hue * d in "degrees times d", no division: same integer arithmetic as the fast kernel
    h = np.where(mx == r, 60 * (g - b), np.where(mx == g, 60 * (b - r) + 120 * dd, 60 * (r - g) + 240 * dd))
    h = np.where(h < 0, h + 360 * dd, h)
    out = np.full(r.shape, OBSTACLE, np.uint8)
    out[(h < 20 * dd) | (h >= 335 * dd)] = RED
    out[(h >= 85 * dd) & (h < 160 * dd)] = GREEN
    out[(h >= 200 * dd) & (h < 260 * dd)] = BLUE
    out[100 * d < S_SAT_PCT * mx] = BACKGROUND
    out[(100 * d < S_WHITE_PCT * mx) & (mx >= V_WHITE)] = GRIPPER
    out[mx < V_DARK] = OBSTACLE
    return out


def _cell_edges(n: int, k: int) -> np.ndarray:
    return (np.arange(k + 1) * n) // k


def cell_counts_reference(rgb: np.ndarray, cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS) -> np.ndarray:
    """Per-cell pixel counts of each class (rows x cols x N_CLASSES), NumPy reference."""
    rgb = _check_image(rgb, cols, rows)
    cls = classify_pixels(rgb)
    ys = np.searchsorted(_cell_edges(rgb.shape[0], rows), np.arange(rgb.shape[0]), side="right") - 1
    xs = np.searchsorted(_cell_edges(rgb.shape[1], cols), np.arange(rgb.shape[1]), side="right") - 1
    idx = (ys[:, None] * cols + xs[None, :]) * N_CLASSES + cls
    return np.bincount(idx.ravel(), minlength=rows * cols * N_CLASSES).reshape(rows, cols, N_CLASSES)


_kernel = None


def _get_kernel():
    """Compile (once, cached on disk) the fused classify-and-count kernel.

    Over 80 lines on purpose: the numba functions are defined inside it so that importing this module
    never needs numba or compiles anything; they are one kernel, read best together."""
    global _kernel
    if _kernel is None:
        from numba import njit

        @njit(cache=True, nogil=True, inline="always")
        def classify(r, g, b):  # pragma: no cover - compiled; same integer rules as classify_pixels
            mx = max(r, g, b)
            mn = min(r, g, b)
            d = mx - mn
            if mx < 77:
                return 5
            if 100 * d < 35 * mx:
                return 1 if (100 * d < 25 * mx and mx >= 204) else 0
            if mx == r:
                h = 60 * (g - b)
            elif mx == g:
                h = 60 * (b - r) + 120 * d
            else:
                h = 60 * (r - g) + 240 * d
            if h < 0:
                h += 360 * d
            if h < 20 * d or h >= 335 * d:
                return 2
            if h >= 85 * d and h < 160 * d:
                return 3
            if h >= 200 * d and h < 260 * d:
                return 4
            return 5

        @njit(cache=True, nogil=True, boundscheck=False)
        def count_kernel(img, xcell, ycell, rows, cols):  # pragma: no cover - compiled
            counts = np.zeros((rows, cols * 6), np.int32)
            height, width = img.shape[0], img.shape[1]
            flat = img.reshape(height, width * 3)
            xoff = xcell * 6
            pr, pg, pb, k = -1, -1, -1, 0
            for y in range(height):
                row = counts[ycell[y]]
                line = flat[y]
                for x in range(width):
                    r = np.int32(line[3 * x])
                    g = np.int32(line[3 * x + 1])
                    b = np.int32(line[3 * x + 2])
                    if r != pr or g != pg or b != pb:  # runs of one colour are classified once
                        pr, pg, pb = r, g, b
                        k = classify(r, g, b)
                    row[xoff[x] + k] += 1
            return counts.reshape(rows, cols, 6)

        @njit(cache=True, nogil=True, boundscheck=False)
        def count_tiled_kernel(flat, words, rows, cols, ch, cw):  # pragma: no cover - compiled
            # Exact tiling (H = rows*ch, W = cols*cw, 3*cw divisible by 4): a cell segment of a row
            # that is byte-identical to the same segment one row up adds that row's counts again.
            counts = np.zeros((rows, cols, 6), np.int32)
            prev = np.zeros((cols, 6), np.int32)
            wps = 3 * cw // 4
            pr, pg, pb, k = -1, -1, -1, 0
            for y in range(rows * ch):
                cy = y // ch
                for c in range(cols):
                    same = y > 0
                    if same:
                        for w in range(c * wps, (c + 1) * wps):
                            if words[y, w] != words[y - 1, w]:
                                same = False
                                break
                    if not same:
                        for j in range(6):
                            prev[c, j] = 0
                        for x in range(c * cw, (c + 1) * cw):
                            r = np.int32(flat[y, 3 * x])
                            g = np.int32(flat[y, 3 * x + 1])
                            b = np.int32(flat[y, 3 * x + 2])
                            if r != pr or g != pg or b != pb:
                                pr, pg, pb = r, g, b
                                k = classify(r, g, b)
                            prev[c, k] += 1
                    for j in range(6):
                        counts[cy, c, j] += prev[c, j]
            return counts

        @njit(cache=True, nogil=True, boundscheck=False)
        def count_ids_kernel(ids, words, xcell, ycell, rows, cols):  # pragma: no cover - compiled
            counts = np.zeros((rows, cols, 6), np.int32)
            nw = words.shape[1]
            for y in range(ids.shape[0]):
                cy = ycell[y]
                for w in range(nw):
                    if words[y, w] == 0:  # eight background pixels at once
                        continue
                    for x in range(8 * w, min(8 * w + 8, ids.shape[1])):
                        k = ids[y, x]
                        if k != 0:  # background is the rest of the cell, filled in below
                            counts[cy, xcell[x], k] += 1
            return counts

        _kernel = (count_kernel, count_ids_kernel, count_tiled_kernel)
    return _kernel


_cell_maps: dict[tuple[int, int, int, int], tuple[np.ndarray, np.ndarray]] = {}


def cell_counts(rgb: np.ndarray, cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS) -> np.ndarray:
    """Per-cell pixel counts of each class, full resolution, fused compiled kernel."""
    rgb = _check_image(rgb, cols, rows)
    h, w = rgb.shape[:2]
    if h % rows == 0 and w % cols == 0 and (3 * (w // cols)) % 4 == 0:
        flat = rgb.reshape(h, w * 3)
        return _get_kernel()[2](flat, flat.view(np.uint32), rows, cols, h // rows, w // cols)
    xs, ys = _maps(h, w, rows, cols)
    return _get_kernel()[0](rgb, xs, ys, rows, cols)


def _maps(h: int, w: int, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    key = (h, w, rows, cols)
    if key not in _cell_maps:
        ys = np.searchsorted(_cell_edges(h, rows), np.arange(h), side="right") - 1
        xs = np.searchsorted(_cell_edges(w, cols), np.arange(w), side="right") - 1
        _cell_maps[key] = (xs.astype(np.int32), ys.astype(np.int32))
    return _cell_maps[key]


def cell_counts_from_ids(ids: np.ndarray, cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS) -> np.ndarray:
    """Per-cell class counts from an image of class ids (H x W uint8), e.g. drawn by the simulator."""
    xs, ys = _maps(ids.shape[0], ids.shape[1], rows, cols)
    h, w = ids.shape
    if w % 8 == 0 and ids.flags.c_contiguous:
        padded = ids
    else:
        padded = np.zeros((h, -(-w // 8) * 8), np.uint8)
        padded[:, :w] = ids
    counts = _get_kernel()[1](padded, padded.view(np.uint64), xs, ys, rows, cols)
    area = np.diff(_cell_edges(ids.shape[0], rows))[:, None] * np.diff(_cell_edges(ids.shape[1], cols))[None, :]
    counts[..., 0] = area - counts[..., 1:].sum(axis=2)
    return counts


# ---- cells -> raster -----------------------------------------------------------------------------


def cells_from_counts(counts: np.ndarray) -> np.ndarray:
    """Cell class grid (rows x cols, uint8) from per-cell class counts."""
    share = counts / np.maximum(counts.sum(axis=2, keepdims=True), 1)
    score = share * CLASS_WEIGHT
    best = score.argmax(axis=2).astype(np.uint8)
    best[np.take_along_axis(share, best[..., None].astype(np.intp), axis=2)[..., 0] < MIN_SHARE] = BACKGROUND
    return best


def edge_codes(cells: np.ndarray) -> np.ndarray:
    """Edge character index (0..3) for background cells next to an entity, -1 elsewhere."""
    occ = np.pad((cells != BACKGROUND).astype(np.int16), 1)
    n, s = occ[:-2, 1:-1], occ[2:, 1:-1]
    w, e = occ[1:-1, :-2], occ[1:-1, 2:]
    nw, ne, sw, se = occ[:-2, :-2], occ[:-2, 2:], occ[2:, :-2], occ[2:, 2:]
    # Sobel gradient of occupancy: it points from the cell towards the entity.
    gx = (ne + 2 * e + se) - (nw + 2 * w + sw)
    gy = (sw + 2 * s + se) - (nw + 2 * n + ne)
    touched = (n + s + w + e + nw + ne + sw + se) > 0
    code = np.full(cells.shape, -1, np.int8)
    ax, ay = np.abs(gx), np.abs(gy)
    horiz = ay > 2 * ax  # entity above or below: a horizontal border
    vert = ax > 2 * ay
    diag = ~horiz & ~vert
    code[horiz] = 0
    code[vert] = 1
    code[diag & (gx * gy > 0)] = 2  # entity down-right or up-left of the cell
    code[diag & (gx * gy < 0)] = 3
    flat = diag & (gx * gy == 0)  # balanced pocket (e.g. entities on both sides)
    code[flat] = np.where((e + w)[flat] > (n + s)[flat], 1, 0)
    # A pocket between two arms of one shape (entity on opposite sides) stays blank, so an X keeps
    # its open shape instead of filling up with outline characters.
    pocket = ((n & s) | (e & w) | (ne & sw) | (nw & se)).astype(bool)
    code[~touched | pocket | (cells != BACKGROUND)] = -1
    return code


_CHAR_TABLE = np.array([ord(c) for c in CLASS_CHARS + EDGE_CHARS], np.uint8)


def raster_from_cells(cells: np.ndarray, edges: bool = True) -> str:
    """Render a cell class grid as the ASCII raster: `rows` lines of `cols` characters."""
    idx = cells.astype(np.int16)
    if edges:
        code = edge_codes(cells)
        idx = np.where(code >= 0, N_CLASSES + code, idx)
    chars = _CHAR_TABLE[idx]
    lines = np.concatenate([chars, np.full((chars.shape[0], 1), ord("\n"), np.uint8)], axis=1)
    return lines.tobytes()[:-1].decode("ascii")


def encode(rgb: np.ndarray, cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS, edges: bool = True) -> str:
    """Encode any RGB image (HxWx3 uint8) into the `cols` x `rows` ASCII raster."""
    return raster_from_cells(cells_from_counts(cell_counts(rgb, cols, rows)), edges)


def encode_reference(rgb: np.ndarray, cols: int = DEFAULT_COLS, rows: int = DEFAULT_ROWS, edges: bool = True) -> str:
    """Same as `encode`, through the NumPy reference path (slow; for tests and benchmarks)."""
    return raster_from_cells(cells_from_counts(cell_counts_reference(rgb, cols, rows)), edges)


_CELL_LUT = np.full(256, BACKGROUND, np.uint8)
_CELL_LUT[[ord(c) for c in CLASS_CHARS]] = np.arange(N_CLASSES, dtype=np.uint8)


def cells_from_raster(raster: str) -> np.ndarray:
    """Inverse view: class grid from a raster (edge characters become background)."""
    lines = raster.split("\n")
    if raster.isascii() and len({len(line) for line in lines}) == 1:  # the usual rectangle: one table lookup
        return _CELL_LUT[np.frombuffer("".join(lines).encode("ascii"), np.uint8).reshape(len(lines), -1)]
    lut = {c: i for i, c in enumerate(CLASS_CHARS)}
    return np.array([[lut.get(ch, BACKGROUND) for ch in line] for line in lines], np.uint8)


# ---- views for people ----------------------------------------------------------------------------

_ANSI = {"@": "97;1", "R": "91;1", "G": "92;1", "B": "94;1", "#": "33", "-": "90", "|": "90", "/": "90", "\\": "90"}
_HTML = {"@": "#f5f5f5", "R": "#ff5050", "G": "#40d060", "B": "#5a8cff", "#": "#c8a040"}


def colorize_ansi(raster: str) -> str:
    """The raster with ANSI colours, for a terminal."""
    out = []
    for line in raster.split("\n"):
        parts, prev = [], None
        for ch in line:
            code = _ANSI.get(ch)
            if code != prev:
                parts.append("\x1b[0m" if code is None else f"\x1b[0m\x1b[{code}m")
                prev = code
            parts.append(ch)
        parts.append("\x1b[0m")
        out.append("".join(parts))
    return "\n".join(out)


def colorize_html(raster: str) -> str:
    """The raster as a self-contained HTML <pre> block on a dark background."""
    import html

    rows = []
    for line in raster.split("\n"):
        row = []
        for ch in line:
            color = _HTML.get(ch, "#777")
            row.append(f'<span style="color:{color}">{html.escape(ch)}</span>' if ch != " " else " ")
        rows.append("".join(row))
    body = "\n".join(rows)
    return (
        '<pre style="background:#202020;color:#777;font:12px/1.0 monospace;padding:8px;display:inline-block">'
        f"{body}</pre>"
    )
