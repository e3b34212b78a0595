"""Camera sources behind one small interface: `with camera: rgb = camera.read()`.

    OpenCVCamera    a device index ("0") or a stream URL (rtsp://, http://)
    VideoCamera     a video file, frame by frame
    FolderCamera    a folder of images, in name order (replay of a recorded session)
    SyntheticCamera the simulator seen through `synthetic.SyntheticRig` (tests, dry runs)
    ROS2Camera      sensor_msgs/Image on a ROS 2 topic ("ros2:/camera/image_raw")

`read()` returns an RGB uint8 frame or raises `CameraError` (end of a file/folder included).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .calibration import IMAGE_EXTS

VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


class CameraError(RuntimeError):
    """The camera cannot be opened, or has no more frames."""


class CameraUnavailable(CameraError):
    """The camera's library is not installed."""


@dataclass
class CameraConfig:
    source: str
    """device index, stream URL, video file, image folder, "synthetic", or "ros2:TOPIC" """
    width: int | None = None
    """requested capture width (OpenCV devices only)"""
    height: int | None = None
    """requested capture height (OpenCV devices only)"""
    warmup_frames: int = 5
    """frames dropped after opening a device (auto-exposure settles)"""
    loop: bool = False
    """folder/video: start again at the end instead of stopping"""
    timeout_s: float = 10.0
    """ROS 2: longest wait for the next image before the run stops with a camera error"""


class Camera:
    """Base class: `connect`, `read`, `close`; a context manager."""

    def connect(self) -> None:
        pass

    def read(self) -> np.ndarray:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class OpenCVCamera(Camera):
    """`cv2.VideoCapture` over a device index or URL (also used by VideoCamera)."""

    def __init__(self, cfg: CameraConfig):
        self.cfg = cfg
        self.cap = None

    def _open_target(self):
        s = self.cfg.source
        return int(s) if s.isdigit() else s

    def connect(self) -> None:
        import cv2

        self.cap = cv2.VideoCapture(self._open_target())
        if not self.cap.isOpened():
            raise CameraError(f"cannot open camera {self.cfg.source!r}")
        if self.cfg.width:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.cfg.width)
        if self.cfg.height:
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.cfg.height)
        for _ in range(self.cfg.warmup_frames):
            self.cap.read()

    def read(self) -> np.ndarray:
        if self.cap is None:
            raise CameraError("camera not connected (use it as a context manager)")
        ok, bgr = self.cap.read()
        if not ok:
            raise CameraError(f"no frame from {self.cfg.source!r}")
        return bgr[..., ::-1].copy()

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class VideoCamera(OpenCVCamera):
    """A video file, one frame per `read`; `loop` rewinds at the end."""

    def connect(self) -> None:
        if not Path(self.cfg.source).is_file():
            raise CameraError(f"no video file {self.cfg.source!r}")
        self.cfg.warmup_frames = 0
        super().connect()

    def read(self) -> np.ndarray:
        import cv2

        try:
            return super().read()
        except CameraError:
            if not self.cfg.loop:
                raise CameraError(f"end of video {self.cfg.source!r}") from None
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            return super().read()


class FolderCamera(Camera):
    """Images of a folder in name order: a file-backed camera for replays and tests."""

    def __init__(self, cfg: CameraConfig):
        self.cfg = cfg
        self.paths: list[Path] = []
        self.i = 0

    def connect(self) -> None:
        folder = Path(self.cfg.source)
        if not folder.is_dir():
            raise CameraError(f"no image folder {folder}")
        self.paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not self.paths:
            raise CameraError(f"no images in {folder}")
        self.i = 0

    def read(self) -> np.ndarray:
        import cv2

        if self.i >= len(self.paths):
            if not self.cfg.loop or not self.paths:
                raise CameraError(f"end of image folder {self.cfg.source!r} ({len(self.paths)} frames)")
            self.i = 0
        p = self.paths[self.i]
        self.i += 1
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if bgr is None:
            raise CameraError(f"cannot read image {p}")
        return bgr[..., ::-1].copy()


class SyntheticCamera(Camera):
    """Photographs whatever scene/state `world` (e.g. a `SimRobot`) holds now, through a synthetic rig."""

    def __init__(self, world, rig=None, seed: int = 0):
        from .synthetic import SyntheticRig

        self.world = world
        self.rig = rig or SyntheticRig(seed=seed)
        self.rng = np.random.default_rng(seed + 1)

    def read(self) -> np.ndarray:
        if getattr(self.world, "scene", None) is None:
            raise CameraError("synthetic camera: the simulated world has no scene (robot not connected?)")
        return self.rig.photo(self.world.scene, self.world.state, self.rng)


