"""Live terminal view of a closed-loop episode: what the controller sees, and what it answered.

On a TTY every `update` redraws one screen in place (cursor home + clear to end), so the raster
animates; elsewhere (a pipe, a log file, CI) each update prints a plain, sequential frame with a
separator line, so the output stays readable with `less`. Colour follows the TTY unless asked.

    view = LiveView()                      # stdout, colour when it is a terminal
    view.update(raster, instruction, step=0, raw_output="MOVE(3,4)", action="MOVE(3,4)", outcome="running")
    view.show_episode(log, delay=0.2)      # a finished `rollout.EpisodeLog`, step by step
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from ..core import ascii as ascii_mod
from ..core.scene import REGIME_NAMES

HOME_CLEAR = "\x1b[H\x1b[J"  # cursor home, then clear to the end of the screen
_CLEAR_EOL = "\x1b[K"
_OUTCOME_ANSI = {"success": "92;1", "running": "0", "collision": "91;1", "invalid": "91;1", "timeout": "93;1",
                 "unreachable": "96;1"}


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class LiveView:
    """Redraws the raster, the instruction, the raw output, the parsed action and the outcome.

    Args:
        stream: where to draw (default sys.stdout).
        color: ANSI colours; None = only when `stream` is a terminal.
        no_color: force plain characters (wins over `color`; for `--no-color`).
        in_place: redraw in place; None = only when `stream` is a terminal.
        title: a line shown above every frame (e.g. the policy name).
    """

    def __init__(self, stream: TextIO | None = None, color: bool | None = None, no_color: bool = False,
                 in_place: bool | None = None, title: str = ""):
        self.stream = sys.stdout if stream is None else stream
        tty = _isatty(self.stream)
        self.color = False if no_color else (tty if color is None else bool(color))
        self.in_place = tty if in_place is None else bool(in_place)
        self.title = title
        self.frames = 0

    def _paint(self, text: str, code: str) -> str:
        return f"\x1b[{code}m{text}\x1b[0m" if self.color else text

    def render_frame(self, raster: str, instruction: str, step: int | None = None, raw_output: str | None = None,
                     action: str | None = None, outcome: str = "running", header: str = "",
                     error: str | None = None, event: str | None = None) -> str:
        """The text of one frame (no cursor control), for tests and for `update`."""
        lines = []
        if self.title or header:
            lines.append(self._paint(" ".join(x for x in (self.title, header) if x), "1"))
        lines.append(f"instruction: {instruction}")
        lines.append(ascii_mod.colorize_ansi(raster) if self.color else raster)
        if step is not None:
            raw = "" if raw_output is None else raw_output.strip().replace("\n", "\\n")
            if len(raw) > 80:
                raw = raw[:77] + "..."
            parsed = action if action is not None else self._paint(f"INVALID ({error or 'did not parse'})", "91")
            ev = f"  [{event}]" if event else ""
            lines.append(f"step {step:>2}  output: {raw!r}  ->  action: {parsed}{ev}")
        oc = outcome or "running"
        lines.append("outcome: " + self._paint(oc.upper() if oc != "running" else oc, _OUTCOME_ANSI.get(oc, "0")))
        return "\n".join(lines)

    def update(self, raster: str, instruction: str, step: int | None = None, raw_output: str | None = None,
               action: str | None = None, outcome: str = "running", header: str = "",
               error: str | None = None, event: str | None = None) -> None:
        """Draw one frame: in place on a terminal, else appended after a separator line."""
        text = self.render_frame(raster, instruction, step, raw_output, action, outcome, header, error, event)
        if self.in_place:
            # Clear each line's tail so a shorter line never shows leftovers of the previous frame.
            self.stream.write(HOME_CLEAR + text.replace("\n", _CLEAR_EOL + "\n") + _CLEAR_EOL + "\n")
        else:
            self.stream.write(("" if self.frames == 0 else "\n") + "-" * 40 + f" frame {self.frames}\n" + text + "\n")
        self.stream.flush()
        self.frames += 1

    def show_episode(self, log, delay: float = 0.0) -> None:
        """Play a finished `rollout.EpisodeLog`: one frame per step, then the final outcome."""
        from ..core import render

        head = f"{log.spec.regime}  seed {log.spec.seed}  label {log.scene.label}"
        for s in log.steps:
            action, event = shown_action(s)
            self.update(s.raster, log.scene.instruction, s.t, s.raw, action, s.outcome, head, s.error, event)
            if delay:
                time.sleep(delay)
        if log.final is not None:
            verdict = "success" if log.success else "failure"
            self.update(render.encode_scene(log.scene, log.final), log.scene.instruction, None, None, None,
                        log.outcome, f"{head}  -> {verdict} after {len(log.steps)} steps")


def shown_action(step) -> tuple[str | None, str]:
    """(action, event) of a `rollout.StepLog` as people read it: a shield intervention shows what the
    policy proposed and what ran instead; a shield stop is not an invalid output."""
    d = step.shield
    if d is None or not d.intervened:
        return step.action, step.event
    note = f"{step.event}; shield {d.kind}: {d.proposed} -> {d.executed or 'no motion'}"
    return (step.action if d.kind == "detour" else "SHIELD STOP"), note


def verdict_line(log) -> str:
    """The closing line of a finished `rollout.EpisodeLog` in the terminal: regime, outcome, verdict, steps."""
    verdict = "SUCCESS" if log.success else "FAILURE"
    return f"=== {REGIME_NAMES[log.spec.regime]}: {log.outcome} ({verdict}) after {len(log.steps)} steps\n"


def show_episode(log, color: bool | None = None, delay: float = 0.0, stream: TextIO | None = None) -> None:
    """Play a finished episode in the terminal: in place on a TTY (animated), plain sequential frames
    elsewhere, then its verdict line."""
    view = LiveView(stream=stream, color=color, no_color=color is False)
    view.show_episode(log, delay=delay)
    view.stream.write(verdict_line(log))
    view.stream.flush()
