"""The sim's client side, for programs that drive the sim bridge over ROS (the scripted operator,
the experimenter): the sim-only scene topics, the TCP pose and gripper, and a `Driver` that spins
until a condition holds. A node of its own; the sim-only topics never exist on the real robot.
"""

import json
import time

from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from taksie_common import contract as c
from taksie_common import messages
from taksie_common.scene_state import SceneState
from taksie_ros.qos import profile


class SimClient(Node):
    """Reads the scene (`/sim/scene_state`), the task detector (`/sim/task_success`) and, while
    :meth:`watch_robot` is on (from the start with ``robot``), the TCP pose and the gripper width;
    resets the scene (`/sim/reset`) and names the task to judge (`/sim/task`)."""

    def __init__(self, name: str, *, robot: bool = True, **kwargs):
        super().__init__(name, **kwargs)
        self.scene = None
        self.success = None
        self.tcp = None
        self.gripper_width = None
        self._robot = []  # the robot state subscriptions while watched
        self.create_subscription(String, c.SIM_SCENE_STATE.topic, self._on_scene, profile(c.SIM_SCENE_STATE))
        self.create_subscription(String, c.SIM_TASK_SUCCESS.topic, self._on_success, profile(c.SIM_TASK_SUCCESS))
        self.watch_robot(robot)
        self.pub_reset = self.create_publisher(String, c.SIM_RESET.topic, profile(c.SIM_RESET))
        self.pub_task = self.create_publisher(String, c.SIM_TASK.topic, profile(c.SIM_TASK))

    @property
    def watching_robot(self) -> bool:
        return bool(self._robot)

    def watch_robot(self, on: bool) -> None:
        """Subscribe the TCP pose and the gripper state (on), or drop them and forget the last
        values (off): the pose comes at the broadcaster's rate (120 Hz in the sim), and every message
        costs a Python callback that a client which only judges rollouts does not need."""
        if on and not self._robot:
            self._robot = [
                self.create_subscription(PoseStamped, c.CURRENT_POSE.topic, self._on_pose, profile(c.CURRENT_POSE)),
                self.create_subscription(JointState, c.GRIPPER_JOINT_STATES.topic, self._on_gripper,
                                         profile(c.GRIPPER_JOINT_STATES))]
        elif not on and self._robot:
            for sub in self._robot:
                self.destroy_subscription(sub)
            self._robot = []
            self.tcp = self.gripper_width = None

    def _on_scene(self, msg):
        self.scene = json.loads(msg.data)

    def _on_success(self, msg):
        self.success = json.loads(msg.data)

    def _on_pose(self, msg):
        self.tcp = messages.pose_to_arrays(msg)

    def _on_gripper(self, msg):
        self.gripper_width = float(sum(msg.position))

    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9


class Driver:
    """Spins an executor until conditions hold (wall-clock timeouts)."""

    def __init__(self, executor, client: SimClient):
        self.executor, self.client = executor, client

    def until(self, condition, what: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > end:
                raise TimeoutError(f'timed out after {timeout} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, cli, request, what: str):
        self.until(cli.service_is_ready, f'the {what} service')
        future = cli.call_async(request)
        self.until(future.done, f'the {what} response')
        return future.result()

    def reset(self, request: dict) -> SceneState:
        cl = self.client
        rid = f'{request.get("seed", "state")}-{time.monotonic_ns()}'
        cl.pub_reset.publish(String(data=json.dumps(dict(request, id=rid))))
        self.until(lambda: cl.scene is not None and cl.scene.get('request_id') == rid, 'the reset')
        return SceneState.from_dict(cl.scene)

    def sim_sleep(self, seconds: float) -> None:
        end = self.client.now() + seconds
        self.until(lambda: self.client.now() >= end, f'{seconds} s of sim time')
