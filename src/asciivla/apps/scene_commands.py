"""`asciivla scene | render | encode`: a generated scene (JSON or ASCII), its frame, the raster of
any image. No torch, no model."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from ..core import ascii as ascii_mod
from ..core import render as render_mod
from ..core.cli_args import parse_args
from ..core.errors import InputError, require
from ..core.scene import REGIMES
from ..core.scenes import generate_scene
from ..core.splits import SPLIT_SIZE

MAX_SCALE = 4.0  # 7680x4320: larger frames only exhaust memory


def check_scene_args(seed: int, regime: str) -> None:
    """Refuse a seed outside the three splits or an unknown regime (before anything is generated)."""
    require(0 <= seed < 3 * SPLIT_SIZE, f"--seed {seed}: a seed lies in [0, {3 * SPLIT_SIZE}) "
                                        "(train [0, 1e9), val [1e9, 2e9), test [2e9, 3e9))")
    require(regime in REGIMES, f"--regime {regime!r}: choose one of {', '.join(REGIMES)}")


def read_rgb(path: Path):
    """An image file as an RGB uint8 array; `InputError` naming the file when it is missing or not an image."""
    import cv2
    import numpy as np

    path = Path(path)
    require(path.exists(), f"cannot read {path}: no such file")
    require(path.is_file(), f"cannot read {path}: not a file")
    raw = np.fromfile(path, np.uint8)  # decoded from memory: no OpenCV warning line for a bad path
    bgr = cv2.imdecode(raw, cv2.IMREAD_COLOR) if raw.size else None
    require(bgr is not None, f"cannot read {path}: not an image file OpenCV can decode")
    return bgr[..., ::-1].copy()


@dataclass
class SceneArgs:
    """Print the generated scene of a seed."""

    seed: int = 0
    """scene seed (train 0..1e9-1, val 1e9.., test 2e9..)"""
    regime: str = "simple"
    """simple | complex | blocked | narrow | undefined"""
    json: bool = False
    """print the scene as versioned JSON instead of its ASCII raster"""
    color: bool = False
    """colour the raster with ANSI codes"""

    def __post_init__(self):
        check_scene_args(self.seed, self.regime)


def scene_main(argv: list[str]) -> int:
    a = parse_args(SceneArgs, argv, "scene")
    s = generate_scene(a.seed, a.regime)
    if a.json:
        print(s.to_json(indent=2))
        return 0
    raster = render_mod.encode_scene(s)
    print(f"# seed {s.seed}  regime {s.regime}  label {s.label}\n# {s.instruction}")
    print(ascii_mod.colorize_ansi(raster) if a.color else raster)
    return 0


@dataclass
class RenderArgs:
    """Render the scene of a seed to a PNG (1920x1080 RGB)."""

    out: Path
    """output PNG path"""
    seed: int = 0
    """scene seed"""
    regime: str = "simple"
    """simple | complex | blocked | narrow | undefined"""
    scale: float = 1.0
    """output size relative to 1920x1080 (0 < scale <= 4)"""

    def __post_init__(self):
        check_scene_args(self.seed, self.regime)
        require(0 < self.scale <= MAX_SCALE, f"--scale {self.scale}: must be > 0 and at most {MAX_SCALE:g}")


def render_main(argv: list[str]) -> int:
    import cv2

    a = parse_args(RenderArgs, argv, "render")
    require(cv2.haveImageWriter(str(a.out)), f"--out {a.out}: OpenCV writes no {a.out.suffix or 'extension-less'} "
                                             "images; use .png (or .jpg, .bmp, .tif)")
    try:
        a.out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out {a.out}: cannot create the folder {a.out.parent} ({e.strerror})") from e
    img = render_mod.render(generate_scene(a.seed, a.regime), scale=a.scale)
    require(bool(cv2.imwrite(str(a.out), img[..., ::-1])), f"--out {a.out}: could not write the image there")
    print(a.out)
    return 0


@dataclass
class EncodeArgs:
    """Print the ASCII raster of any image file (PNG, JPEG, ...)."""

    image: tyro.conf.Positional[Path]
    """image to encode"""
    cols: int = ascii_mod.DEFAULT_COLS
    """raster width in characters"""
    rows: int = ascii_mod.DEFAULT_ROWS
    """raster height in lines"""
    color: bool = False
    """colour the raster with ANSI codes"""
    html: Path | None = None
    """also write a colourised HTML view here"""
    edges: bool = True
    """draw the four edge characters around entities (--no-edges leaves them out)"""

    def __post_init__(self):
        require(self.cols >= 1, f"--cols {self.cols}: the raster needs at least 1 column")
        require(self.rows >= 1, f"--rows {self.rows}: the raster needs at least 1 row")


def encode_main(argv: list[str]) -> int:
    a = parse_args(EncodeArgs, argv, "encode")
    rgb = read_rgb(a.image)
    try:
        raster = ascii_mod.encode(rgb, a.cols, a.rows, edges=a.edges)
    except ascii_mod.EncodeError as e:
        print(f"asciivla encode: {e}", file=sys.stderr)
        return 2
    print(ascii_mod.colorize_ansi(raster) if a.color else raster)
    if a.html:
        a.html.write_text(f"<!doctype html><meta charset=utf-8><body style='background:#111'>{ascii_mod.colorize_html(raster)}</body>")
    return 0
