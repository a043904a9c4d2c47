"""`ros2 run taksie_sim_bridge node`: the FR3 stand-in on the ROS graph.

Thin glue around `core.Bridge`: parameters, the contract's publishers and subscribers, the sim
clock. Every decision (limits, reflexes, stale commands, success) lives in the core. Besides the
static camera it publishes the wrist camera (a D405 on the hand, `wrist_camera` parameters).
"""

import json
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from taksie_common import contract as c
from taksie_common import fr3, messages
from taksie_common.scene_state import SceneState, SceneStateError
from taksie_common.tasks import UnknownTaskError
from taksie_ros import convert
from taksie_ros.qos import profile
from taksie_ros.runtime import declare_parameters, float_param, int_param, spin, text_param

from .core import POSE_CONTROLS, Bridge, BridgeConfig, CommandRejected, Mode
from .impedance import ImpedanceGains
from .world import CameraSpec, WristCameraSpec

DIAGNOSTIC_NAME = 'franka_sim: robot state'
WAKE_PERIOD = 1 / 60  # s of sim time between executor wake-ups (commands are read at 60 Hz)
MAX_CATCH_UP = 2  # wake-ups' worth of physics one wake-up may step when the sim runs late


def steps_due(late_s: float, dt: float, batch: int) -> tuple[int, float]:
    """(physics steps to run now, seconds of lag to forget) for a sim ``late_s`` sim seconds
    behind its real-time schedule.

    A machine that cannot keep real time slows the sim down rather than stepping it in long
    leaps: a leap of 0.1 s ages every command by 0.1 s before the nodes see the clock move, and a
    twist or pose stamped with the clock they saw is stale on arrival (Servo's timeout is 0.1 s).
    """
    n = max(0, int(late_s / dt + 1e-9))
    cap = MAX_CATCH_UP * batch
    return (cap, (n - cap) * dt) if n > cap else (n, 0.0)
WRIST = WristCameraSpec()  # the wrist camera's defaults


def _float(lo: float, hi: float, text: str) -> ParameterDescriptor:
    return float_param(lo, hi, text)


def _int(lo: int, hi: int, text: str) -> ParameterDescriptor:
    return int_param(lo, hi, text, read_only=True)


