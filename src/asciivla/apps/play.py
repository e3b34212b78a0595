"""`asciivla play`: drive the gripper yourself in a pygame window, with the policy's ASCII view beside it.

Controls (the frame and the raster are drawn at the same geometry, so a click on either works):
    left click      MOVE to the clicked grid cell
    p / d           GRIP(PICK) / GRIP(DROP)
    b / n / u       UNREACHABLE(BLOCKED) / (NARROW) / (UNDEFINED)
    h               show the teacher's action for the current state
    s               save the episode so far as a demonstration (data format: Parquet chat records)
    r               restart this scene;  space: next seed (when the episode is over)
    q / Esc         quit

A saved demonstration is a dataset directory written by `data.write_dataset` (manifest + Parquet
shards of chat prompt-completion records, the completion being your action), so it trains like any
teacher dataset.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..acting.observation import observe_scene
from ..acting.rollout import EpisodeLog, EpisodeSpec, StepLog
from ..core import dsl, render, sim
from ..core.cli_args import parse_args, run_dir
from ..core.scene import px_to_grid
from ..core.scenes import generate_scene
from ..core.splits import split_of, split_seed
from ..data.dataset import write_dataset

KEY_ACTIONS = {"p": "GRIP(PICK)", "d": "GRIP(DROP)", "b": "UNREACHABLE(BLOCKED)", "n": "UNREACHABLE(NARROW)",
               "u": "UNREACHABLE(UNDEFINED)"}


class PlaySession:
    """The episode a person is playing: steps the simulator and keeps a rollout-style log (no GUI)."""

    def __init__(self, seed: int, regime: str):
        self.seed, self.regime = seed, regime
        self.scene = generate_scene(seed, regime)
        self.reset()

    def reset(self) -> None:
        self.state = sim.initial_state(self.scene)
        self.log = EpisodeLog(EpisodeSpec(self.regime, self.seed), self.scene)
        self.message = "click to MOVE; p/d grip; b/n/u unreachable; h hint; s save; r restart; q quit"

    @property
    def raster(self) -> str:
        return render.encode_scene(self.scene, self.state)

    def act(self, text: str) -> sim.StepResult | None:
        """Apply one DSL action; ignored (None) once the episode is over."""
        if self.state.done:
            self.message = f"episode over ({self.state.outcome.value}): s save, r restart, space next seed"
            return None
        st = self.state
        ob = observe_scene(self.scene, st, self.log.steps, rgb=True)
        new, res = sim.step(self.scene, st, text)
        self.log.steps.append(StepLog(
            t=st.t, raster=ob.ascii, actions_before=ob.actions, raw=text,
            action=dsl.format_action(res.action) if res.action is not None else None, error=res.error,
            event=res.event.value, outcome=new.outcome.value, state=st, rgb96=ob.rgb))
        self.state = new
        if new.done:
            self.log.final = new
            verdict = "SUCCESS" if sim.is_success(self.scene, new) else "failure"
            self.message = f"{text} -> {res.event.value}; episode over: {new.outcome.value} ({verdict}). s save, r restart"
        else:
            self.message = f"{text} -> {res.event.value}"
        return res

    def click(self, x_px: float, y_px: float) -> sim.StepResult | None:
        """MOVE to the grid cell under a workspace pixel."""
        gx, gy = px_to_grid(x_px, y_px)
        return self.act(dsl.format_action(dsl.Move(gx, gy)))

    def hint(self) -> str:
        """The teacher's action for the current state (shown in the window)."""
        from ..core.teacher import Teacher

        if self.state.done:
            return "episode over"
        if getattr(self, "_teacher", None) is None or self._teacher.scene is not self.scene:
            self._teacher = Teacher(self.scene)
        self.message = f"teacher: {self._teacher.act(self.state)}"
        return self.message

    def episode_log(self) -> EpisodeLog:
        return EpisodeLog(self.log.spec, self.scene, list(self.log.steps), self.state)

    def save(self, out: Path) -> Path:
        """Write the steps so far as a demonstration dataset under `out`; returns the path written."""
        if not self.log.steps:
            raise ValueError("nothing to save: no action taken yet")
        write_dataset(Path(out), [self.episode_log()], split=split_of(self.seed), stage=0, rgb=True,
                      source="human:asciivla play")
        return Path(out)


# ---- the window ----------------------------------------------------------------------------------

