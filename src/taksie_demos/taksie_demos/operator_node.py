"""`ros2 run taksie_demos operator`: the scripted teleoperator, one demonstration per run.

    ros2 run taksie_demos operator --ros-args -p task:=open_drawer -p seed:=3 -p use_sim_time:=true

It plays the human at the teleop device: it publishes `/teleop/twist`, `/teleop/enable` and
`/teleop/gripper` (the teleop node turns them into arm commands) and drives the recorder's
services, exactly as a person with a SpaceMouse would. Against the sim it also uses the sim-only
`/sim/reset` (to set the scene up) and `/sim/task_success` (to judge the episode); a failed
episode is discarded by the recorder and logged. Needs the sim bridge, the teleop node and the
recorder running (`generate` runs all of them for you).
"""

import json
import sys
from contextlib import suppress

import numpy as np
import rclpy
from geometry_msgs.msg import TwistStamped
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Bool, Float64, String
from std_srvs.srv import SetBool, Trigger

from taksie_common import contract as c
from taksie_common import tasks
from taksie_common.contract import CONTROL_RATE
from taksie_ros import convert
from taksie_ros.qos import profile
from taksie_sim_bridge.client import Driver, SimClient

from .operator import STYLES, Operator, Style, arrange
from .skills import START_KINDS
from .teleop import TELEOP_ENABLE, TELEOP_GRIPPER, TELEOP_TWIST

SETTLE = 0.5  # s of sim time after the operator lets go, before success is read
SETTLE_START = 0.2  # s of sim time after the scene is set, before the demonstration starts
STEP_BUDGET = 400  # control steps a demonstration may take (CALVIN allows 360 per task)
PRELUDE_STEPS = 450  # control steps the set-up before a recording may take (the operator's MAX_STEPS)


class StepClock:
    """The operator's 15 Hz schedule on a fixed grid of sim time.

    The sim's clock moves in steps (1/60 s from the bridge); rescheduling from the time a step
    was noticed (``now + 1/15``) let float rounding and that quantisation stretch some intervals
    to 83-100 ms, so the teleop node found the device stream older than its timeout and sent a
    zero twist: the arm stuttered in 6-26 % of the teleop ticks of every demonstration recorded
    before this schedule (`bags/train` and `bags/eval` of 15 December 2026 included). Steps fall on ``start + k / rate``; one noticed late is not made up
    twice (the grid moves past ``now``)."""

    TOLERANCE = 1e-6  # s: a clock reading this close to a step is at it (float rounding)

    def __init__(self, start: float, rate: float = CONTROL_RATE) -> None:
        self.period = 1.0 / rate
        self.next = start

    def due(self, now: float) -> bool:
        return now >= self.next - self.TOLERANCE

    def advance(self, now: float) -> float:
        """Takes the step that is due at ``now``; returns ``now``."""
        self.next += self.period
        while self.next <= now + self.TOLERANCE:
            self.next += self.period
        return now


class DemoClient(SimClient):
    """The operator's ROS end: the sim's client side plus the teleop device and the recorder it
    drives. Passive: `run_episode` drives it."""

    def __init__(self, **kwargs):
        super().__init__('operator', **kwargs)
        self.pub_twist = self.create_publisher(TwistStamped, TELEOP_TWIST, 10)
        self.pub_enable = self.create_publisher(Bool, TELEOP_ENABLE, 10)
        self.pub_gripper = self.create_publisher(Float64, TELEOP_GRIPPER, 10)
        self.pub_instruction = self.create_publisher(String, c.INSTRUCTION.topic, profile(c.INSTRUCTION))
        self.pub_metadata = self.create_publisher(String, c.EPISODE_METADATA.topic, profile(c.EPISODE_METADATA))
        self.start_recording = self.create_client(Trigger, '/recorder/start')
        self.stop_recording = self.create_client(SetBool, '/recorder/stop')


def run_prelude(driver: Driver, operator: Operator, send) -> bool:
    """The operator's unrecorded set-up (the place tasks' grasp), one command every control step
    through ``send(command, now)``; True once its demonstration proper begins. A client that does
    not watch the robot watches it for the prelude only."""
    cl = driver.client
    watching = cl.watching_robot
    cl.watch_robot(True)
    try:
        driver.until(lambda: cl.tcp is not None and cl.gripper_width is not None, 'the robot state')
        clock = StepClock(cl.now())
        for _ in range(PRELUDE_STEPS):
            if operator.phase != 'prelude':
                return True
            driver.until(lambda: clock.due(cl.now()), 'the next control step')
            now = clock.advance(cl.now())
            send(operator.update(cl.tcp[0], cl.tcp[1], cl.gripper_width, now), now)
        return operator.phase != 'prelude'
    finally:
        cl.watch_robot(watching)


