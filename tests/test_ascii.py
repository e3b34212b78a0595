from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from asciivla.core import ascii as A
from asciivla.core import render, sim
from asciivla.core.scene import REGIMES, MovableObject, Target
from asciivla.core.scenes import generate_scene

GOLDEN_DIR = Path(__file__).parent / "artifacts" / "golden"
GOLDEN = [(3, "simple"), (8, "complex"), (21, "blocked"), (34, "narrow"), (55, "undefined")]


def grid(raster: str) -> np.ndarray:
    return np.array([list(line) for line in raster.split("\n")])


@pytest.mark.parametrize("seed,regime", GOLDEN)
def test_golden_rasters(seed, regime):
    expected = (GOLDEN_DIR / f"{regime}_{seed}.txt").read_text().rstrip("\n")
    frame = render.render(generate_scene(seed, regime))
    assert A.encode(frame) == expected
    assert render.encode_scene(generate_scene(seed, regime)) == expected  # the fast path agrees exactly


def test_raster_shape_and_charset():
    r = A.encode(render.render(generate_scene(2, "complex")))
    lines = r.split("\n")
    assert len(lines) == 54 and all(len(line) == 96 for line in lines)
    assert set(r) <= set(A.CHARSET)
    small = A.encode(render.render(generate_scene(2)), cols=48, rows=27)
    assert [len(line) for line in small.split("\n")] == [48] * 27


def test_all_background_is_spaces():
    for rgb in [(128, 128, 120), (150, 150, 150), (100, 105, 95)]:
        img = np.empty((1080, 1920, 3), np.uint8)
        img[:] = rgb
        assert A.encode(img) == "\n".join([" " * 96] * 54)
    odd = np.full((333, 517, 3), 128, np.uint8)  # any size
    assert set(A.encode(odd)) <= {" ", "\n"}


