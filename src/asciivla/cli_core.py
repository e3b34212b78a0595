"""Core commands: `scene`, `render`, `encode` (no torch, no model)."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import tyro

from . import ascii as ascii_mod
from . import render as render_mod
from .generate import generate_scene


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


def scene_main(argv: list[str]) -> int:
    a = tyro.cli(SceneArgs, args=argv, prog="asciivla scene")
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
    """output size relative to 1920x1080"""


def render_main(argv: list[str]) -> int:
    import cv2

    a = tyro.cli(RenderArgs, args=argv, prog="asciivla render")
    img = render_mod.render(generate_scene(a.seed, a.regime), scale=a.scale)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(a.out), img[..., ::-1]):
        print(f"could not write {a.out}", file=sys.stderr)
        return 1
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
    no_edges: bool = False
    """leave out the four edge characters"""


def encode_main(argv: list[str]) -> int:
    import cv2

    a = tyro.cli(EncodeArgs, args=argv, prog="asciivla encode")
    bgr = cv2.imread(str(a.image), cv2.IMREAD_COLOR)
    if bgr is None:
        print(f"asciivla encode: cannot read an image from {a.image}", file=sys.stderr)
        return 2
    try:
        raster = ascii_mod.encode(bgr[..., ::-1].copy(), a.cols, a.rows, edges=not a.no_edges)
    except ascii_mod.EncodeError as e:
        print(f"asciivla encode: {e}", file=sys.stderr)
        return 2
    print(ascii_mod.colorize_ansi(raster) if a.color else raster)
    if a.html:
        a.html.write_text(f"<!doctype html><meta charset=utf-8><body style='background:#111'>{ascii_mod.colorize_html(raster)}</body>")
    return 0
