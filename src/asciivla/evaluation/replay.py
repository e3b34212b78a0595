"""Episode replays: re-simulate a recorded episode and draw what happened, frame by frame.

An eval run's `episodes.jsonl` holds each episode's (regime, seed) and raw outputs; the scene is
regenerated from the seed and the raw outputs are stepped through the simulator again, so every
state is exact (checked against the recorded gripper positions). One frame per decision shows,
side by side: the RGB frame with the policy's path so far (orange; a collided move in red) and the
teacher's own path from the initial state (cyan), the colourised ASCII raster the policy saw, and
a text strip with the instruction, the raw output, the parsed action, the teacher's action for the
same state and the outcome. In a shielded run (`--shield`) a step the shield changed also shows the
refused proposal (a thin magenta arrow) and a line with what ran instead. Frames go to a GIF (imageio) or an MP4 (OpenCV's writer, no extra
dependency). `asciivla replay RUN_DIR` writes one replay per episode, failures first.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from tyro.conf import Positional

from ..acting.rollout import shielded_step
from ..core import dsl, jsonl, render, sim
from ..core.cli_args import parse_args
from ..core.scene import Scene, grid_to_px
from ..core.scenes import generate_scene

FONT_PATHS = ("/usr/share/fonts/truetype/dejavu/DejaVuSansMono.ttf",
              "/usr/share/fonts/TTF/DejaVuSansMono.ttf",
              "/usr/share/fonts/dejavu/DejaVuSansMono.ttf")
POLICY_RGB = (255, 150, 0)
TEACHER_RGB = (0, 220, 255)
COLLIDE_RGB = (255, 40, 40)
SHIELD_RGB = (255, 80, 255)
PANEL_BG = (32, 32, 32)
TEXT_RGB = (225, 225, 225)
_ASCII_RGB = {"@": (245, 245, 245), "R": (255, 80, 80), "G": (64, 208, 96), "B": (90, 140, 255), "#": (200, 160, 64)}
_DIM_RGB = (120, 120, 120)


@dataclass
class Replay:
    """One episode, re-simulated: `states[i]` is the state before step i; `states[-1]` the final one."""

    scene: Scene
    record: dict
    states: list[sim.State]
    raws: list[str]
    actions: list[str | None]
    events: list[str]
    teacher_actions: list[str | None] = field(default_factory=list)  # teacher's action for states[i]
    teacher_path: list[tuple[float, float]] = field(default_factory=list)
    divergence: int | None = None  # first step whose action != the teacher's, None if it never diverged

    @property
    def outcome(self) -> str:
        return self.states[-1].outcome.value

    @property
    def success(self) -> bool:
        return sim.is_success(self.scene, self.states[-1])


read_jsonl = jsonl.read_jsonl  # the records of an `episodes.jsonl` (the one reader, `asciivla.core.jsonl`)


def gallery_order(records: list[dict]) -> list[dict]:
    """Failures first (spread over regimes), then successes; stable within each group."""
    def key(ir):
        i, r = ir
        return (bool(r.get("success")), _round_robin[i])

    # Interleave regimes so a capped gallery still shows every regime's failures.
    seen: dict[tuple, int] = {}
    _round_robin = []
    for r in records:
        k = (bool(r.get("success")), r.get("regime"))
        _round_robin.append(seen.get(k, 0))
        seen[k] = seen.get(k, 0) + 1
    return [r for _, r in sorted(enumerate(records), key=key)]


def teacher_path(scene: Scene, state: sim.State | None = None, teacher=None) -> list[tuple[float, float]]:
    """Gripper positions of the teacher rolled out from `state` (default: the initial state)."""
    from ..core.teacher import Teacher

    t = teacher or Teacher(scene)
    st = sim.initial_state(scene) if state is None else state
    path = [st.gripper]
    while not st.done:
        st, _ = sim.step(scene, st, t.action(st))
        if st.gripper != path[-1]:
            path.append(st.gripper)
    return path


def resimulate(record: dict, with_teacher: bool = True) -> Replay:
    """Rebuild an episode from its `episodes.jsonl` record (scene from the seed, states by re-stepping)."""
    scene = generate_scene(int(record["seed"]), record["regime"])
    st = sim.initial_state(scene)
    states, raws, actions, events = [st], [], [], []
    for i, s in enumerate(record["steps"]):
        if st.done:
            raise ValueError(f"episode {record['regime']}/{record['seed']}: step {i} after the episode ended")
        g = s.get("gripper")
        if g is not None and math.dist(g, st.gripper) > 1.0:
            raise ValueError(f"episode {record['regime']}/{record['seed']}: step {i} re-simulates to gripper "
                             f"{st.gripper}, the record says {g}")
        sh = s.get("shield") or {}  # a shielded run: what ran is the shield's waypoint, or nothing (a stop)
        st, res = shielded_step(scene, st, s["raw"], sh.get("kind"), sh.get("executed"))
        states.append(st)
        raws.append(s["raw"])
        actions.append(dsl.format_action(res.action) if res.action is not None else None)
        events.append(res.event.value)
    rep = Replay(scene, record, states, raws, actions, events)
    if with_teacher:
        from ..core.teacher import Teacher

        teacher = Teacher(scene)
        rep.teacher_actions = [s.get("teacher") or teacher.act(states[i]) for i, s in enumerate(record["steps"])]
        rep.teacher_path = teacher_path(scene, teacher=teacher)
        rep.divergence = next((i for i, (a, b) in enumerate(zip(actions, rep.teacher_actions)) if a != b), None)
    return rep


# ---- drawing ---------------------------------------------------------------------------------------

@lru_cache(maxsize=8)
def _font(size: int):
    from PIL import ImageFont

    for p in FONT_PATHS:
        if Path(p).exists():
            return ImageFont.truetype(p, size)
    return None


def _char_size(font) -> tuple[int, int]:
    x0, y0, x1, y1 = font.getbbox("M")
    asc, desc = font.getmetrics()
    return int(round(font.getlength("M"))), asc + desc


def ascii_image(raster: str, cell: int = 10) -> np.ndarray:
    """The colourised raster drawn in a monospace font, one `cell` x `cell` pixel square per character.

    Square cells give the raster the frame's own aspect ratio (a 96x54 raster of a 16:9 frame), so at
    `cell = 20 * scale` it lines up cell for cell with `render.render(scene, state, scale)`.
    DejaVu Sans Mono when installed, else OpenCV's Hershey font.
    """
    lines = raster.split("\n")
    cols = max(len(line) for line in lines)
    font = _font(max(6, int(round(cell * 1.1))))
    if font is None:
        return _ascii_image_cv2(lines, cols, cell)
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (cols * cell, len(lines) * cell), PANEL_BG)
    draw = ImageDraw.Draw(img)
    for r, line in enumerate(lines):
        for c, chr_ in enumerate(line):
            if chr_ != " ":
                # Centre each glyph in its square cell (anchor "mm": middle of the glyph box).
                draw.text((c * cell + cell / 2, r * cell + cell / 2), chr_, fill=_ASCII_RGB.get(chr_, _DIM_RGB),
                          font=font, anchor="mm")
    return np.asarray(img)


def _ascii_image_cv2(lines: list[str], cols: int, cell: int) -> np.ndarray:
    img = np.full((len(lines) * cell, cols * cell, 3), PANEL_BG, np.uint8)
    scale = cell / 14.0
    for r, line in enumerate(lines):
        for c, chr_ in enumerate(line):
            if chr_ != " ":
                cv2.putText(img, chr_, (c * cell + cell // 5, (r + 1) * cell - cell // 6), cv2.FONT_HERSHEY_PLAIN,
                            scale, _ASCII_RGB.get(chr_, _DIM_RGB), 1, cv2.LINE_AA)
    return img


def _text_panel(lines: list[tuple[str, tuple[int, int, int]]], width: int, font_size: int = 14) -> np.ndarray:
    font = _font(font_size)
    if font is None:
        h = (len(lines)) * (font_size + 6) + 10
        img = np.full((h, width, 3), PANEL_BG, np.uint8)
        for i, (text, color) in enumerate(lines):
            cv2.putText(img, text, (8, 8 + (i + 1) * (font_size + 6) - 4), cv2.FONT_HERSHEY_SIMPLEX, font_size / 30,
                        color, 1, cv2.LINE_AA)
        return img
    from PIL import Image, ImageDraw

    cw, ch = _char_size(font)
    max_chars = max(10, (width - 16) // cw)
    wrapped = []
    for text, color in lines:
        while len(text) > max_chars:  # hard wrap: instructions can be long
            cut = text.rfind(" ", 0, max_chars)
            cut = cut if cut > 0 else max_chars
            wrapped.append((text[:cut], color))
            text = "  " + text[cut:].lstrip()
        wrapped.append((text, color))
    img = Image.new("RGB", (width, len(wrapped) * (ch + 3) + 12), PANEL_BG)
    draw = ImageDraw.Draw(img)
    for i, (text, color) in enumerate(wrapped):
        draw.text((8, 6 + i * (ch + 3)), text, fill=color, font=font)
    return np.asarray(img)


def _polyline(img: np.ndarray, pts, scale: float, color, thickness: int, dashed: bool = False) -> None:
    p = [(int(round(x * scale)), int(round(y * scale))) for x, y in pts]
    for a, b in zip(p, p[1:]):
        if not dashed:
            cv2.line(img, a, b, color, thickness, cv2.LINE_AA)
            continue
        n = max(1, int(math.dist(a, b) // 12))
        for k in range(0, n, 2):
            s = (a[0] + (b[0] - a[0]) * k / n, a[1] + (b[1] - a[1]) * k / n)
            e = (a[0] + (b[0] - a[0]) * min(k + 1, n) / n, a[1] + (b[1] - a[1]) * min(k + 1, n) / n)
            cv2.line(img, tuple(map(int, s)), tuple(map(int, e)), color, thickness, cv2.LINE_AA)
    for q in p:
        cv2.circle(img, q, thickness + 2, color, -1, cv2.LINE_AA)


def draw_frame(rep: Replay, i: int, scale: float = 0.5) -> np.ndarray:
    """Composite RGB image for decision `i` (0..len(raws); the last index shows the final state)."""
    scene, n = rep.scene, len(rep.raws)
    st = rep.states[i]
    frame = render.render(scene, st, scale=scale)
    th = max(1, int(round(4 * scale)))
    path = [s.gripper for s in rep.states[: i + 1]]
    if len(path) > 1:
        _polyline(frame, path, scale, POLICY_RGB, th + 2)
    if len(rep.teacher_path) > 1:
        # Thin dashes over the thick policy line: where both agree, both stay visible.
        _polyline(frame, rep.teacher_path, scale, TEACHER_RGB, th, dashed=True)
    sh = rep.record["steps"][i].get("shield") if i < n else None
    prop = dsl.parse(sh["proposed"]) if sh is not None and sh["kind"] != "pass" else None
    if isinstance(prop, dsl.Move):  # (a deferred GRIP has no destination to draw)
        # The move the policy proposed and the shield refused: thin magenta.
        a = tuple(int(round(v * scale)) for v in st.gripper)
        b = tuple(int(round(v * scale)) for v in grid_to_px(prop.x, prop.y))
        cv2.arrowedLine(frame, a, b, SHIELD_RGB, max(1, th - 1), cv2.LINE_AA, tipLength=0.04)
    if i < n:
        act = rep.actions[i]
        parsed = dsl.parse(act) if act else None
        if isinstance(parsed, dsl.Move):
            # The move the policy is about to make: red if it ends in a collision.
            dest = grid_to_px(parsed.x, parsed.y)
            color = COLLIDE_RGB if rep.events[i] == "collided" else POLICY_RGB
            a = tuple(int(round(v * scale)) for v in st.gripper)
            b = tuple(int(round(v * scale)) for v in dest)
            cv2.arrowedLine(frame, a, b, color, th, cv2.LINE_AA, tipLength=0.04)
    asc = ascii_image(render.encode_scene(scene, st), max(4, int(round(20 * scale))))
    h = max(frame.shape[0], asc.shape[0])
    top = np.full((h, frame.shape[1] + asc.shape[1], 3), PANEL_BG, np.uint8)
    top[: frame.shape[0], : frame.shape[1]] = frame
    top[: asc.shape[0], frame.shape[1]:] = asc
    rec = rep.record
    lines = [(f"{rec['regime']}  seed {rec['seed']}  label {scene.label}    "
              f"orange: policy path   cyan dashed: teacher path", TEXT_RGB),
             (f"instruction: {scene.instruction}", TEXT_RGB)]
    if i < n:
        act = rep.actions[i] or f"INVALID ({(rec['steps'][i].get('error') or 'did not parse')[:60]})"
        raw = rep.raws[i].strip().replace("\n", "\\n")
        raw = raw if len(raw) <= 60 else raw[:57] + "..."
        if sh is not None and sh["kind"] == "stop":
            act = "SHIELD STOP (no motion)"
        lines.append((f"step {i}/{n}  output {raw!r} -> {act}  [{rep.events[i]}]", POLICY_RGB))
        if sh is not None and sh["kind"] != "pass":
            lines.append((f"shield {sh['kind']}: {sh['proposed']} -> {sh['executed'] or 'no motion'}  ({sh['reason']})",
                          SHIELD_RGB))
        if rep.teacher_actions:
            tag = "   <- first divergence" if rep.divergence == i else ""
            color = COLLIDE_RGB if rep.divergence == i else TEACHER_RGB
            lines.append((f"teacher: {rep.teacher_actions[i]}{tag}", color))
        lines.append((f"outcome: {rep.states[i + 1].outcome.value}", TEXT_RGB))
    else:
        verdict = "SUCCESS" if rep.success else "FAILURE"
        lines.append((f"final after {n} steps: {rep.outcome} -> {verdict}", (90, 230, 110) if rep.success else COLLIDE_RGB))
        if rep.teacher_actions:
            dv = "never" if rep.divergence is None else f"at step {rep.divergence}"
            lines.append((f"diverged from the teacher: {dv}", TEACHER_RGB))
    panel = _text_panel(lines, top.shape[1], max(10, int(round(28 * scale))))
    return np.concatenate([top, panel], axis=0)


def frames(rep: Replay, scale: float = 0.5) -> list[np.ndarray]:
    """All frames of an episode (one per decision plus the final state), padded to one size."""
    out = [draw_frame(rep, i, scale) for i in range(len(rep.raws) + 1)]
    h = max(f.shape[0] for f in out)
    w = max(f.shape[1] for f in out)
    padded = []
    for f in out:
        if f.shape[:2] != (h, w):
            g = np.full((h, w, 3), PANEL_BG, np.uint8)
            g[: f.shape[0], : f.shape[1]] = f
            f = g
        padded.append(f)
    return padded


def gif_bytes(frames_: list[np.ndarray], fps: float = 2.0) -> bytes:
    """An endlessly looping GIF of RGB frames, as bytes (for files and data URIs)."""
    import imageio.v3 as iio

    # Hold the last frame longer so the outcome can be read before the loop restarts.
    durations = [int(1000 / fps)] * (len(frames_) - 1) + [int(3000 / fps)]
    return iio.imwrite("<bytes>", np.stack(frames_), extension=".gif", duration=durations, loop=0)


def write_video(frames_: list[np.ndarray], path: Path, fps: float = 2.0) -> Path:
    """Write RGB frames to a .gif (imageio, looping) or .mp4 (OpenCV mp4v)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        path.write_bytes(gif_bytes(frames_, fps))
    elif path.suffix.lower() == ".mp4":
        h, w = frames_[0].shape[:2]
        vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w - w % 2, h - h % 2))
        if not vw.isOpened():
            raise RuntimeError(f"OpenCV cannot write MP4 here; use a .gif path instead of {path}")
        for f in frames_ + [frames_[-1]] * int(2 * fps):
            vw.write(np.ascontiguousarray(f[: h - h % 2, : w - w % 2, ::-1]))
        vw.release()
    else:
        raise ValueError(f"replay format must be .gif or .mp4, got {path.suffix!r}")
    return path


