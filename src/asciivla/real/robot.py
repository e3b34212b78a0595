"""The robot bridge: a small `Robot` interface, a simulated robot, and ROS 2 / Flexiv adapters.

Every robot takes targets in ITS OWN base frame, in metres, on the table plane; `deploy` maps an
action-grid cell to workspace metres (`transform.grid_to_workspace`) and then to the base frame with
a fitted `Transform2D`. The travel height, grip and release are the adapter's business.

    with SimRobot(scene, RobotConfig()) as robot:
        robot.home(); robot.move_to(0.30, 0.40); robot.grip(); robot.release()

ROS 2 (`rclpy`) and the Flexiv RDK (`flexivrdk`) are imported only when those robots connect.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..core import sim
from ..core.scene import Scene
from .transform import workspace_to_grid


class RobotError(RuntimeError):
    """The robot refused or failed a command, or is not connected."""


class RobotUnavailable(RobotError):
    """The adapter's library is not installed."""


@dataclass
class RobotConfig:
    z_travel_m: float = 0.10
    """tool height above the table for MOVE (base frame z, metres)"""
    z_grasp_m: float = 0.02
    """tool height for a grasp or a release"""
    speed_m_s: float = 0.10
    """Cartesian speed"""
    home_xy_m: tuple[float, float] | None = None
    """home position in the base frame (None: the robot's own home)"""
    ros_node: str = "asciivla_bridge"
    """ROS 2: node name"""
    ros_frame: str = "base_link"
    """ROS 2: frame of the published poses (the robot base frame of the fitted transform)"""
    ros_pose_topic: str = "/asciivla/target_pose"
    """ROS 2: geometry_msgs/PoseStamped topic for target poses"""
    ros_gripper_topic: str = "/asciivla/gripper"
    """ROS 2: std_msgs/Bool topic for the gripper (true closes)"""
    ros_stop_topic: str = "/asciivla/stop"
    """ROS 2: std_msgs/Empty topic on which a stop is sent (Ctrl-C, perception refusal, robot error)"""
    ros_state_topic: str = "/asciivla/tool_pose"
    """ROS 2: geometry_msgs/PoseStamped the arm reports (its tool pose); each motion waits until it is at the target (empty: do not wait)"""
    ros_gripper_state_topic: str = "/asciivla/gripper_state"
    """ROS 2: std_msgs/Bool the gripper reports (true: closed); each grip waits for it (empty: do not wait)"""
    ros_tolerance_m: float = 0.005
    """ROS 2: a reported tool pose this close to the target (metres) counts as arrived"""
    ros_timeout_s: float = 30.0
    """ROS 2: longest wait for the arm or gripper to report arrival before the run stops with a robot error"""
    ros_moveit: bool = False
    """ROS 2: plan each move with MoveIt's /compute_cartesian_path and execute it (else: publish the pose)"""
    ros_group: str = "manipulator"
    """ROS 2 MoveIt: planning group"""
    ros_ee_link: str = "tool0"
    """ROS 2 MoveIt: end-effector link"""
    flexiv_serial: str = ""
    """Flexiv: robot serial number, e.g. Rizon4-123456"""
    flexiv_gripper: str = ""
    """Flexiv: gripper name for flexivrdk.Gripper.Enable (empty: no gripper)"""