def start_scene(driver: Driver, task: str, seed: int, rng: np.random.Generator | None = None,
                setup=None, start: str = 'near'):
    """Set up the scene the demonstration of (task, seed) starts from and let it settle; the
    arranged SceneState, or None when the scene cannot be arranged for the task. ``rng`` is the
    episode's generator after the operator's style was drawn (the default redraws it); ``start``
    where the arm starts (:data:`skills.START_KINDS`, the demo's metadata says which). With
    ``setup`` (a ``send(command, now)`` as :func:`run_prelude` takes) the task's precondition is
    set up as the demonstrator did before recording: the place tasks' block is grasped."""
    cl = driver.client
    style = None
    if rng is None:
        rng = np.random.default_rng(seed)
        style = Style.sample(rng)
    driver.until(lambda: cl.scene is not None and (not cl.watching_robot or (
        cl.tcp is not None and cl.gripper_width is not None)), 'the robot and the sim')
    scene = arrange(task, driver.reset({'seed': int(seed)}), rng, start)
    if scene is None:
        return None
    driver.reset({'state': scene.to_dict()})
    driver.sim_sleep(SETTLE_START)  # blocks are set down 2 mm high; stacks need their contacts
    if setup is not None and style is not None and tasks.get(task).starts_holding:
        if not run_prelude(driver, Operator(task, scene, rng, style), setup):
            return None
    return scene


def run_episode(driver: Driver, task: str, seed: int, style_kind: str = 'human', start_kind: str = 'near') -> dict:
    """One demonstration of `task` from the scene of `seed` by an operator of `style_kind`
    (:data:`taksie_demos.operator.STYLES`), the arm starting `start_kind` (near the task or far,
    :data:`skills.START_KINDS`); returns its record."""
    cl = driver.client
    rng = np.random.default_rng(seed)
    style = Style.sample(rng, style_kind)
    start = start_scene(driver, task, seed, rng, start=start_kind)
    if start is None:
        return {'task': task, 'seed': seed, 'success': False, 'reason': 'cannot arrange the scene'}
    instruction = tasks.get(task).instruction
    metadata = {'task': task, 'seed': int(seed), 'instruction': instruction,
                'operator_speed': round(style.speed, 3), 'operator_style': style_kind, 'source': 'scripted',
                'start': start_kind}
    cl.pub_instruction.publish(String(data=instruction))
    cl.pub_metadata.publish(String(data=json.dumps(metadata)))
    operator = Operator(task, start, rng, style)
    recording = False
    t_start = None
    steps = 0
    clock = StepClock(cl.now())
    try:
        while True:
            driver.until(lambda: clock.due(cl.now()), 'the next control step')
            now = clock.advance(cl.now())
            if operator.phase == 'demo' and not recording:
                cl.success = None
                cl.pub_task.publish(String(data=task))
                driver.until(lambda: cl.success is not None and cl.success['task'] == task,
                             'the task to start')
                result = driver.call(cl.start_recording, Trigger.Request(), 'recorder start')
                if not result.success:
                    raise RuntimeError(f'recorder refused to start: {result.message}')
                recording = True
                t_start = cl.now()
            cmd = operator.update(cl.tcp[0], cl.tcp[1], cl.gripper_width, now)
            cl.pub_enable.publish(Bool(data=bool(cmd.enable)))
            cl.pub_gripper.publish(Float64(data=float(cmd.gripper)))
            if cmd.enable:
                cl.pub_twist.publish(convert.twist_stamped(cmd.linear, cmd.angular, now, 'base'))
            steps += recording
            if cmd.done or steps >= STEP_BUDGET:
                break
    except (TimeoutError, RuntimeError):
        if recording and cl.context.ok():  # a failed episode must not leave the recorder recording: every
            with suppress(TimeoutError, RuntimeError):  # later episode's start would be refused
                driver.call(cl.stop_recording, SetBool.Request(data=False), 'recorder stop')
        raise
    finally:
        cl.pub_enable.publish(Bool(data=False))  # the human lets go
    driver.sim_sleep(SETTLE)
    success = bool(recording and cl.success and cl.success['task'] == task and cl.success['success'])
    stop = driver.call(cl.stop_recording, SetBool.Request(data=success), 'recorder stop') if recording else None
    length = round((cl.now() - t_start) * CONTROL_RATE) if recording else 0
    return dict(metadata, success=success, steps=steps, length=length,
                bag=stop.message if stop is not None and success else None,
                reason=None if success else ('step budget' if steps >= STEP_BUDGET else 'detector'))


def main(args=None) -> None:
    rclpy.init(args=args)
    client = DemoClient()
    client.declare_parameter('task', 'open_drawer')
    client.declare_parameter('seed', 0)
    client.declare_parameter('style', 'human')
    client.declare_parameter('start', 'near')
    executor = SingleThreadedExecutor()
    executor.add_node(client)
    code = 1
    try:
        task, style = client.get_parameter('task').value, client.get_parameter('style').value
        tasks.get(task)
        start = client.get_parameter('start').value
        if style not in STYLES:
            raise RuntimeError(f"parameter 'style': {style!r} is not one of {STYLES}")
        if start not in START_KINDS:
            raise RuntimeError(f"parameter 'start': {start!r} is not one of {START_KINDS}")
        record = run_episode(Driver(executor, client), task, client.get_parameter('seed').value, style, start)
        print(json.dumps(record))
        code = 0 if record['success'] else 1
    except (tasks.UnknownTaskError, TimeoutError, RuntimeError) as err:
        client.get_logger().error(str(err))
    except KeyboardInterrupt:
        pass
    finally:
        client.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)
