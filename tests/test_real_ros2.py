"""The ROS 2 robot and camera against real rclpy: `asciivla deploy --robot ros2 --camera ros2:TOPIC`
drives an in-process fake arm, a node that steps the simulator on what it receives, reports its tool
pose and gripper state like an arm driver, publishes synthetic-camera photos, and records every message.

Runs where the `ros2` extra is installed (`scripts/setup_venv.sh` installs it; CI fails, never skips,
without it). Each test is its own ROS 2 world: a domain id of its own, automatic discovery off (the fake arm and
the adapter are nodes of one process), rclpy initialised and shut down around it.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from asciivla.acting.policy import TeacherPolicy
from asciivla.core import dsl, sim
from asciivla.core.scenes import generate_scene
from asciivla.core.teacher import Teacher
from asciivla.real.camera import CameraConfig, CameraError, ROS2Camera, image_to_rgb, open_camera
from asciivla.real.robot import RobotConfig
from asciivla.real.synthetic import SyntheticRig
from asciivla.real.transform import Transform2D, grid_to_workspace, px_to_workspace

DOWN = (1.0, 0.0, 0.0, 0.0)  # the tool-pointing-down quaternion (x, y, z, w) of every target pose
IMAGE_TOPIC = "/fake_arm/image_raw"
# a base frame rotated 90 deg from the workspace and set off it, so metres are checked, not cells
TO_BASE = Transform2D(np.array([[0.0, -1.0, 0.9], [1.0, 0.0, -0.7], [0.0, 0.0, 1.0]]), "affine")
RCFG = RobotConfig(z_travel_m=0.12, z_grasp_m=0.03, ros_frame="table_base", ros_pose_topic="/arm/target_pose",
                   ros_gripper_topic="/arm/gripper", ros_stop_topic="/arm/stop", ros_state_topic="/arm/tool_pose",
                   ros_gripper_state_topic="/arm/gripper_state", ros_timeout_s=120.0)  # generous: CI machines vary
SEED, REGIME = 8, "simple"  # put the red object on the red target: MOVEs, a PICK and a DROP
# rosidl's parser imports lark-parser 0.12, which imports the deprecated sre_parse
pytestmark = pytest.mark.filterwarnings("ignore:module 'sre_:DeprecationWarning")


# ---- no ROS needed ---------------------------------------------------------------------------------
def _msg(px: np.ndarray, encoding: str, pad: int = 0):
    h, w = px.shape[:2]
    rows = px.reshape(h, -1)
    rows = np.hstack([rows, np.zeros((h, pad), np.uint8)])
    return SimpleNamespace(height=h, width=w, encoding=encoding, step=rows.shape[1], data=rows.tobytes())


def test_image_encodings_become_rgb():
    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    assert np.array_equal(image_to_rgb(_msg(rgb, "rgb8")), rgb)
    assert np.array_equal(image_to_rgb(_msg(rgb[..., ::-1].copy(), "bgr8", pad=3)), rgb)  # padded rows
    rgba = np.dstack([rgb, np.full((4, 5), 7, np.uint8)])
    assert np.array_equal(image_to_rgb(_msg(rgba, "rgba8")), rgb)
    assert np.array_equal(image_to_rgb(_msg(rgba[..., [2, 1, 0, 3]].copy(), "bgra8")), rgb)
    grey = rgb[..., 0].copy()
    assert np.array_equal(image_to_rgb(_msg(grey, "mono8")), np.dstack([grey] * 3))
    with pytest.raises(CameraError, match="encoding '16UC1' is not supported"):
        image_to_rgb(_msg(grey, "16UC1"))
    short = _msg(rgb, "rgb8")
    short.data = short.data[:-1]
    with pytest.raises(CameraError, match="does not hold"):
        image_to_rgb(short)


def test_ros2_camera_source_needs_a_topic(tmp_path, capsys):
    from asciivla.real.cli import deploy_main

    assert isinstance(open_camera(CameraConfig("ros2:/cam/image")), ROS2Camera)
    rc = deploy_main(["--robot", "ros2", "--camera", "ros2:", "--instruction", "go", "--dry-run", "--log-dir", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "needs a topic" in err[0]


@pytest.mark.parametrize("dry_run, needs", [(False, "--robot ros2 needs rclpy"), (True, "--camera ros2:TOPIC needs rclpy")])
def test_without_rclpy_deploy_says_so_in_one_line(tmp_path, monkeypatch, capsys, dry_run, needs):
    """Whether or not rclpy is installed here: hide it, and both adapters name what is missing."""
    from asciivla.real.cli import deploy_main

    monkeypatch.setitem(sys.modules, "rclpy", None)  # `import rclpy` now raises ImportError
    argv = ["--robot", "ros2", "--camera", "ros2:/cam/image", "--instruction", "go", "--log-dir", str(tmp_path / "run")]
    assert deploy_main(argv + (["--dry-run"] if dry_run else [])) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needs in err[0] and "asciivla[ros2]" in err[0]


# ---- a ROS 2 world per test ------------------------------------------------------------------------
def _require_ros():
    try:
        import rclpy  # noqa: F401
        from geometry_msgs.msg import PoseStamped  # noqa: F401
        from sensor_msgs.msg import Image  # noqa: F401
        from std_msgs.msg import Bool, Empty  # noqa: F401
    except ImportError as e:
        if os.environ.get("CI"):
            pytest.fail(f"CI sets up the ros2 extra (scripts/setup_venv.sh), but: {e}")
        pytest.skip(f"ROS 2 is not installed here ({e}): pip install 'asciivla[ros2]' (Linux x86_64, Python 3.11)")


@pytest.fixture
def ros(tmp_path, monkeypatch):
    """rclpy initialised in an isolated world: own domain id, no discovery outside this process, logs in tmp."""
    _require_ros()
    import rclpy

    monkeypatch.setenv("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(1 + os.getpid() % 100))  # 1..100: valid on Linux
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")  # the fake arm shares this process's participant
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    rclpy.init()
    yield rclpy
    rclpy.shutdown()


class FakeArm:
    """A simulated arm on the adapter's topics, spun by an executor in a thread of its own.

    Target poses (base frame) are mapped back to workspace metres and a grid cell; a pose whose x/y
    differs from the last one is a MOVE of the simulator, a pose at the same x/y (descend, ascend) moves
    nothing on the grid; gripper true/false is GRIP(PICK)/GRIP(DROP). After each command it reports
    the commanded pose and the gripper state, then re-photographs the table through the synthetic rig
    (published every 0.1 s). With `spoil_after`, frames after that many simulator steps are blank
    (perception must refuse them). `got` records every message received, in order.
    """

    def __init__(self, rcfg: RobotConfig, seed: int, regime: str, to_base: Transform2D, spoil_after: int | None = None):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import Image
        from std_msgs.msg import Bool, Empty

        self.rcfg, self.to_base, self.spoil_after = rcfg, to_base, spoil_after
        self.to_ws = Transform2D(np.linalg.inv(to_base.matrix))
        self.scene = generate_scene(seed, regime)
        self.state = sim.initial_state(self.scene)
        self.rig, self.rng = SyntheticRig(seed=seed), np.random.default_rng(seed + 1)
        self.lock = threading.Lock()
        self.got: list[tuple] = []
        self.steps = 0  # simulator steps taken
        self._Image, self._Bool = Image, Bool
        n = self.node = rclpy.create_node("fake_arm")
        n.create_subscription(PoseStamped, rcfg.ros_pose_topic, self._on_pose, 10)
        n.create_subscription(Bool, rcfg.ros_gripper_topic, self._on_gripper, 10)
        n.create_subscription(Empty, rcfg.ros_stop_topic, lambda _: self.got.append(("stop",)), 10)
        self.tool_pub = n.create_publisher(PoseStamped, rcfg.ros_state_topic, 10)
        self.grip_pub = n.create_publisher(Bool, rcfg.ros_gripper_state_topic, 10)
        self.image_pub = n.create_publisher(Image, IMAGE_TOPIC, 1)
        # it starts where the scene's gripper is, at travel height, gripper open
        gx, gy = px_to_workspace(self.scene.gripper.x, self.scene.gripper.y)
        self.tool = PoseStamped()
        self.tool.header.frame_id = rcfg.ros_frame
        p = self.tool.pose.position
        (p.x, p.y), p.z = to_base.apply((gx, gy)).tolist(), rcfg.z_travel_m
        self.closed, self._moved = False, False
        self.frame = self._image()
        n.create_timer(0.1, self._tick)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.executor.shutdown()
        self.thread.join(timeout=10)
        self.node.destroy_node()

    def _image(self):
        if self.spoil_after is not None and self.steps >= self.spoil_after:
            rgb = np.full((960, 1280, 3), 128, np.uint8)  # no tags, no table: must be refused
        else:
            rgb = self.rig.photo(self.scene, self.state, self.rng)
        m = self._Image(height=rgb.shape[0], width=rgb.shape[1], encoding="rgb8", step=rgb.shape[1] * 3, data=rgb.tobytes())
        m.header.frame_id = "overhead_camera"
        return m

    def _step(self, action: str) -> None:
        if not self.state.done:
            self.state, _ = sim.step(self.scene, self.state, action)
        self.steps += 1
        self._moved = True

    def _photograph(self) -> None:
        """A new photo after a motion. The timer cannot publish the old one meanwhile (one thread
        runs every callback of this node), and the camera drops what was queued before it reads."""
        if self._moved:
            self.frame, self._moved = self._image(), False

    def _on_pose(self, msg) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        stamped = msg.header.stamp.sec > 0 or msg.header.stamp.nanosec > 0
        self.got.append(("pose", msg.header.frame_id, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), stamped))
        old = self.tool.pose.position
        with self.lock:
            if (p.x, p.y) != (old.x, old.y):
                gx, gy = self._cell(p.x, p.y)
                self._step(f"MOVE({gx},{gy})")
            self.tool = msg
            self._report()
            self._photograph()

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        from asciivla.real.transform import workspace_to_grid

        return workspace_to_grid(*self.to_ws.apply((x, y)).tolist())

    def _on_gripper(self, msg) -> None:
        self.got.append(("gripper", msg.data))
        with self.lock:
            self._step("GRIP(PICK)" if msg.data else "GRIP(DROP)")
            self.closed = msg.data
            self._report()
            self._photograph()

    def _report(self) -> None:
        self.tool_pub.publish(self.tool)
        self.grip_pub.publish(self._Bool(data=self.closed))

    def _tick(self) -> None:
        self.image_pub.publish(self.frame)
        self._report()

    def wait_for(self, n: int, timeout: float = 60.0) -> None:
        """Until `n` messages are recorded (a stop is fire-and-forget), then a little longer."""
        t0 = time.monotonic()
        while len(self.got) < n and time.monotonic() - t0 < timeout:
            time.sleep(0.02)
        time.sleep(0.5)  # anything sent after it would show up now


class GroundTruthTeacher:
    """The teacher reading the fake arm's simulator (a real arm has no ground truth to read)."""

    name = "teacher"

    def __init__(self, arm: FakeArm, interrupt_at: int | None = None):
        self.arm, self.interrupt_at, self.teacher = arm, interrupt_at, TeacherPolicy()

    def act(self, batch):
        (ob,) = batch
        if len(ob.actions) == self.interrupt_at:
            raise KeyboardInterrupt  # Ctrl-C while the policy thinks
        with self.arm.lock:
            return self.teacher.act([replace(ob, scene=self.arm.scene, state=self.arm.state)])