def write_replay(record: dict, path: Path, scale: float = 0.5, fps: float = 2.0) -> Replay:
    """Re-simulate one `episodes.jsonl` record and write its replay; returns the `Replay`."""
    rep = resimulate(record)
    write_video(frames(rep, scale), path, fps)
    return rep


@dataclass
class ReplayArgs:
    """Write a GIF or MP4 replay per recorded episode of an eval run (frame + paths, ASCII, action text)."""

    run_dir: Positional[Path]
    """an eval run directory with episodes.jsonl (or the episodes.jsonl file itself)"""
    out: Path | None = None
    """output directory (default RUN_DIR/replays)"""
    format: str = "gif"
    """gif | mp4"""
    episodes: int = 12
    """at most this many episodes (failures first); 0 = all"""
    regime: str | None = None
    """only episodes of this regime"""
    seed: int | None = None
    """only the episode with this seed"""
    scale: float = 0.5
    """frame size relative to the 1920x1080 workspace"""
    fps: float = 2.0
    """decisions per second"""


def cli_main(argv: list[str]) -> int:
    a = parse_args(ReplayArgs, argv, "replay")
    src = a.run_dir if a.run_dir.is_file() else a.run_dir / "episodes.jsonl"
    if not src.exists():
        print(f"asciivla replay: no episodes.jsonl at {src}", file=sys.stderr)
        return 2
    if a.format not in ("gif", "mp4"):
        print(f"asciivla replay: --format must be gif or mp4, got {a.format!r}", file=sys.stderr)
        return 2
    recs = [r for r in gallery_order(read_jsonl(src))
            if (a.regime is None or r["regime"] == a.regime) and (a.seed is None or int(r["seed"]) == a.seed)]
    if a.episodes > 0:
        recs = recs[: a.episodes]
    if not recs:
        print("asciivla replay: no episode matches", file=sys.stderr)
        return 1
    out = a.out or src.parent / "replays"
    for r in recs:
        path = out / f"{r['regime']}_{r['seed']}_{r['outcome']}.{a.format}"
        rep = write_replay(r, path, a.scale, a.fps)
        dv = "never" if rep.divergence is None else f"step {rep.divergence}"
        print(f"{path}  ({rep.outcome}, diverged from the teacher: {dv})")
    return 0
