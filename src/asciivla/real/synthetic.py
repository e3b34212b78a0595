"""Synthetic overhead camera: a simulator scene photographed the way a real rig would see it.

A pinhole camera (intrinsics K, optional lens distortion) looks down from about 1.6 m at a table. The
table shows the rendered scene (the 144 cm x 81 cm workspace, 1 mm per table-image pixel) with four
tag36h11 AprilTags off its corners, placed as `workspace.py` documents. The gripper is NOT drawn on
the table: it is a white disk on a plane `gripper_height_m` above it, projected through that plane's
own homography, so it shows the true parallax and occludes what lies under it. On top: a lighting
gradient, blur and sensor noise. Tests, `SyntheticCamera` and `deploy --camera synthetic` share this.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..core.render import render
from ..core.scene import WIDTH, Scene
from .transform import Transform2D

MM_PER_PX = 0.75  # canvas pixel -> millimetres on the table (1920 px = 1440 mm)


@dataclass
class SyntheticConfig:
    """The rig: camera, geometry and the photometric nuisances."""

    image_size: tuple[int, int] = (1280, 960)
    focal_px: float = 900.0
    camera_height_m: float = 1.6
    max_tilt_deg: float = 5.0  # random tilt of the optical axis
    max_yaw_deg: float = 5.0
    max_offset_m: float = 0.05  # camera not quite above the workspace centre
    gripper_height_m: float = 0.15  # gripper top above the table: the parallax
    margin_m: float = 0.12  # table around the workspace
    tag_size_m: float = 0.08
    tag_ids: tuple[int, int, int, int] = (0, 1, 2, 3)  # TL, TR, BR, BL
    # black square set this far diagonally out of its workspace corner, per tag (TL, TR, BR, BL): a
    # placement mistake, e.g. the white margin (`tag_size_m / 4` wide here) touching the corner
    tag_gap_m: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    table_rgb: tuple[int, int, int] = (150, 142, 128)
    light_gain: tuple[float, float] = (0.85, 1.15)  # lighting gradient across the image
    noise_sigma: float = 4.0
    blur_sigma: float = 1.0
    dist: tuple[float, ...] | None = None  # OpenCV k1 k2 p1 p2 k3 (None: an ideal lens)


def _rot(ax: float, ay: float, az: float) -> np.ndarray:
    rx, _ = cv2.Rodrigues(np.array([ax, 0, 0], float))
    ry, _ = cv2.Rodrigues(np.array([0, ay, 0], float))
    rz, _ = cv2.Rodrigues(np.array([0, 0, az], float))
    return rz @ rx @ ry


class SyntheticRig:
    """One fixed camera pose (drawn from `seed`); `photo` adds fresh noise each call."""

    def __init__(self, cfg: SyntheticConfig | None = None, seed: int = 0):
        self.cfg = cfg = cfg or SyntheticConfig()
        self.rng = np.random.default_rng(seed)
        w, h = cfg.image_size
        self.K = np.array([[cfg.focal_px, 0, w / 2 - 0.5], [0, cfg.focal_px, h / 2 - 0.5], [0, 0, 1]])
        self.dist = None if cfg.dist is None else np.asarray(cfg.dist, float)
        r = self.rng
        tilt = math.radians(cfg.max_tilt_deg)
        R = _rot(r.uniform(-tilt, tilt), r.uniform(-tilt, tilt), math.radians(r.uniform(-cfg.max_yaw_deg, cfg.max_yaw_deg)))
        # World: table plane Z = 0, X right, Y down (canvas directions), Z into the table; origin at
        # the workspace's top-left corner. The camera hangs above the workspace centre at Z = -height.
        c = np.array([0.72 + r.uniform(-1, 1) * cfg.max_offset_m, 0.405 + r.uniform(-1, 1) * cfg.max_offset_m, -cfg.camera_height_m])
        self.R, self.t = R, -R @ c
        self.margin_px = int(round(cfg.margin_m * 1000))
        m = self.margin_px / 1000
        # table-image pixel (1 mm) -> world metres
        self._table_to_world = np.array([[1e-3, 0, -m], [0, 1e-3, -m], [0, 0, 1]])
        self._canvas_to_world = np.array([[MM_PER_PX * 1e-3, 0, 0], [0, MM_PER_PX * 1e-3, 0], [0, 0, 1]])
        self._table = None
        if self.dist is not None:
            # for every distorted output pixel, where it comes from in the ideal (undistorted) image
            xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
            pts = np.stack([xs.ravel(), ys.ravel()], axis=1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(pts, self.K, self.dist, P=self.K).reshape(h, w, 2)
            self._dmap = (und[..., 0].copy(), und[..., 1].copy())

    # ---- geometry -------------------------------------------------------------------------------
    def plane_homography(self, height_m: float = 0.0) -> np.ndarray:
        """World metres on the plane `height_m` above the table -> ideal image pixels."""
        r1, r2, r3 = self.R[:, 0], self.R[:, 1], self.R[:, 2]
        return self.K @ np.column_stack([r1, r2, self.t - height_m * r3])

    def canvas_to_image(self, height_m: float = 0.0) -> np.ndarray:
        return self.plane_homography(height_m) @ self._canvas_to_world

    def true_parallax(self) -> Transform2D:
        """The exact map from where the gripper centre appears on the canvas to where it is."""
        ht, hg = self.canvas_to_image(0.0), self.canvas_to_image(self.cfg.gripper_height_m)
        return Transform2D(np.linalg.inv(hg) @ ht, "homography")

    # ---- drawing --------------------------------------------------------------------------------
    def _tags(self, table: np.ndarray) -> None:
        m, s = self.margin_px, int(round(self.cfg.tag_size_m * 1000))
        ww, wh = int(round(1440)), int(round(810))
        quiet = s // 4
        dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
        gaps = [int(round(g * 1000)) for g in self.cfg.tag_gap_m]
        # top-left pixel of each tag: outside the workspace, touching it at one corner (unless gapped)
        spots = [(m - s - gaps[0], m - s - gaps[0]), (m + ww + gaps[1], m - s - gaps[1]), (m + ww + gaps[2], m + wh + gaps[2]), (m - s - gaps[3], m + wh + gaps[3])]
        for i, (x, y) in zip(self.cfg.tag_ids, spots):
            cv2.rectangle(table, (x - quiet, y - quiet), (x + s + quiet - 1, y + s + quiet - 1), (245, 245, 245), -1)
            tag = cv2.aruco.generateImageMarker(dictionary, int(i), s, borderBits=1)
            table[y : y + s, x : x + s] = tag[..., None]

    def table_image(self, scene: Scene, state=None) -> np.ndarray:
        """The table seen from straight above at 1 mm per pixel, without the gripper."""
        m = self.margin_px
        hidden = replace(scene, gripper=replace(scene.gripper, rgb=scene.background))
        ws = render(hidden, state, scale=MM_PER_PX)
        table = np.empty((ws.shape[0] + 2 * m, ws.shape[1] + 2 * m, 3), np.uint8)
        table[:] = self.cfg.table_rgb
        self._tags(table)
        table[m : m + ws.shape[0], m : m + ws.shape[1]] = ws
        return table

    def ideal_photo(self, scene: Scene, state=None) -> np.ndarray:
        """Geometry only: the table and the raised gripper through the ideal pinhole camera."""
        w, h = self.cfg.image_size
        table = self.table_image(scene, state)
        H = self.plane_homography(0.0) @ self._table_to_world
        img = cv2.warpPerspective(table, H, (w, h), flags=cv2.INTER_AREA, borderValue=(60, 60, 60))
        gx, gy = state.gripper if state is not None else (scene.gripper.x, scene.gripper.y)
        hg = self.canvas_to_image(self.cfg.gripper_height_m)
        # the gripper disk, drawn 4x oversampled on its own plane then projected
        up = 4.0
        rad = scene.gripper.radius
        size = int(math.ceil(2 * rad * up)) + 8
        layer = np.zeros((size, size), np.uint8)
        cv2.circle(layer, (size // 2, size // 2), int(round(rad * up)), 255, -1, cv2.LINE_AA)
        local = np.array([[1 / up, 0, gx - (size // 2) / up], [0, 1 / up, gy - (size // 2) / up], [0, 0, 1]])
        alpha = cv2.warpPerspective(layer, hg @ local, (w, h), flags=cv2.INTER_AREA).astype(np.float32)[..., None] / 255
        grip = np.asarray(scene.gripper.rgb, np.float32)
        return (img * (1 - alpha) + grip * alpha).astype(np.uint8)

    def photo(self, scene: Scene, state=None, rng: np.random.Generator | None = None) -> np.ndarray:
        """A full synthetic camera photo (RGB uint8): geometry, distortion, blur, light, noise."""
        rng = rng or self.rng
        cfg = self.cfg
        img = self.ideal_photo(scene, state)
        if self.dist is not None:
            img = cv2.remap(img, *self._dmap, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if cfg.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma)
        h, w = img.shape[:2]
        theta = rng.uniform(0, 2 * np.pi)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        ramp = ((xx - w / 2) * math.cos(theta) + (yy - h / 2) * math.sin(theta)) / (0.5 * math.hypot(w, h))
        lo, hi = cfg.light_gain
        gain = (lo + hi) / 2 + (hi - lo) / 2 * ramp
        out = img.astype(np.float32) * gain[..., None]
        if cfg.noise_sigma > 0:
            out += rng.normal(0, cfg.noise_sigma, out.shape).astype(np.float32)
        return np.clip(out, 0, 255).astype(np.uint8)

    # ---- calibration views ----------------------------------------------------------------------
    def checkerboard_views(self, n: int = 12, pattern: tuple[int, int] = (9, 6), square_m: float = 0.05, rng=None) -> list[np.ndarray]:
        """Photos of a checkerboard (pattern = inner corners) in random poses, through this lens."""
        rng = rng or self.rng
        w, h = self.cfg.image_size
        ppm = 2000  # board-image pixels per metre
        sq = int(round(square_m * ppm))
        cols, rows = pattern[0] + 1, pattern[1] + 1
        pad = sq
        board = np.full((rows * sq + 2 * pad, cols * sq + 2 * pad), 255, np.uint8)
        for j in range(rows):
            for i in range(cols):
                if (i + j) % 2 == 0:
                    board[pad + j * sq : pad + (j + 1) * sq, pad + i * sq : pad + (i + 1) * sq] = 0
        bw, bh = board.shape[1] / ppm, board.shape[0] / ppm
        to_m = np.array([[1 / ppm, 0, -bw / 2], [0, 1 / ppm, -bh / 2], [0, 0, 1]])
        views = []
        while len(views) < n:
            R = _rot(*np.radians(rng.uniform([-35, -35, -30], [35, 35, 30])))
            dist = rng.uniform(0.7, 1.2)
            # aim at a random point of the image so the corners cover the whole field of view
            aim = np.array([rng.uniform(-0.3, 0.3) * w, rng.uniform(-0.3, 0.3) * h]) / self.cfg.focal_px
            t = np.array([aim[0] * dist, aim[1] * dist, dist])
            H = self.K @ np.column_stack([R[:, 0], R[:, 1], t]) @ to_m
            corners = cv2.perspectiveTransform(np.array([[[0, 0], [board.shape[1], 0], [board.shape[1], board.shape[0]], [0, board.shape[0]]]], np.float32), H)[0]
            if (corners < 5).any() or (corners[:, 0] > w - 5).any() or (corners[:, 1] > h - 5).any():
                continue  # keep the whole board in view
            img = cv2.warpPerspective(board, H, (w, h), flags=cv2.INTER_AREA, borderValue=110)
            if self.dist is not None:
                img = cv2.remap(img, *self._dmap, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            img = cv2.GaussianBlur(img, (0, 0), self.cfg.blur_sigma) if self.cfg.blur_sigma > 0 else img
            img = np.clip(img + rng.normal(0, self.cfg.noise_sigma, img.shape), 0, 255).astype(np.uint8)
            views.append(img)
        return views


def fit_parallax(rig: SyntheticRig, scene: Scene, cfg, n: int = 12, kind: str = "homography", rng=None) -> Transform2D:
    """Fit the parallax model the way a user would: log detected vs true gripper centres.

    Drives the gripper to `n` positions on a grid, perceives each photo with no correction, and fits
    the observed canvas centre -> true canvas centre. The fit's `rms` is in canvas pixels.
    """
    from .pipeline import perceive

    rng = rng or np.random.default_rng(1)
    from ..core.sim import initial_state

    s0 = initial_state(scene)
    seen, true = [], []
    nx = max(2, int(round(math.sqrt(n * 16 / 9))))
    ny = max(2, int(math.ceil(n / nx)))
    nocorr = replace(cfg, parallax=None)
    empty = replace(scene, objects=(), targets=(), obstacles=())
    for gy in np.linspace(120, 960, ny):
        for gx in np.linspace(120, WIDTH - 120, nx):
            st = replace(s0, gripper=(float(gx), float(gy)), objects=())
            p = perceive(rig.photo(empty, st, rng), nocorr)
            seen.append(p.gripper.seen)
            true.append((gx, gy))
    return Transform2D.fit(np.array(seen), np.array(true), kind)