def teacher_plan(seed: int, regime: str) -> list[str]:
    """The teacher's episode in the bare simulator: what the arm must be told, in order."""
    scene = generate_scene(seed, regime)
    state, teacher, plan = sim.initial_state(scene), Teacher(scene), []
    while not state.done:
        plan.append(teacher.act(state))
        state, _ = sim.step(scene, state, plan[-1])
    assert sim.is_success(scene, state)
    return plan


def planned_messages(plan: list[str], rcfg: RobotConfig = RCFG, to_base: Transform2D = TO_BASE) -> list[tuple]:
    """MOVE: one pose at travel height over the cell centre (base frame, metres); a grip: descend to the
    grasp height, close/open, ascend again."""
    out, xy = [], None

    def pose(z):
        return ("pose", rcfg.ros_frame, (*xy, z), DOWN, True)

    for text in plan:
        a = dsl.parse(text)
        if isinstance(a, dsl.Move):
            xy = tuple(float(v) for v in to_base.apply(grid_to_workspace(a.x, a.y)))
            out.append(pose(rcfg.z_travel_m))
        else:
            out += [pose(rcfg.z_grasp_m), ("gripper", a.mode == "PICK"), pose(rcfg.z_travel_m)]
    return out


def _deploy(tmp_path, monkeypatch, arm: FakeArm, horizon: int, interrupt_at: int | None = None) -> tuple[int, dict]:
    """`asciivla deploy --robot ros2 --camera ros2:...` with the ground-truth teacher."""
    import json

    from asciivla.real import deploy
    from asciivla.real.cli import deploy_main

    def load_policy(spec):
        assert spec == "teacher"
        return GroundTruthTeacher(arm, interrupt_at)

    monkeypatch.setattr(deploy, "load_policy", load_policy)
    arm.rig.true_parallax().save(tmp_path / "parallax.json")
    (tmp_path / "real.yaml").write_text(yaml.safe_dump({"format_version": 1, "parallax": "parallax.json"}))
    TO_BASE.save(tmp_path / "to_base.json")
    c = RCFG
    rc = deploy_main([
        "--robot", "ros2", "--camera", f"ros2:{IMAGE_TOPIC}", "--policy", "teacher", "--instruction", arm.scene.instruction,
        "--config", str(tmp_path / "real.yaml"), "--transform", str(tmp_path / "to_base.json"), "--horizon", str(horizon),
        "--log-dir", str(tmp_path / "run"), "--no-save-frames", "--camera-timeout-s", "120",
        "--robot-cfg.z-travel-m", str(c.z_travel_m), "--robot-cfg.z-grasp-m", str(c.z_grasp_m), "--robot-cfg.ros-frame", c.ros_frame,
        "--robot-cfg.ros-pose-topic", c.ros_pose_topic, "--robot-cfg.ros-gripper-topic", c.ros_gripper_topic,
        "--robot-cfg.ros-stop-topic", c.ros_stop_topic, "--robot-cfg.ros-state-topic", c.ros_state_topic,
        "--robot-cfg.ros-gripper-state-topic", c.ros_gripper_state_topic, "--robot-cfg.ros-timeout-s", str(c.ros_timeout_s),
    ])
    steps = [json.loads(line) for line in (tmp_path / "run" / "steps.jsonl").read_text().splitlines()]
    return rc, {"summary": json.loads((tmp_path / "run" / "summary.json").read_text()), "steps": steps}


