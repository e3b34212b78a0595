"""Gymnasium environment over the simulator, the renderer and the ASCII encoder.

## Description
A top-down 2D manipulation workspace (1920x1080 px): a white gripper, red/green/blue objects and
X targets, and obstacles. An instruction of 1-3 clauses (visit a target; put an object on a target)
must be carried out, or declared infeasible with the right subtype.

## Action Space
`Text(max_length=64)`: one DSL command, `MOVE(x,y)` (0<=x<192, 0<=y<108), `GRIP(PICK)`,
`GRIP(DROP)` or `UNREACHABLE(BLOCKED|NARROW|UNDEFINED)`. Malformed text, or an action that is not
a string at all (None, a number, bytes, a list), is an invalid action: the episode terminates with
outcome `invalid`, reward 0 and `info["error"]` naming what was wrong; `step` never raises on it.

## Observation
`Dict(ascii=Text, instruction=Text, actions=Text[, rgb=Box(54, 96, 3)])`: the 96x54 raster (54 lines
joined by newlines), the instruction, the episode's previous actions (canonical DSL text, oldest
first, space-separated; empty at reset), and with `rgb=True` the frame area-downsampled to 96x54.
`asciivla.env.prompt(obs)` turns it into the chat prompt a trained controller reads (the same bytes
as eval, serve and deploy build for that state).

## Rewards
1 when the episode succeeds (all subgoals done; in unreachable scenes, the right UNREACHABLE), else 0.

## Termination
Success, collision, an UNREACHABLE declaration or an invalid action terminate; the 30-step
horizon truncates. `info` holds the typed `outcome`, `event`, `success`, and the privileged
`scene` and `state` (for the teacher and for logging).

## Registered Configurations
`asciivla/Manip-v0` draws the regime from the paper's per-stage mixture (8:2:2:2:2);
`asciivla/Manip-{Simple,Complex,Blocked,Narrow,Undefined}-v0` fix it. Keyword `split` picks the seed
space (train, val, test). The IDs exist once `asciivla.env` is imported; `gym.make("asciivla.env:asciivla/Manip-v0")`
imports it itself.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .acting.observation import Step, observe_scene
from .core import ascii as ascii_mod
from .core import dsl, render, sim
from .core.scene import REGIMES
from .core.scenes import MIXTURE, generate_scene
from .core.splits import SPLIT_SIZE, SPLITS

INSTRUCTION_CHARSET = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 ,.'-"
ACTION_CHARSET = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789(), "


class ManipEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 2}

    def __init__(self, regime: str | None = None, split: str = "train", rgb: bool = False,
                 render_mode: str | None = None, cols: int = ascii_mod.DEFAULT_COLS, rows: int = ascii_mod.DEFAULT_ROWS):
        if regime is not None and regime not in REGIMES:
            raise ValueError(f"unknown regime {regime!r}")
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}")
        self.regime, self.split, self.use_rgb = regime, split, rgb
        self.cols, self.rows = cols, rows
        self.render_mode = render_mode
        obs = {
            "ascii": spaces.Text(max_length=rows * (cols + 1), min_length=0, charset=ascii_mod.CHARSET),
            "instruction": spaces.Text(max_length=512, min_length=0, charset=INSTRUCTION_CHARSET),
            "actions": spaces.Text(max_length=sim.HORIZON * 24, min_length=0, charset=ACTION_CHARSET),
        }
        if rgb:
            obs["rgb"] = spaces.Box(0, 255, (rows, cols, 3), np.uint8)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Text(max_length=64, min_length=1, charset=ACTION_CHARSET)
        self.scene = None
        self.state = None
        self._earlier: list[Step] = []  # this episode's steps so far: the next observation's history
        self._raster = ""  # the raster of the last observation returned: the one the next action answers

    def _obs(self) -> dict:
        ob = observe_scene(self.scene, self.state, self._earlier, rgb=self.use_rgb, cols=self.cols, rows=self.rows)
        self._raster = ob.ascii
        return {"ascii": ob.ascii, "instruction": ob.instruction, "actions": " ".join(ob.actions),
                **({"rgb": ob.rgb} if self.use_rgb else {})}

    def _info(self, result: sim.StepResult | None = None) -> dict:
        info = {"scene": self.scene, "state": self.state, "regime": self.scene.regime, "label": self.scene.label,
                "seed": self.scene.seed, "outcome": self.state.outcome, "success": sim.is_success(self.scene, self.state)}
        if result is not None:
            info.update(event=result.event, error=result.error, action=result.action)
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        regime = options.get("regime", self.regime)
        if regime is None:
            names = list(MIXTURE)
            p = np.array([MIXTURE[k] for k in names], float)
            regime = names[int(self.np_random.choice(len(names), p=p / p.sum()))]
        scene_seed = options.get("scene_seed")
        if scene_seed is None:
            scene_seed = SPLITS[self.split] + int(self.np_random.integers(SPLIT_SIZE))
        self.scene = options["scene"] if "scene" in options else generate_scene(int(scene_seed), regime)
        self.state = sim.initial_state(self.scene)
        self._earlier = []
        return self._obs(), self._info()

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        self.state, result = sim.step(self.scene, self.state, action)
        ran = dsl.format_action(result.action) if result.action is not None else None
        self._earlier.append(Step(self._raster, action if isinstance(action, str) else "", ran))
        terminated = self.state.outcome not in (sim.Outcome.RUNNING, sim.Outcome.TIMEOUT)
        truncated = self.state.outcome is sim.Outcome.TIMEOUT
        reward = 1.0 if result.success else 0.0
        return self._obs(), reward, terminated, truncated, self._info(result)

    def render(self):
        if self.scene is None:
            return None
        if self.render_mode == "ansi":
            return render.encode_scene(self.scene, self.state, self.cols, self.rows) + "\n"
        if self.render_mode == "rgb_array":
            return render.render(self.scene, self.state)
        return None


def prompt(obs: dict, history_mode: str = "actions", profile: str = "paper",
           earlier_rasters: list[str] | tuple[str, ...] | None = None) -> list[dict]:
    """The chat prompt of an environment observation, in a trained controller's history mode and prompt
    profile (its meta.json): the same messages `observation.prompt` gives eval, serve and deploy.

    `earlier_rasters`: the episode's earlier observations' `ascii`, oldest first (one per previous action),
    which the profiles in `prompts.EARLIER_RASTERS` ("slots-facts", the shipped default's) read;
    the observation itself holds only the current raster."""
    from .acting.observation import observe
    from .acting.observation import prompt as _prompt
    from .acting.prompts import EARLIER_RASTERS, HistorySpec

    actions = obs.get("actions", "").split()
    rasters = list(earlier_rasters) if earlier_rasters is not None else None
    if rasters is None and (HistorySpec.parse(history_mode).mode == "frames" or profile in EARLIER_RASTERS):
        raise ValueError(f"history {history_mode!r} with profile {profile!r} reads the episode's earlier rasters, which "
                         "the observation does not hold: pass earlier_rasters=[each earlier observation's 'ascii']")
    if rasters is not None and len(rasters) != len(actions):
        raise ValueError(f"earlier_rasters holds {len(rasters)} rasters for {len(actions)} previous actions: "
                         "one per previous action, oldest first")
    earlier = [Step(r, a, a) for r, a in zip(rasters or [""] * len(actions), actions)]  # what ran at each earlier step
    return _prompt(observe(obs["instruction"], obs["ascii"], earlier), history_mode, profile)


ENV_IDS = {"asciivla/Manip-v0": {}}
ENV_IDS.update({f"asciivla/Manip-{r.capitalize()}-v0": {"regime": r} for r in REGIMES})


def register_envs() -> None:
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="asciivla.env:ManipEnv", kwargs=kwargs, max_episode_steps=None)


register_envs()