# sensor_msgs/Image encodings of 8-bit colour or grey frames -> channels per pixel
_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


def image_to_rgb(msg) -> np.ndarray:
    """A sensor_msgs/Image (8-bit rgb, bgr, rgba, bgra or mono) as an RGB uint8 array."""
    ch = _ENCODINGS.get(msg.encoding.lower())
    if ch is None:
        raise CameraError(f"ROS 2 image encoding {msg.encoding!r} is not supported (use one of {', '.join(_ENCODINGS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = np.frombuffer(msg.data, np.uint8)
    if h == 0 or w == 0 or step < w * ch or buf.size < h * step:
        raise CameraError(f"ROS 2 image of {buf.size} bytes does not hold {w}x{h} {msg.encoding} pixels with row step {step}")
    px = buf[: h * step].reshape(h, step)[:, : w * ch].reshape(h, w, ch)
    enc = msg.encoding.lower()
    if ch == 1:
        return np.repeat(px, 3, axis=2)
    if enc.startswith("bgr"):
        return px[..., 2::-1].copy()
    return px[..., :3].copy()


class ROS2Camera(Camera):
    """Images from a ROS 2 topic (source "ros2:/camera/image_raw"), read best effort, depth 1.

    `read` drops any image already queued and returns the first one that arrives after it is called,
    so that a frame does not predate the motion before it (as long as the camera's latency is below
    its frame period); no image within `timeout_s` is a CameraError.
    """

    def __init__(self, cfg: CameraConfig, node_name: str = "asciivla_camera"):
        self.cfg = cfg
        self.topic = cfg.source.removeprefix("ros2:")
        self.node_name = node_name
        self.node = None
        self._latest, self._count = None, 0

    def connect(self) -> None:
        if not self.topic:
            raise CameraError("--camera ros2:TOPIC needs a topic, e.g. ros2:/camera/image_raw")
        try:
            import rclpy
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
            from sensor_msgs.msg import Image
        except ImportError as e:
            raise CameraUnavailable(f"--camera ros2:TOPIC needs rclpy and sensor_msgs ({e}); source your ROS 2 install (or pip install 'asciivla[ros2]')") from e
        if not rclpy.ok():
            rclpy.init()
        self.node = rclpy.create_node(self.node_name)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        # best effort matches a reliable or a best-effort camera driver; depth 1: only the newest matters
        qos = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(Image, self.topic, self._on_image, qos)

    def _on_image(self, msg) -> None:
        self._latest, self._count = msg, self._count + 1

    def read(self) -> np.ndarray:
        import time

        if self.node is None:
            raise CameraError("camera not connected (use it as a context manager)")
        # drop what is already queued: it may show the scene before the last motion ended
        while True:
            seen = self._count
            self.executor.spin_once(timeout_sec=0)
            if self._count == seen:
                break
        deadline = time.monotonic() + self.cfg.timeout_s
        while self._count == seen:
            if time.monotonic() > deadline:
                raise CameraError(f"no image on ROS 2 topic {self.topic} within {self.cfg.timeout_s:.0f} s")
            self.executor.spin_once(timeout_sec=0.02)
        return image_to_rgb(self._latest)

    def close(self) -> None:
        if self.node is not None:
            self.executor.remove_node(self.node)
            self.executor.shutdown()
            self.node.destroy_node()
            self.node = None


def open_camera(cfg: CameraConfig, world=None, seed: int = 0) -> Camera:
    """The camera class for a source string (see the module docstring); `seed` poses the synthetic rig."""
    s = cfg.source
    if s == "synthetic":
        if world is None:
            raise CameraError("--camera synthetic needs the simulated robot (--robot sim)")
        return SyntheticCamera(world, seed=seed)
    if s.startswith("ros2:"):
        return ROS2Camera(cfg)
    if s.isdigit() or "://" in s:
        return OpenCVCamera(cfg)
    p = Path(s)
    if p.is_dir():
        return FolderCamera(cfg)
    if p.suffix.lower() in VIDEO_EXTS:
        return VideoCamera(cfg)
    raise CameraError(f"camera source {s!r} is not a device index, URL, video file, image folder, 'synthetic' or 'ros2:TOPIC'")