PARAMETERS = {
    'seed': (0, _int(0, 2**31 - 1, 'seed of the initial random scene')),
    'gui': (False, ParameterDescriptor(description='open the PyBullet GUI', read_only=True)),
    'real_time_factor': (1.0, _float(0.0, 100.0, 'sim seconds per wall second; 0 = as fast as possible')),
    'physics_rate': (240.0, _float(30.0, 5000.0, 'physics steps per sim second (Hz)')),
    'control_rate': (120.0, _float(15.0, 5000.0, 'IK and joint limiting rate (Hz), divides physics_rate')),
    'joint_states_rate': (30.0, _float(1.0, 1000.0, '/joint_states rate (Hz)')),
    'gripper_states_rate': (15.0, _float(1.0, 1000.0, '/franka_gripper/joint_states rate (Hz)')),
    'franka_states_rate': (120.0, _float(1.0, 5000.0,
                                         '/franka/joint_states and broadcaster pose/twist rate (Hz), '
                                         'capped at physics_rate; the real robot runs 1 kHz')),
    'scene_state_rate': (15.0, _float(1.0, 1000.0, '/sim/scene_state and /sim/task_success rate (Hz)')),
    'diagnostics_rate': (1.0, _float(0.1, 100.0, '/diagnostics rate (Hz); mode changes go out at once')),
    'camera_rate': (30.0, _float(1.0, 240.0, 'camera frames per sim second (Hz)')),
    'camera_width': (200, _int(16, 2048, 'camera image width (px)')),
    'camera_height': (200, _int(16, 2048, 'camera image height (px)')),
    'camera_fov_deg': (52.0, _float(10.0, 120.0, 'vertical field of view (deg)')),
    'image_topic': (c.CAMERA_IMAGE.topic, ParameterDescriptor(description='camera image topic', read_only=True)),
    'camera_info_topic': (c.CAMERA_INFO.topic, ParameterDescriptor(description='camera info topic', read_only=True)),
    'camera_frame_id': ('camera_color_optical_frame', ParameterDescriptor(description='camera frame', read_only=True)),
    'wrist_camera': (True, ParameterDescriptor(description='render and publish the wrist camera (a D405 on the hand)',
                                               read_only=True)),
    'wrist_camera_rate': (c.WRIST_IMAGE.rate_hz, _float(1.0, 240.0, 'wrist camera frames per sim second (Hz)')),
    'wrist_camera_width': (WRIST.width, _int(16, 2048, 'wrist camera image width (px)')),
    'wrist_camera_height': (WRIST.height, _int(16, 2048, 'wrist camera image height (px)')),
    'wrist_camera_fov_deg': (WRIST.fov_deg, _float(10.0, 120.0, 'wrist camera vertical field of view (deg)')),
    'wrist_image_topic': (c.WRIST_IMAGE.topic, ParameterDescriptor(description='wrist camera image topic',
                                                                   read_only=True)),
    'wrist_camera_info_topic': (c.WRIST_INFO.topic, ParameterDescriptor(description='wrist camera info topic',
                                                                        read_only=True)),
    'wrist_camera_frame_id': ('wrist_camera_color_optical_frame',
                              ParameterDescriptor(description='wrist camera frame', read_only=True)),
    'max_linear_speed': (0.25, _float(0.01, fr3.CARTESIAN_SPEED_HARD, 'TCP speed cap (m/s)')),
    'max_angular_speed': (1.0, _float(0.01, fr3.CARTESIAN_ROT_SPEED_HARD, 'TCP rotation speed cap (rad/s)')),
    'max_target_jump': (0.3, _float(0.05, 1.2, 'a pose target farther than this from the TCP is a reflex (m)')),
    'max_contact_force': (60.0, _float(1.0, 1000.0, 'net external force that triggers a cartesian_reflex (N)')),
    'contact_filter': (0.02, _float(0.001, 1.0, 'time constant of the low-pass the contact force is judged on (s)')),
    'pose_control': ('impedance', text_param("how /target_pose is tracked: 'impedance' (CRISP, torques) "
                                             "or 'position' (IK, stiff joint motors)",
                                             additional_constraints=' or '.join(POSE_CONTROLS))),
    'stiffness': (600.0, _float(1.0, 5000.0, 'Cartesian impedance: translational stiffness (N/m)')),
    'rot_stiffness': (50.0, _float(1.0, 500.0, 'Cartesian impedance: rotational stiffness (Nm/rad)')),
    'twist_timeout': (c.TWIST_TIMEOUT, _float(0.01, 10.0, 'a twist older than this halts the arm (s)')),
    'twist_noise': (0.0, _float(0.0, 0.1, 'sim only (DART): std of a smooth velocity added to executed twists (m/s)')),
    'twist_noise_tau': (0.3, _float(0.01, 10.0, 'sim only: correlation time of that velocity (s)')),
}