@pytest.mark.timeout(900)
def test_teacher_episode_through_the_fake_arm(ros, tmp_path, monkeypatch):
    plan = teacher_plan(SEED, REGIME)
    assert "GRIP(PICK)" in plan and "GRIP(DROP)" in plan
    with FakeArm(RCFG, SEED, REGIME, TO_BASE) as arm:
        rc, run = _deploy(tmp_path, monkeypatch, arm, horizon=len(plan))
        arm.wait_for(len(planned_messages(plan)))
    assert rc == 0 and run["summary"]["stop"] == "horizon"
    assert [s["action"] for s in run["steps"]] == plan and all(s["event"] == "executed" for s in run["steps"])
    assert arm.got == planned_messages(plan)  # no stop: the run ended normally
    assert sim.is_success(arm.scene, arm.state)
    # every target is a real place on the table: z only ever the two heights, x/y inside the workspace
    zs = {m[2][2] for m in arm.got if m[0] == "pose"}
    assert zs == {RCFG.z_travel_m, RCFG.z_grasp_m}
    ws = TO_BASE  # base -> workspace: inside 1.44 x 0.81 m
    inv = Transform2D(np.linalg.inv(ws.matrix))
    for m in arm.got:
        if m[0] == "pose":
            x, y = inv.apply(m[2][:2])
            assert 0 <= x <= 1.44 and 0 <= y <= 0.81


