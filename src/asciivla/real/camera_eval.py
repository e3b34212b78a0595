"""Closed-loop evaluation through the camera path: `asciivla eval --camera synthetic`.

Every observation of an episode is a photo of its simulated state taken by the synthetic rig
(`synthetic.SyntheticRig`: perspective, lighting, noise, blur, the raised gripper with its parallax)
and turned into the raster by `perceive`, as `asciivla deploy --robot sim --camera synthetic` does one
episode: the frame before is the memory of what the gripper hides, the GRIPs that ran tell it what is
carried, and the parallax model is fitted first the way a user fits a real rig's
(`synthetic.fit_parallax`, the correspondences `asciivla calibrate parallax` takes).

The rig's pose is one of `RIG_POSES`, chosen by the episode seed, so a run sees several cameras and
each pose's parallax is fitted once per process. Each step's `info` says how long perception took,
how far the perceived gripper was from the true one (canvas px; one raster cell is 20 px), and which
tag was taken from the frame before.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np

from ..core.scene import Scene
from ..core.sim import State
from .pipeline import Perception, PerceptionConfig, load_config, perceive
from .synthetic import SyntheticRig, fit_parallax
from .workspace import PerceptionError

RIG_POSES = 8


@lru_cache(maxsize=RIG_POSES)
def rig_and_config(pose: int) -> tuple[SyntheticRig, PerceptionConfig]:
    """The rig of `pose` and the packaged perception config with its parallax fitted on it (on an empty
    table: the fit sees only the gripper, so any one scene will do, and this one is always the same)."""
    from ..core.scenes import generate_scene

    rig = SyntheticRig(seed=pose)
    cfg = load_config()
    return rig, replace(cfg, parallax=fit_parallax(rig, generate_scene(0, "simple"), cfg))


class SyntheticEpisodeCamera:
    """One episode's synthetic camera and perception (an `acting.rollout.EpisodeCamera`)."""

    def __init__(self, seed: int, scene: Scene):
        self.rig, self.cfg = rig_and_config(seed % RIG_POSES)
        self.scene = scene
        self.rng = np.random.default_rng([seed, 0xCA3])
        self.prior: Perception | None = None
        self.refused: str | None = None
        self.info: dict = {}

    def raster(self, state: State, grip: str | None) -> str | None:
        photo = self.rig.photo(self.scene, state, self.rng)
        try:
            per = perceive(photo, self.cfg, prior=self.prior, grip=grip)
        except PerceptionError as e:
            self.refused = str(e)
            return None
        self.prior = per
        err = None if per.gripper is None else math.dist(per.gripper.centre, state.gripper)
        self.info = {"perceive_s": round(per.seconds, 4), "gripper_err_px": None if err is None else round(err, 1),
                     **({"tags_from_prior": list(per.tags_from_prior)} if per.tags_from_prior else {})}
        return per.raster


def synthetic_camera(spec, scene: Scene) -> SyntheticEpisodeCamera:
    """`run_episodes(camera=...)`'s factory for the synthetic rig."""
    return SyntheticEpisodeCamera(spec.seed, scene)