class SimBridgeNode(Node):
    def __init__(self, **kwargs):
        super().__init__('sim_bridge', **kwargs)
        p = declare_parameters(self, PARAMETERS)
        self.params = p
        camera = CameraSpec(width=p['camera_width'], height=p['camera_height'],
                            fov_deg=p['camera_fov_deg'])
        wrist = WristCameraSpec(width=p['wrist_camera_width'], height=p['wrist_camera_height'],
                                fov_deg=p['wrist_camera_fov_deg'])
        self.bridge = Bridge(BridgeConfig(physics_rate=p['physics_rate'],
                                          control_rate=p['control_rate'],
                                          max_linear_speed=p['max_linear_speed'],
                                          max_angular_speed=p['max_angular_speed'],
                                          max_target_jump=p['max_target_jump'],
                                          twist_timeout=p['twist_timeout'],
                                          max_contact_force=p['max_contact_force'],
                                          contact_filter=p['contact_filter'],
                                          pose_control=p['pose_control'],
                                          twist_noise=p['twist_noise'], twist_noise_tau=p['twist_noise_tau'],
                                          gains=ImpedanceGains(stiffness=p['stiffness'],
                                                               rot_stiffness=p['rot_stiffness']),
                                          camera=camera, wrist_camera=wrist,
                                          wrist_camera_enabled=p['wrist_camera']),
                             seed=p['seed'], gui=p['gui'])
        self.episode = 0
        self.request_id = None
        self._tick = 0
        self._every = {key: max(1, round(p['physics_rate'] / p[f'{key}_rate']))
                       for key in ('joint_states', 'gripper_states', 'franka_states', 'scene_state',
                                   'diagnostics', 'camera', 'wrist_camera')}
        self._last_mode = None
        self._rejections = {}  # command kind -> (wall time last logged, repeats since)

        pub = self.create_publisher
        self.pub_franka_js = pub(JointState, c.FRANKA_JOINT_STATES.topic, profile(c.FRANKA_JOINT_STATES))
        self.pub_js = pub(JointState, c.JOINT_STATES.topic, profile(c.JOINT_STATES))
        self.pub_pose = pub(PoseStamped, c.CURRENT_POSE.topic, profile(c.CURRENT_POSE))
        self.pub_twist = pub(TwistStamped, c.DESIRED_EE_TWIST.topic, profile(c.DESIRED_EE_TWIST))
        self.pub_gripper = pub(JointState, c.GRIPPER_JOINT_STATES.topic, profile(c.GRIPPER_JOINT_STATES))
        self.pub_image = pub(Image, p['image_topic'], profile(c.CAMERA_IMAGE))
        self.pub_info = pub(CameraInfo, p['camera_info_topic'], profile(c.CAMERA_INFO))
        if p['wrist_camera']:
            self.pub_wrist_image = pub(Image, p['wrist_image_topic'], profile(c.WRIST_IMAGE))
            self.pub_wrist_info = pub(CameraInfo, p['wrist_camera_info_topic'], profile(c.WRIST_INFO))
        self.pub_diag = pub(DiagnosticArray, c.DIAGNOSTICS.topic, profile(c.DIAGNOSTICS))
        self.pub_scene = pub(String, c.SIM_SCENE_STATE.topic, profile(c.SIM_SCENE_STATE))
        self.pub_success = pub(String, c.SIM_TASK_SUCCESS.topic, profile(c.SIM_TASK_SUCCESS))
        self.pub_clock = pub(ClockMsg, c.CLOCK.topic, profile(c.CLOCK))

        sub = self.create_subscription
        sub(PoseStamped, c.TARGET_POSE.topic, self._on_pose, profile(c.TARGET_POSE))
        sub(TwistStamped, c.SERVO_TWIST.topic, self._on_twist, profile(c.SERVO_TWIST))
        sub(Float64, c.GRIPPER_WIDTH.topic, self._on_gripper, profile(c.GRIPPER_WIDTH))
        sub(String, c.SIM_RESET.topic, self._on_reset, profile(c.SIM_RESET))
        sub(String, c.SIM_TASK.topic, self._on_task, profile(c.SIM_TASK))
        self.create_service(Trigger, c.GRIPPER_STOP[0], self._on_gripper_stop)
        self.create_service(Trigger, c.ERROR_RECOVERY[0], self._on_recover)

        # The executor wakes every WAKE_PERIOD sim seconds and steps the physics that is due: waking
        # it for every physics step would spend more time in rclpy's wait set than in the sim.
        self._rtf = p['real_time_factor']
        self._batch = max(1, round(WAKE_PERIOD / self.bridge.dt))
        self._wall_start = time.monotonic()
        self._sim_start = self.bridge.time
        period = 0.0 if self._rtf == 0 else self._batch * self.bridge.dt / self._rtf
        self.timer = self.create_timer(period, self._on_timer,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._publish_scene()
        wrist_text = (f'{wrist.width}x{wrist.height} wrist camera at {p["wrist_camera_rate"]} Hz'
                      if p['wrist_camera'] else 'no wrist camera')
        self.get_logger().info(
            f'FR3 sim bridge up: seed {p["seed"]}, {p["camera_width"]}x{p["camera_height"]} camera '
            f'at {p["camera_rate"]} Hz, {wrist_text}, real_time_factor {self._rtf or "max"}')

    # --- the sim loop --------------------------------------------------------------------------

    def _on_timer(self) -> None:
        n = self._batch
        if self._rtf > 0:  # real time (or a multiple): step what is due
            late = (time.monotonic() - self._wall_start) * self._rtf - (self.bridge.time - self._sim_start)
            n, forget = steps_due(late, self.bridge.dt, self._batch)
            self._wall_start += forget / self._rtf
        for _ in range(n):
            self._tick_once()
        if n:
            self.pub_clock.publish(ClockMsg(clock=convert.to_time(self.bridge.time)))

    def _tick_once(self) -> None:
        b = self.bridge
        b.step()
        self._tick += 1
        now = b.time
        e = self._every
        if self._tick % e['franka_states'] == 0:
            self._publish_franka_states(now)
        if self._tick % e['joint_states'] == 0:
            self._publish_joint_states(now)
        if self._tick % e['gripper_states'] == 0:
            w = b.world.gripper_width()
            self.pub_gripper.publish(convert.joint_state(
                fr3.FINGER_JOINTS, [w / 2] * 2, b.world.finger_dq(), [0.0, 0.0], now))
        if self._tick % e['camera'] == 0:
            self._publish_camera(now)
        if self.params['wrist_camera'] and self._tick % e['wrist_camera'] == 0:
            self._publish_wrist_camera(now)
        if self._tick % e['scene_state'] == 0:
            self._publish_scene()
        if self._tick % e['diagnostics'] == 0 or b.mode is not self._last_mode:
            self._publish_diagnostics(now)

    def _publish_franka_states(self, now: float) -> None:
        w = self.bridge.world
        self.pub_franka_js.publish(convert.joint_state(fr3.ARM_JOINTS, *w.arm_state(), now))
        pos, quat = w.tcp_pose()
        self.pub_pose.publish(convert.pose_stamped(pos, quat, now, 'base'))
        lin, ang = self.bridge.commanded_twist
        self.pub_twist.publish(convert.twist_stamped(lin, ang, now, 'base'))

    def _publish_joint_states(self, now: float) -> None:
        w = self.bridge.world
        q, dq, effort = w.arm_state()
        self.pub_js.publish(convert.joint_state(
            fr3.ARM_JOINTS + fr3.FINGER_JOINTS, list(q) + list(w.finger_q()),
            list(dq) + list(w.finger_dq()), list(effort) + [0.0, 0.0], now))

    def _publish_camera(self, now: float) -> None:
        w = self.bridge.world
        frame = self.params['camera_frame_id']
        self.pub_image.publish(convert.rgb_to_image(w.render(), now, frame))
        cam = w.camera
        self.pub_info.publish(convert.camera_info(cam.intrinsics, cam.width, cam.height, now, frame))

    def _publish_wrist_camera(self, now: float) -> None:
        w = self.bridge.world
        frame = self.params['wrist_camera_frame_id']
        self.pub_wrist_image.publish(convert.rgb_to_image(w.render_wrist(), now, frame))
        cam = w.wrist_camera
        self.pub_wrist_info.publish(convert.camera_info(cam.intrinsics, cam.width, cam.height, now, frame))

    def _publish_scene(self) -> None:
        d = self.bridge.scene_state().to_dict()
        d['episode'] = self.episode
        d['request_id'] = self.request_id
        self.pub_scene.publish(String(data=json.dumps(d)))
        task, success = self.bridge.task_success()
        if task is not None:
            self.pub_success.publish(String(data=json.dumps(
                {'task': task, 'success': success, 'episode': self.episode, 'stamp': self.bridge.time})))

    def _publish_diagnostics(self, now: float) -> None:
        b = self.bridge
        if b.mode is Mode.REFLEX and self._last_mode is not Mode.REFLEX:
            self.get_logger().error(f'reflex {b.errors[-1]}: {b.reflex_detail}')
        self._last_mode = b.mode
        status = DiagnosticStatus(name=DIAGNOSTIC_NAME, hardware_id='fr3_sim')
        if b.mode is Mode.REFLEX:
            status.level = DiagnosticStatus.ERROR
            status.message = f'reflex: {", ".join(b.errors)}'
        else:
            status.level = DiagnosticStatus.OK
            status.message = b.mode.value
        status.values = [KeyValue(key='robot_mode', value=b.mode.value),
                         KeyValue(key='current_errors', value=','.join(b.errors)),
                         KeyValue(key='gripper_width', value=f'{b.world.gripper_width():.4f}'),
                         KeyValue(key='sim_time', value=f'{now:.4f}')]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = convert.to_time(now)
        self.pub_diag.publish(msg)

    # --- commands ------------------------------------------------------------------------------

    def _reject(self, what: str, err: Exception) -> None:
        """Logs a refused command; a stream of them is logged once a second per command kind."""
        now = time.monotonic()
        last, suppressed = self._rejections.get(what, (-math.inf, 0))
        if now - last < 1.0:
            self._rejections[what] = (last, suppressed + 1)
            return
        more = f' ({suppressed} more suppressed)' if suppressed else ''
        self.get_logger().error(f'{what} rejected: {err}{more}')
        self._rejections[what] = (now, 0)

    def _on_pose(self, msg: PoseStamped) -> None:
        pos, quat = messages.pose_to_arrays(msg)
        try:
            self.bridge.command_pose(pos, quat, msg.header.frame_id)
        except CommandRejected as err:
            self._reject('pose target', err)
        if self.bridge.mode is not self._last_mode:
            self._publish_diagnostics(self.bridge.time)

    def _on_twist(self, msg: TwistStamped) -> None:
        lin, ang = messages.twist_to_arrays(msg)
        try:
            self.bridge.command_twist(lin, ang, msg.header.frame_id, messages.from_time(msg.header.stamp))
        except CommandRejected as err:
            self._reject('twist', err)

    def _on_gripper(self, msg: Float64) -> None:
        try:
            self.bridge.command_gripper(msg.data)
        except CommandRejected as err:
            self._reject('gripper width', err)

    def _on_gripper_stop(self, _request, response):
        self.bridge.stop_gripper()
        response.success, response.message = True, 'gripper stopped'
        return response

    def _on_recover(self, _request, response):
        was_reflex = self.bridge.mode is Mode.REFLEX
        response.message = self.bridge.recover()
        response.success = was_reflex
        self.get_logger().info(response.message)
        return response

    def _on_reset(self, msg: String) -> None:
        try:
            request = json.loads(msg.data) if msg.data.strip() else {}
            if not isinstance(request, dict):
                raise SceneStateError('a reset request is a JSON object: {"seed": N} or {"state": {...}}')
            if 'state' in request:
                self.bridge.reset(state=SceneState.from_dict(request['state']))
            else:
                seed = request.get('seed', self.params['seed'])
                if not isinstance(seed, int) or seed < 0:
                    raise SceneStateError(f'seed must be a non-negative integer, got {seed!r}')
                self.bridge.reset(seed=seed)
        except (json.JSONDecodeError, SceneStateError) as err:
            self.get_logger().error(f'reset request rejected: {err}')
            return
        self.episode += 1
        self.request_id = request.get('id')
        self._publish_scene()
        self._publish_diagnostics(self.bridge.time)

    def _on_task(self, msg: String) -> None:
        try:
            self.bridge.set_task(msg.data.strip())
        except UnknownTaskError as err:
            self.get_logger().error(str(err))
            return
        self._publish_scene()

    def destroy_node(self) -> None:
        self.bridge.close()
        super().destroy_node()


def main(args=None) -> None:
    spin(SimBridgeNode, args)