def compose(session: PlaySession, scale: float) -> np.ndarray:
    """The window's image: frame | raster, and a text strip with the instruction and the last message."""
    from ..evaluation.replay import PANEL_BG, TEXT_RGB, _text_panel, ascii_image

    frame = render.render(session.scene, session.state, scale=scale)
    asc = ascii_image(session.raster, max(4, int(round(20 * scale))))
    top = np.full((max(frame.shape[0], asc.shape[0]), frame.shape[1] + asc.shape[1], 3), PANEL_BG, np.uint8)
    top[: frame.shape[0], : frame.shape[1]] = frame
    top[: asc.shape[0], frame.shape[1]:] = asc
    hist = " ".join(s.action or s.raw for s in session.log.steps[-8:])
    lines = [(f"{session.regime}  seed {session.seed}  step {session.state.t}  outcome {session.state.outcome.value}",
              TEXT_RGB), (f"instruction: {session.scene.instruction}", TEXT_RGB),
             (f"actions: {hist or '-'}", (255, 150, 0)), (session.message, (0, 220, 255))]
    strip = _text_panel(lines, top.shape[1], max(10, int(round(28 * scale))))
    strip = strip[:, : top.shape[1]]
    pad = np.full((max(0, 130 - strip.shape[0]), top.shape[1], 3), PANEL_BG, np.uint8)  # a steady window size
    return np.concatenate([top, strip, pad], axis=0)


def run_window(session: PlaySession, out_dir: Path, scale: float = 0.5, max_frames: int | None = None,
               scripted: list | None = None, fps: int = 30) -> list[Path]:
    """The pygame loop. `scripted` events are posted one per frame (tests); returns the saved paths.

    Args:
        session: the episode to play.
        out_dir: where `s` saves demonstrations (one subdirectory per save).
        scale: frame size relative to the 1920x1080 workspace.
        max_frames: stop after this many frames (None: until quit).
        scripted: pygame events to inject, one per frame, before the real ones.
        fps: redraw rate cap.
    """
    import pygame

    pygame.init()
    try:
        img = compose(session, scale)
        screen = pygame.display.set_mode((img.shape[1], img.shape[0]))
        pygame.display.set_caption("asciivla play")
        clock = pygame.time.Clock()
        frame_w = render.render(session.scene, scale=scale).shape[1]
        queue = list(scripted or [])
        saved: list[Path] = []
        n, dirty, running = 0, True, True
        while running and (max_frames is None or n < max_frames):
            if queue:
                pygame.event.post(queue.pop(0))
            for ev in pygame.event.get():
                dirty = True
                if ev.type == pygame.QUIT:
                    running = False
                elif ev.type == pygame.MOUSEBUTTONDOWN and ev.button == 1:
                    x, y = ev.pos
                    x = x - frame_w if x >= frame_w else x  # the raster panel has the frame's geometry
                    if y < img.shape[0] - 130 and 0 <= x < frame_w:
                        session.click(x / scale, y / scale)
                elif ev.type == pygame.KEYDOWN:
                    key = pygame.key.name(ev.key)
                    if key in ("q", "escape"):
                        running = False
                    elif key in KEY_ACTIONS:
                        session.act(KEY_ACTIONS[key])
                    elif key == "h":
                        session.hint()
                    elif key == "r":
                        session.reset()
                    elif key == "space" and session.state.done:
                        session.__init__(session.seed + 1, session.regime)
                    elif key == "s":
                        try:
                            dest = run_dir(session.regime, session.seed, len(saved), root=out_dir)
                            saved.append(session.save(dest))
                            session.message = f"saved {len(session.log.steps)} steps to {saved[-1]}"
                        except (ValueError, FileExistsError) as e:
                            session.message = f"not saved: {e}"
            if dirty:
                img = compose(session, scale)
                if (img.shape[1], img.shape[0]) != screen.get_size():
                    screen = pygame.display.set_mode((img.shape[1], img.shape[0]))
                screen.blit(pygame.image.frombuffer(np.ascontiguousarray(img).tobytes(), (img.shape[1], img.shape[0]), "RGB"), (0, 0))
                pygame.display.flip()
                dirty = False
            clock.tick(fps)
            n += 1
        return saved
    finally:
        pygame.quit()


@dataclass
class PlayArgs:
    """Drive the gripper yourself in a pygame window (click: MOVE; p/d: GRIP; b/n/u: UNREACHABLE; s: save)."""

    regime: str = "simple"
    """simple | complex | blocked | narrow | undefined"""
    seed: int | None = None
    """scene seed (default: the --index-th seed of --split)"""
    split: str = "train"
    """seed split, when --seed is not given"""
    index: int = 0
    """seed index in the split, when --seed is not given"""
    out: Path = Path("runs/play")
    """where `s` saves demonstrations (one dataset directory per save)"""
    scale: float = 0.5
    """frame size relative to the 1920x1080 workspace"""


def cli_main(argv: list[str]) -> int:
    a = parse_args(PlayArgs, argv, "play")
    seed = a.seed if a.seed is not None else split_seed(a.split, a.index)
    try:
        import pygame  # noqa: F401
    except ImportError:
        print("asciivla play: needs pygame (pip install pygame)", file=sys.stderr)
        return 2
    session = PlaySession(seed, a.regime)
    print(__doc__.split("\n\n")[1])
    saved = run_window(session, a.out, a.scale)
    for p in saved:
        print(f"saved demonstration: {p}")
    return 0