def test_kernel_matches_numpy_reference_on_random_images():
    rng = np.random.default_rng(0)
    for shape in [(54, 96), (200, 300), (1080, 1920), (540, 960), (333, 517)]:
        img = rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
        img[: shape[0] // 2, : shape[1] // 3] = (215, 45, 45)  # uniform runs exercise the row-reuse path
        img[shape[0] // 2 :: 7] = 128
        assert np.array_equal(A.cell_counts(img), A.cell_counts_reference(img)), shape


def test_palette_rules_on_nominal_colours():
    cases = {
        (215, 45, 45): A.RED, (50, 175, 70): A.GREEN, (50, 90, 215): A.BLUE, (240, 240, 240): A.GRIPPER,
        (128, 128, 120): A.BACKGROUND, (45, 45, 50): A.OBSTACLE, (210, 185, 40): A.OBSTACLE, (125, 50, 165): A.OBSTACLE,
    }
    img = np.array([list(cases)], np.uint8)
    assert list(A.classify_pixels(img)[0]) == list(cases.values())


def test_encode_rejects_bad_input():
    with pytest.raises(A.EncodeError):
        A.encode(np.zeros((10, 10), np.uint8))
    with pytest.raises(A.EncodeError):
        A.encode(np.zeros((100, 100, 3), np.float32))
    with pytest.raises(A.EncodeError):
        A.encode(np.zeros((20, 40, 3), np.uint8))  # smaller than the raster


def _class_cells(raster, cls):
    return grid(raster) == A.CLASS_CHARS[cls]


@pytest.mark.parametrize("regime", REGIMES)
def test_every_entity_is_visible(regime):
    for seed in range(100, 140):
        s = generate_scene(seed, regime)
        cells = A.cells_from_counts(A.cell_counts(render.render(s, scale=0.5), 96, 54))
        for e in list(s.objects) + list(s.targets):
            col, row = int(e.x // 20), int(e.y // 20)
            window = cells[max(row - 2, 0):row + 3, max(col - 2, 0):col + 3]
            assert (window == A.COLOR_CLASS[e.color]).any(), (seed, regime, e)
        col, row = int(s.gripper.x // 20), int(s.gripper.y // 20)
        assert (cells[max(row - 1, 0):row + 2, max(col - 1, 0):col + 2] == A.GRIPPER).any()


def _blob_stats(cells, cls, x, y):
    col, row = int(x // 20), int(y // 20)
    win = cells[max(row - 5, 0):row + 6, max(col - 5, 0):col + 6] == cls
    rr, cc = np.nonzero(win)
    h, w = rr.max() - rr.min() + 1, cc.max() - cc.min() + 1
    return len(rr), h, w


def test_objects_and_targets_of_one_colour_differ_in_shape():
    rng = np.random.default_rng(1)
    base = generate_scene(0)
    for i in range(40):
        color = ["red", "green", "blue"][i % 3]
        o = MovableObject(color, 400.0 + rng.uniform(0, 20), 500.0 + rng.uniform(0, 20), float(rng.uniform(15, 21)), (215, 45, 45))
        t = Target(color, 1300.0 + rng.uniform(0, 20), 500.0 + rng.uniform(0, 20), float(rng.uniform(55, 70)),
                   float(rng.uniform(8, 11)), float(rng.uniform(0, 90)), (215, 45, 45))
        o = replace(o, rgb=render_rgb(color, rng))
        t = replace(t, rgb=render_rgb(color, rng))
        s = replace(base, objects=(o,), targets=(t,), obstacles=())
        cells = A.cells_from_counts(A.cell_counts(render.render(s), 96, 54))
        n_o, h_o, w_o = _blob_stats(cells, A.COLOR_CLASS[color], o.x, o.y)
        n_t, h_t, w_t = _blob_stats(cells, A.COLOR_CLASS[color], t.x, t.y)
        assert max(h_o, w_o) <= 3, "an object is a small blob, at most 3x3 cells"
        assert min(h_t, w_t) >= 4, "a target spans at least 4x4 cells"
        assert n_t / (h_t * w_t) <= 0.7, "a target is an open X, not a filled blob"


def render_rgb(color, rng):
    from asciivla.core.scenes import NOMINAL_RGB

    return tuple(int(v) for v in np.clip(np.array(NOMINAL_RGB[color]) + rng.integers(-18, 19, 3), 0, 255))


def test_carried_object_stays_visible_over_the_gripper():
    checked = 0
    for seed in range(30):
        s = generate_scene(seed, "simple")
        if not s.objects:
            continue
        o = s.objects[0]
        st = sim.initial_state(s)
        st = replace(st, gripper=(o.x, o.y))
        st, res = sim.step(s, st, "GRIP(PICK)")
        assert st.held == o.color
        st, res = sim.step(s, st, f"MOVE({96},{54})")
        if res.outcome is sim.Outcome.COLLISION:
            continue
        cells = A.cells_from_raster(render.encode_scene(s, st))
        assert (cells[26:29, 47:50] == A.COLOR_CLASS[o.color]).any()
        assert (cells[24:31, 45:52] == A.GRIPPER).any()
        checked += 1
    assert checked >= 10


def test_camera_like_photo_keeps_task_colours():
    """Noise, blur, a lighting gradient and off-nominal colours: the task colours still classify."""
    rng = np.random.default_rng(3)
    s = generate_scene(12, "complex")
    clean = render.render(s)
    expected = A.cells_from_counts(A.cell_counts(clean))
    img = clean.astype(np.float32)
    gain = np.linspace(0.8, 1.15, img.shape[1])[None, :, None] * np.linspace(0.9, 1.05, img.shape[0])[:, None, None]
    img = img * gain + rng.normal(0, 8, img.shape)
    img = cv2.GaussianBlur(np.clip(img, 0, 255).astype(np.uint8), (5, 5), 1.5)
    got = A.cells_from_counts(A.cell_counts(img))
    for cls in (A.RED, A.GREEN, A.BLUE):
        want = expected == cls
        if want.sum() == 0:
            continue
        recall = (got[want] == cls).mean()
        precision = (expected[got == cls] == cls).mean()
        assert recall >= 0.85 and precision >= 0.85, (A.CLASS_NAMES[cls], recall, precision)


def test_colour_views():
    r = render.encode_scene(generate_scene(4))
    ansi = A.colorize_ansi(r)
    assert "\x1b[" in ansi and ansi.replace("\x1b[0m", "").count("\n") == r.count("\n")
    html = A.colorize_html(r)
    assert html.startswith("<pre") and "span" in html