class Robot:
    """Base class. Subclasses implement the five motions; `outcome()` is for simulated robots."""

    def __init__(self, cfg: RobotConfig | None = None):
        self.cfg = cfg or RobotConfig()

    def connect(self) -> None:
        pass

    def close(self) -> None:
        pass

    def move_to(self, x_m: float, y_m: float) -> None:
        raise NotImplementedError

    def grip(self) -> None:
        raise NotImplementedError

    def release(self) -> None:
        raise NotImplementedError

    def home(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        """Halt any motion now (Ctrl-C, perception failure)."""

    def declare(self, reason: str) -> None:
        """The policy declared the task UNREACHABLE (only a simulator cares)."""

    def outcome(self) -> str | None:
        """A terminal episode outcome known to the robot ("success", "collision", ...), else None."""
        return None

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        try:
            if exc[0] is not None:
                self.stop()
        finally:
            self.close()


class SimRobot(Robot):
    """Drives `asciivla.core.sim`: its base frame IS the workspace frame, its state feeds SyntheticCamera."""

    def __init__(self, scene: Scene, cfg: RobotConfig | None = None):
        super().__init__(cfg)
        self.scene = scene
        self.state: sim.State | None = None
        self.results: list[sim.StepResult] = []

    def connect(self) -> None:
        self.state = sim.initial_state(self.scene)
        self.results = []

    def _step(self, action: str) -> None:
        if self.state is None:
            raise RobotError("sim robot not connected (use it as a context manager)")
        if self.state.done:
            raise RobotError(f"the simulated episode is over ({self.state.outcome.value})")
        self.state, res = sim.step(self.scene, self.state, action)
        self.results.append(res)

    def move_to(self, x_m: float, y_m: float) -> None:
        gx, gy = workspace_to_grid(x_m, y_m)
        self._step(f"MOVE({gx},{gy})")

    def grip(self) -> None:
        self._step("GRIP(PICK)")

    def release(self) -> None:
        self._step("GRIP(DROP)")

    def home(self) -> None:
        pass  # the episode starts at the scene's gripper position

    def declare(self, reason: str) -> None:
        self._step(f"UNREACHABLE({reason})")

    def outcome(self) -> str | None:
        if self.state is None or not self.state.done:
            return None
        return "success" if sim.is_success(self.scene, self.state) else self.state.outcome.value


class ROS2Robot(Robot):
    """ROS 2: publishes target poses (geometry_msgs/PoseStamped) and gripper commands (std_msgs/Bool),
    or, with `ros_moveit`, plans a Cartesian path with MoveIt and executes it.

    After each pose it waits until the arm's reported tool pose (`ros_state_topic`) is within
    `ros_tolerance_m` of the target, in the same frame; after each gripper command, until the gripper
    state (`ros_gripper_state_topic`) says the same. `stop()` publishes std_msgs/Empty on
    `ros_stop_topic`. Commands are sent reliable (depth 10); states are read best effort, which
    matches either kind of publisher. Needs `rclpy`, `geometry_msgs`, `std_msgs` (and `moveit_msgs`).
    """

    def connect(self) -> None:
        try:
            import rclpy
            from geometry_msgs.msg import PoseStamped
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.qos import qos_profile_sensor_data
            from std_msgs.msg import Bool, Empty
        except ImportError as e:
            raise RobotUnavailable(f"--robot ros2 needs rclpy and the ROS 2 message packages ({e}); source your ROS 2 install (or pip install 'asciivla[ros2]')") from e
        import time

        self._rclpy, self._time = rclpy, time
        if not rclpy.ok():
            rclpy.init()
        self.node = rclpy.create_node(self.cfg.ros_node)
        # an executor of its own: the camera (or a test's fake arm) may spin other nodes
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.pose_pub = self.node.create_publisher(PoseStamped, self.cfg.ros_pose_topic, 10)
        self.grip_pub = self.node.create_publisher(Bool, self.cfg.ros_gripper_topic, 10)
        self.stop_pub = self.node.create_publisher(Empty, self.cfg.ros_stop_topic, 10)
        self._tool = self._grip_state = None  # the latest reports
        if self.cfg.ros_state_topic:
            self.node.create_subscription(PoseStamped, self.cfg.ros_state_topic, self._on_tool, qos_profile_sensor_data)
        if self.cfg.ros_gripper_state_topic:
            self.node.create_subscription(Bool, self.cfg.ros_gripper_state_topic, self._on_grip, qos_profile_sensor_data)
        self._goal = None  # MoveIt: the trajectory being executed
        if self.cfg.ros_moveit:
            from moveit_msgs.action import ExecuteTrajectory
            from moveit_msgs.srv import GetCartesianPath
            from rclpy.action import ActionClient

            self.plan_cli = self.node.create_client(GetCartesianPath, "/compute_cartesian_path")
            self.exec_cli = ActionClient(self.node, ExecuteTrajectory, "/execute_trajectory")
            if not self.plan_cli.wait_for_service(timeout_sec=5.0):
                raise RobotError("MoveIt /compute_cartesian_path is not available")

    def _on_tool(self, msg) -> None:
        self._tool = msg

    def _on_grip(self, msg) -> None:
        self._grip_state = msg.data

    def _wait(self, what: str, arrived) -> None:
        """Spin until `arrived()` or `ros_timeout_s`; a timeout is a RobotError (the run stops)."""
        deadline = self._time.monotonic() + self.cfg.ros_timeout_s
        while not arrived():
            if self._time.monotonic() > deadline:
                raise RobotError(f"ROS 2: {what} not reported within {self.cfg.ros_timeout_s:.0f} s")
            self.executor.spin_once(timeout_sec=0.02)

    def _at(self, x: float, y: float, z: float) -> bool:
        t = self._tool
        if t is None:
            return False
        if t.header.frame_id != self.cfg.ros_frame:
            raise RobotError(f"ROS 2: the arm reports its tool pose in frame {t.header.frame_id!r}, not {self.cfg.ros_frame!r}")
        p = t.pose.position
        return ((p.x - x) ** 2 + (p.y - y) ** 2 + (p.z - z) ** 2) ** 0.5 <= self.cfg.ros_tolerance_m

    def _pose(self, x: float, y: float, z: float):
        from geometry_msgs.msg import PoseStamped

        p = PoseStamped()
        p.header.frame_id = self.cfg.ros_frame
        p.header.stamp = self.node.get_clock().now().to_msg()
        p.pose.position.x, p.pose.position.y, p.pose.position.z = float(x), float(y), float(z)
        p.pose.orientation.x, p.pose.orientation.w = 1.0, 0.0  # tool pointing down
        return p

    def _go(self, x: float, y: float, z: float) -> None:
        pose = self._pose(x, y, z)
        if not self.cfg.ros_moveit:
            self.pose_pub.publish(pose)
            if self.cfg.ros_state_topic:
                self._wait(f"tool pose ({x:.3f}, {y:.3f}, {z:.3f}) m on {self.cfg.ros_state_topic}", lambda: self._at(x, y, z))
            else:
                self.executor.spin_once(timeout_sec=0.05)
            return
        # MoveIt: written against moveit_msgs, but not tested here (moveit_msgs has no PyPI wheel)
        from moveit_msgs.action import ExecuteTrajectory
        from moveit_msgs.srv import GetCartesianPath

        req = GetCartesianPath.Request()
        req.header.frame_id = self.cfg.ros_frame
        req.group_name = self.cfg.ros_group
        req.link_name = self.cfg.ros_ee_link
        req.waypoints = [pose.pose]
        req.max_step = 0.01
        req.avoid_collisions = True
        fut = self.plan_cli.call_async(req)
        self.executor.spin_until_future_complete(fut, timeout_sec=10.0)
        res = fut.result()
        if res is None or res.fraction < 0.999:
            raise RobotError(f"MoveIt planned {0 if res is None else res.fraction:.0%} of the Cartesian path to ({x:.3f}, {y:.3f}, {z:.3f})")
        goal = ExecuteTrajectory.Goal()
        goal.trajectory = res.solution
        gf = self.exec_cli.send_goal_async(goal)
        self.executor.spin_until_future_complete(gf, timeout_sec=10.0)
        handle = gf.result()
        if handle is None or not handle.accepted:
            raise RobotError("MoveIt rejected the trajectory")
        self._goal = handle
        rf = handle.get_result_async()
        self.executor.spin_until_future_complete(rf, timeout_sec=60.0)
        self._goal = None

    def move_to(self, x_m: float, y_m: float) -> None:
        self._go(x_m, y_m, self.cfg.z_travel_m)
        self._xy = (x_m, y_m)

    def _gripper(self, close: bool) -> None:
        from std_msgs.msg import Bool

        x, y = getattr(self, "_xy", (None, None))
        if x is not None:
            self._go(x, y, self.cfg.z_grasp_m)
        self.grip_pub.publish(Bool(data=close))
        if self.cfg.ros_gripper_state_topic:
            self._wait(f"gripper {'closed' if close else 'open'} on {self.cfg.ros_gripper_state_topic}", lambda: self._grip_state == close)
        else:
            self.executor.spin_once(timeout_sec=0.5)
        if x is not None:
            self._go(x, y, self.cfg.z_travel_m)

    def grip(self) -> None:
        self._gripper(True)

    def release(self) -> None:
        self._gripper(False)

    def home(self) -> None:
        if self.cfg.home_xy_m is not None:
            self.move_to(*self.cfg.home_xy_m)

    def stop(self) -> None:
        if getattr(self, "node", None) is None:
            return
        from std_msgs.msg import Empty

        self.stop_pub.publish(Empty())
        if self._goal is not None:
            self._goal.cancel_goal_async()
        self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        node = getattr(self, "node", None)
        if node is not None:
            self.executor.remove_node(node)
            self.executor.shutdown()
            node.destroy_node()
            self.node = None


class FlexivRobot(Robot):
    """Flexiv Rizon through the Flexiv RDK (`flexivrdk`, v1.x API: NRT primitive execution).

    MoveL primitives in the WORLD frame with the tool pointing down; the optional gripper through
    `flexivrdk.Gripper`. The RDK ships wheels for Python 3.10 and 3.12 only.
    """

    def connect(self) -> None:
        try:
            import flexivrdk
        except ImportError as e:
            raise RobotUnavailable("--robot flexiv needs the Flexiv RDK: pip install flexivrdk (wheels for Python 3.10/3.12 only)") from e
        if not self.cfg.flexiv_serial:
            raise RobotError("--robot flexiv needs the robot serial number (flexiv_serial)")
        import time

        self._rdk, self._time = flexivrdk, time
        self.robot = flexivrdk.Robot(self.cfg.flexiv_serial)
        if self.robot.fault() and not self.robot.ClearFault():
            raise RobotError("Flexiv: cannot clear the robot fault")
        self.robot.Enable()
        t0 = time.time()
        while not self.robot.operational():
            if time.time() - t0 > 30:
                raise RobotError("Flexiv: robot not operational after 30 s")
            time.sleep(0.5)
        self.robot.SwitchMode(flexivrdk.Mode.NRT_PRIMITIVE_EXECUTION)
        self.gripper = None
        if self.cfg.flexiv_gripper:
            self.gripper = flexivrdk.Gripper(self.robot)
            self.gripper.Enable(self.cfg.flexiv_gripper)

    def _primitive(self, name: str, params: dict, timeout: float = 60.0) -> None:
        self.robot.ExecutePrimitive(name, params)
        t0 = self._time.time()
        while not self.robot.primitive_states().get("reachedTarget", False):
            if self.robot.fault():
                raise RobotError(f"Flexiv fault during {name}")
            if self._time.time() - t0 > timeout:
                raise RobotError(f"Flexiv {name} did not reach its target in {timeout:.0f} s")
            self._time.sleep(0.05)

    def _go(self, x: float, y: float, z: float) -> None:
        target = self._rdk.Coord([x, y, z], [180.0, 0.0, 180.0], ["WORLD", "WORLD_ORIGIN"])
        self._primitive("MoveL", {"target": target, "vel": self.cfg.speed_m_s})

    def move_to(self, x_m: float, y_m: float) -> None:
        self._go(x_m, y_m, self.cfg.z_travel_m)
        self._xy = (x_m, y_m)

    def _grasp(self, close: bool) -> None:
        x, y = getattr(self, "_xy", (None, None))
        if x is not None:
            self._go(x, y, self.cfg.z_grasp_m)
        if self.gripper is not None:
            if close:
                self.gripper.Grasp(20.0)
            else:
                self.gripper.Move(0.08, 0.1, 20.0)
            self._time.sleep(1.0)
        if x is not None:
            self._go(x, y, self.cfg.z_travel_m)

    def grip(self) -> None:
        self._grasp(True)

    def release(self) -> None:
        self._grasp(False)

    def home(self) -> None:
        if self.cfg.home_xy_m is not None:
            self.move_to(*self.cfg.home_xy_m)
        else:
            self._primitive("Home", {})

    def stop(self) -> None:
        r = getattr(self, "robot", None)
        if r is not None:
            r.Stop()