@pytest.mark.timeout(900)
def test_ctrl_c_sends_a_stop_and_nothing_after(ros, tmp_path, monkeypatch):
    plan = teacher_plan(SEED, REGIME)
    k = 2
    with FakeArm(RCFG, SEED, REGIME, TO_BASE) as arm:
        rc, run = _deploy(tmp_path, monkeypatch, arm, horizon=len(plan), interrupt_at=k)
        arm.wait_for(len(planned_messages(plan[:k])) + 1)
    assert rc == 130 and run["summary"]["stop"] == "interrupted"
    assert arm.got == planned_messages(plan[:k]) + [("stop",)]


@pytest.mark.timeout(900)
def test_perception_refusal_sends_a_stop_and_nothing_after(ros, tmp_path, monkeypatch):
    plan = teacher_plan(SEED, REGIME)
    k = 2  # the camera goes blank after two simulator steps
    with FakeArm(RCFG, SEED, REGIME, TO_BASE, spoil_after=k) as arm:
        rc, run = _deploy(tmp_path, monkeypatch, arm, horizon=len(plan))
        arm.wait_for(len(planned_messages(plan[:k])) + 1)
    assert rc == 1 and run["summary"]["stop"] == "perception_failure"
    assert run["steps"][-1]["event"] == "perception_failure" and len(run["steps"]) == k + 1
    assert arm.got == planned_messages(plan[:k]) + [("stop",)]


@pytest.mark.timeout(300)
def test_ros2_camera_reads_published_synthetic_frames(ros):
    """Frames published by the fake arm arrive pixel for pixel; nothing published is a CameraError."""
    with FakeArm(RCFG, SEED, REGIME, TO_BASE) as arm:
        with ROS2Camera(CameraConfig(f"ros2:{IMAGE_TOPIC}", timeout_s=30)) as cam:
            got = cam.read()
        sent = image_to_rgb(arm.frame)
    assert got.shape == (960, 1280, 3) and np.array_equal(got, sent)
    assert got.std() > 10  # a photo, not a blank
    with ROS2Camera(CameraConfig("ros2:/nobody/publishes", timeout_s=0.5)) as cam:
        with pytest.raises(CameraError, match="no image on ROS 2 topic /nobody/publishes"):
            cam.read()
