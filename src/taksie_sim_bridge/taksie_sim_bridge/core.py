"""The FR3 stand-in's controller and safety: what the real arm, CRISP and MoveIt Servo would do.

ROS-free. `Bridge` takes commands in the contract's semantics and turns them into joint torques
or joint targets for `World` every physics tick:
- pose targets (CRISP): clipped to `pose_clip` from the current pose, the last one held, and
  tracked by Cartesian impedance (`impedance.py`: torque control, compliant in contact as CRISP
  is); `pose_control='position'` tracks them with IK and stiff joint position motors instead;
- twists (MoveIt Servo, base frame): scaled to the speed caps, halted when older than
  `twist_timeout` by stamp or by arrival; tracked by IK and joint position motors, as Servo
  feeds a joint position controller;
- gripper width (0 .. 0.08 m) and stop.
Sim only, for demonstrations that teach recovery (DART): `twist_noise` adds a smooth random
velocity (an Ornstein-Uhlenbeck process, `twist_noise_tau`) to moving twists as they are executed;
what was commanded, and so what a recording labels, stays the operator's clean twist.
The commanded TCP pose moves at most `max_linear_speed` / `max_angular_speed`; joint targets are
clamped to the FR3 ranges and limited in velocity and acceleration. A violation (joint limit,
joint velocity, self-collision, Cartesian velocity, contact force, a target jump) is a reflex:
motion stops and every command is refused until `recover()`, as on the real arm. The contact
force is judged low-pass filtered (`contact_filter`), as libfranka judges its estimate.
"""

import math
import zlib
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from taksie_common import contract, fr3, geometry, tasks
from taksie_common.scene_state import SceneState

from . import impedance
from .world import CameraSpec, World, WristCameraSpec

MAX_REACH = 1.2  # m from the base: a target farther out is absurd, not a jump
JOINT_LIMIT_MARGIN = 0.02  # rad past a range before it counts as a violation
VELOCITY_MARGIN = 1.1  # measured joint speed above this times the limit is a violation
WINDUP = 0.05  # m: the commanded pose never runs farther than this ahead of the measured one
WINDUP_ANGLE = 0.2  # rad: likewise for its orientation
POSE_CONTROLS = ('impedance', 'position')


class Mode(Enum):
    IDLE = 'idle'
    MOVE = 'move'
    REFLEX = 'reflex'


class CommandRejected(ValueError):
    """A command the bridge will not execute; the message says why."""


@dataclass(frozen=True)
class BridgeConfig:
    physics_rate: float = 240.0
    control_rate: float = 120.0  # Hz of the IK / joint-limiting loop (a divisor of physics_rate)
    max_linear_speed: float = 0.25  # m/s, the cap a learned policy runs under
    max_angular_speed: float = 1.0  # rad/s
    pose_clip: float = contract.POSE_TARGET_CLIP
    max_target_jump: float = 0.3  # m: a pose target this far from the TCP is a reflex
    twist_timeout: float = contract.TWIST_TIMEOUT
    max_contact_force: float = 60.0  # N of net external force before a cartesian_reflex
    contact_filter: float = 0.02  # s, time constant of the low-pass the contact force is judged on
    pose_control: str = 'impedance'  # or 'position': how pose targets are tracked
    twist_noise: float = 0.0  # m/s std of the velocity added to executed twists (sim-only DART)
    twist_noise_tau: float = 0.3  # s, correlation time of that noise
    gains: impedance.ImpedanceGains = field(default_factory=impedance.ImpedanceGains)
    camera: CameraSpec = field(default_factory=CameraSpec)
    wrist_camera: WristCameraSpec = field(default_factory=WristCameraSpec)
    wrist_camera_enabled: bool = True  # off: the world has no wrist camera to render

    def __post_init__(self):
        checks = (('physics_rate', 30.0, 5000.0), ('max_linear_speed', 0.0, fr3.CARTESIAN_SPEED_HARD),
                  ('max_angular_speed', 0.0, fr3.CARTESIAN_ROT_SPEED_HARD),
                  ('pose_clip', 0.0, 1.0), ('max_target_jump', 0.0, MAX_REACH),
                  ('twist_timeout', 0.0, 10.0), ('max_contact_force', 0.0, 1000.0),
                  ('contact_filter', 0.0, 1.0), ('twist_noise_tau', 0.0, 10.0))
        for name, lo, hi in checks:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo < value <= hi):
                raise ValueError(f'{name} = {value!r} must lie in ({lo}, {hi}]')
        if not (isinstance(self.twist_noise, (int, float)) and 0.0 <= self.twist_noise <= 0.1):
            raise ValueError(f'twist_noise = {self.twist_noise!r} must lie in [0, 0.1] m/s')
        if self.pose_control not in POSE_CONTROLS:
            raise ValueError(f'pose_control = {self.pose_control!r} must be one of {list(POSE_CONTROLS)}')
        ratio = self.physics_rate / self.control_rate if self.control_rate > 0 else 0.0
        if not (ratio >= 1 and abs(ratio - round(ratio)) < 1e-6):
            raise ValueError(f'control_rate = {self.control_rate!r} must divide physics_rate '
                             f'({self.physics_rate}) a whole number of times')
        if self.max_target_jump <= self.pose_clip:
            raise ValueError(f'max_target_jump ({self.max_target_jump}) must exceed '
                             f'pose_clip ({self.pose_clip})')
        if not isinstance(self.wrist_camera_enabled, bool):
            raise ValueError(f'wrist_camera_enabled = {self.wrist_camera_enabled!r} must be a bool')
        for camera in ('camera', 'wrist_camera'):
            spec = getattr(self, camera)
            for name in ('width', 'height'):
                value = getattr(spec, name)
                if not (isinstance(value, int) and 16 <= value <= 2048):
                    raise ValueError(f'{camera} {name} = {value!r} must be an integer in [16, 2048]')
            if not (isinstance(spec.fov_deg, (int, float)) and 1.0 <= spec.fov_deg <= 170.0):
                raise ValueError(f'{camera} fov_deg = {spec.fov_deg!r} must lie in [1, 170] deg')


def _vector(values, n: int, what: str) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise CommandRejected(f'{what} must be {n} finite numbers, got {np.asarray(values).tolist()}')
    return v


def _check_frame(frame_id: str) -> None:
    if frame_id not in fr3.BASE_FRAMES:
        raise CommandRejected(f'frame_id {frame_id!r} is not the base frame '
                              f'(expected one of {list(fr3.BASE_FRAMES)})')


class Bridge:
    def __init__(self, config: BridgeConfig = BridgeConfig(), *, seed: int = 0, gui: bool = False):
        self.config = config
        self.world = World(physics_rate=config.physics_rate, camera=config.camera,
                           wrist_camera=config.wrist_camera if config.wrist_camera_enabled else None,
                           gui=gui)
        self.errors: list = []  # reflex reasons since the last recovery
        self._divider = round(config.physics_rate / config.control_rate)
        self.reset(seed=seed)

    @property
    def time(self) -> float:
        return self.world.time

    @property
    def dt(self) -> float:
        return self.world.dt

    # --- scene ---------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, state: SceneState | None = None) -> SceneState:
        """A new episode: a random scene from `seed`, or exactly `state`. Clears any reflex."""
        if state is not None:
            self.world.set_state(state)
        else:
            self.world.randomize(0 if seed is None else seed)
        self.mode = Mode.IDLE
        self.errors = []
        self._ticks = 0  # an episode's control steps fall on the same physics ticks, whatever ran before
        self.contact_force = 0.0  # N, low-pass filtered
        self._posture = self.world.arm_q()  # the impedance controller's nullspace posture
        self._hold_here()
        self._gripper_target = self.world.gripper_width()
        self.world.command_gripper(self._gripper_target)
        self._task = None
        self._task_start = None
        # The executed-twist noise of an episode follows from its scene, whichever worker runs it.
        key = zlib.crc32(state.to_json().encode()) if state is not None else (seed or 0)
        self._noise, self._noise_rng = np.zeros(3), np.random.default_rng([key, 7])
        return self.world.state()

    def _hold_here(self) -> None:
        self._cmd_pos, self._cmd_quat = self.world.tcp_pose()
        self._q_cmd = self.world.arm_q()
        self._dq_cmd = np.zeros(7)
        self._target = None  # (pos, quat) of the held pose target
        self._twist = None  # (linear, angular) of the latest twist
        self._twist_time = -math.inf
        self.commanded_twist = (np.zeros(3), np.zeros(3))
        self.world.command_arm(self._q_cmd)

    def scene_state(self) -> SceneState:
        return self.world.state()

    def set_task(self, name: str) -> None:
        """Starts judging `name` from the scene as it is now (raises UnknownTaskError)."""
        self._task = tasks.get(name)
        self._task_start = self.world.state()

    def task_success(self) -> tuple:
        """(task name, success) of the task set by set_task, or (None, False)."""
        if self._task is None:
            return None, False
        return self._task.name, bool(self._task.success(self._task_start, self.world.state()))

    # --- commands ------------------------------------------------------------------------------

    def _refuse_in_reflex(self) -> None:
        if self.mode is Mode.REFLEX:
            raise CommandRejected(f'in reflex ({", ".join(self.errors)}): call error recovery first')

    def command_pose(self, position, orientation, frame_id: str) -> None:
        """A CRISP pose target for fr3_hand_tcp in the base frame; quaternion x, y, z, w."""
        pos = _vector(position, 3, 'target position')
        quat = _vector(orientation, 4, 'target orientation')
        _check_frame(frame_id)
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > 0.1:
            raise CommandRejected(f'target orientation has norm {norm:.3f}, not a unit quaternion')
        if np.linalg.norm(pos) > MAX_REACH:
            raise CommandRejected(f'target position {pos.round(3).tolist()} is {np.linalg.norm(pos):.2f} m '
                                  f'from the base, beyond any reach ({MAX_REACH} m)')
        self._refuse_in_reflex()
        jump = float(np.linalg.norm(pos - self.world.tcp_pose()[0]))
        if jump > self.config.max_target_jump:
            self._reflex('cartesian_motion_generator_velocity_discontinuity',
                         f'pose target {jump:.2f} m from the TCP (max_target_jump '
                         f'{self.config.max_target_jump} m)')
            return
        self._target = (pos, quat / norm)
        self._twist = None

    def command_twist(self, linear, angular, frame_id: str, stamp: float | None) -> None:
        """A MoveIt Servo twist (m/s, rad/s, base frame). `stamp` None or 0 means "now"."""
        lin = _vector(linear, 3, 'twist linear')
        ang = _vector(angular, 3, 'twist angular')
        _check_frame(frame_id)
        v, w = float(np.linalg.norm(lin)), float(np.linalg.norm(ang))
        if v > fr3.CARTESIAN_SPEED_HARD or w > fr3.CARTESIAN_ROT_SPEED_HARD:
            raise CommandRejected(f'twist of {v:.2f} m/s, {w:.2f} rad/s exceeds the FR3 hard limits '
                                  f'({fr3.CARTESIAN_SPEED_HARD} m/s, {fr3.CARTESIAN_ROT_SPEED_HARD} rad/s)')
        self._refuse_in_reflex()
        if self.impedance_active:  # joint targets take over from torques where the arm is now
            q, dq, _ = self.world.arm_state()
            self._q_cmd, self._dq_cmd = q, np.clip(dq, -fr3.JOINT_VELOCITY, fr3.JOINT_VELOCITY)
        if v > self.config.max_linear_speed:
            lin = lin * (self.config.max_linear_speed / v)
        if w > self.config.max_angular_speed:
            ang = ang * (self.config.max_angular_speed / w)
        self._twist = (lin, ang)
        # Age by stamp and by arrival: a stream stamped by a clock other than ours still halts.
        self._twist_time = self.time if not stamp else min(float(stamp), self.time)
        self._target = None

    def command_gripper(self, width: float) -> None:
        w = float(width)
        if not math.isfinite(w) or not (0.0 <= w <= fr3.GRIPPER_MAX_WIDTH):
            raise CommandRejected(f'gripper width {width!r} m is outside [0, {fr3.GRIPPER_MAX_WIDTH}]')
        self._gripper_target = w
        self.world.command_gripper(w)

    def stop_gripper(self) -> None:
        self._gripper_target = self.world.gripper_width()
        self.world.command_gripper(self._gripper_target)

    def recover(self) -> str:
        """Clears a reflex; the arm holds where it is and every old command is dropped."""
        if self.mode is not Mode.REFLEX:
            return 'no reflex to recover from'
        cleared = ', '.join(self.errors)
        self.errors = []
        self.mode = Mode.IDLE
        self._hold_here()
        return f'recovered from {cleared}'

    @property
    def impedance_active(self) -> bool:
        """Whether a pose target is being tracked by Cartesian impedance (torque control)."""
        return self.config.pose_control == 'impedance' and self._target is not None

    @property
    def twist_active(self) -> bool:
        return self._twist is not None and self.time - self._twist_time <= self.config.twist_timeout

    # --- the control tick ----------------------------------------------------------------------

    def step(self) -> None:
        """One physics tick; command generation, joint limiting and safety checks at control_rate."""
        control = self._ticks % self._divider == 0
        if self.mode is not Mode.REFLEX:
            if control:
                self._generate(self._divider * self.dt)
            if self.impedance_active:
                self.world.command_arm_torque(self._impedance_torque())
            else:
                # Joint targets advance every physics tick at the velocity the control step chose.
                self._q_cmd = np.clip(self._q_cmd + self._dq_cmd * self.dt, fr3.JOINT_LOWER,
                                      fr3.JOINT_UPPER)
                self.world.command_arm(self._q_cmd, self._dq_cmd)
        self._ticks += 1
        self.world.step()
        alpha = self.dt / (self.config.contact_filter + self.dt)
        self.contact_force += alpha * (self.world.external_force() - self.contact_force)
        if control and self.mode is not Mode.REFLEX:
            self._check_safety()

    def _twist_noise(self, dt: float) -> np.ndarray:
        """The next value of the executed-twist noise (m/s): stationary std `twist_noise`."""
        tau, sigma = self.config.twist_noise_tau, self.config.twist_noise
        a = math.exp(-dt / tau)
        self._noise = a * self._noise + sigma * math.sqrt(1 - a * a) * self._noise_rng.standard_normal(3)
        return self._noise

    def _generate(self, dt: float) -> None:
        cfg, w = self.config, self.world
        pos, quat = w.tcp_pose()
        prev_pos, prev_quat = self._cmd_pos, self._cmd_quat
        if self.twist_active:
            lin, ang = self._twist
            if cfg.twist_noise > 0 and np.linalg.norm(lin) > 1e-4:
                lin = lin + self._twist_noise(dt)
            self._cmd_pos = self._cmd_pos + lin * dt
            self._cmd_quat = geometry.normalize(geometry.mul(geometry.from_rotvec(ang * dt),
                                                             self._cmd_quat))
        elif self._target is not None:
            goal_pos = pos + _clip_norm(self._target[0] - pos, cfg.pose_clip)
            self._cmd_pos, self._cmd_quat = geometry.step_towards(
                self._cmd_pos, self._cmd_quat, goal_pos, self._target[1],
                cfg.max_linear_speed * dt, cfg.max_angular_speed * dt)
        self._twist = self._twist if self.twist_active else None
        self._cmd_pos = pos + _clip_norm(self._cmd_pos - pos, WINDUP)
        lead = geometry.rotation_between(quat, self._cmd_quat)
        if np.linalg.norm(lead) > WINDUP_ANGLE:
            self._cmd_quat = geometry.normalize(geometry.mul(
                geometry.from_rotvec(_clip_norm(lead, WINDUP_ANGLE)), quat))
        self.commanded_twist = ((self._cmd_pos - prev_pos) / dt,
                                geometry.rotation_between(prev_quat, self._cmd_quat) / dt)
        moving = (np.linalg.norm(self.commanded_twist[0]) > 1e-4
                  or np.linalg.norm(self.commanded_twist[1]) > 1e-3)
        if self.impedance_active:
            settling = np.linalg.norm(w.tcp_velocity()[0]) > 1e-3
            self.mode = Mode.MOVE if moving or settling else Mode.IDLE
            return
        self.mode = Mode.MOVE if moving or np.any(np.abs(self._dq_cmd) > 1e-3) else Mode.IDLE

        q_des = np.clip(w.ik(self._cmd_pos, self._cmd_quat, self._q_cmd), fr3.JOINT_LOWER,
                        fr3.JOINT_UPPER)
        err = q_des - self._q_cmd
        # Fastest approach that can still stop at the target, then velocity and acceleration limits.
        v_stop = np.sqrt(2 * fr3.JOINT_ACCELERATION * np.abs(err))
        v = np.sign(err) * np.minimum(np.abs(err) / dt, v_stop)
        a_step = fr3.JOINT_ACCELERATION * dt
        v = np.clip(v, self._dq_cmd - a_step, self._dq_cmd + a_step)
        self._dq_cmd = np.clip(v, -fr3.JOINT_VELOCITY, fr3.JOINT_VELOCITY)

    def _check_safety(self) -> None:
        w = self.world
        q, dq, _ = w.arm_state()
        beyond = (q < fr3.JOINT_LOWER - JOINT_LIMIT_MARGIN) | (q > fr3.JOINT_UPPER + JOINT_LIMIT_MARGIN)
        if beyond.any():
            names = [fr3.ARM_JOINTS[i] for i in np.flatnonzero(beyond)]
            self._reflex('joint_position_limits_violation', f'{names} outside the FR3 ranges')
            return
        fast = np.abs(dq) > VELOCITY_MARGIN * fr3.JOINT_VELOCITY
        if fast.any():
            names = [fr3.ARM_JOINTS[i] for i in np.flatnonzero(fast)]
            self._reflex('joint_velocity_violation', f'{names} faster than the FR3 limits')
            return
        lin, ang = w.tcp_velocity()
        if np.linalg.norm(lin) > fr3.CARTESIAN_SPEED_HARD or np.linalg.norm(ang) > fr3.CARTESIAN_ROT_SPEED_HARD:
            self._reflex('cartesian_velocity_violation', 'TCP beyond the Cartesian hard limits')
            return
        force = self.contact_force
        if force > self.config.max_contact_force:
            self._reflex('cartesian_reflex', f'external force {force:.0f} N exceeds '
                         f'{self.config.max_contact_force:.0f} N')
            return
        touching = w.self_collisions()
        if touching:
            self._reflex('self_collision_avoidance_violation', f'links in contact: {touching}')

    def _impedance_torque(self) -> np.ndarray:
        w = self.world
        q, dq, _ = w.arm_state()
        pos, quat = w.tcp_pose()
        jacobian, mass, bias = w.arm_dynamics(q, dq)
        error = np.concatenate([self._cmd_pos - pos, geometry.rotation_between(quat, self._cmd_quat)])
        return impedance.torque(self.config.gains, jacobian=jacobian, mass=mass, bias=bias, q=q,
                                dq=dq, error=error, twist_desired=np.concatenate(self.commanded_twist),
                                posture=self._posture)

    def _reflex(self, error: str, detail: str) -> None:
        self.mode = Mode.REFLEX
        self.errors.append(error)
        self.reflex_detail = detail
        self._q_cmd = self.world.arm_q()
        self._dq_cmd = np.zeros(7)
        self._target, self._twist = None, None
        self.commanded_twist = (np.zeros(3), np.zeros(3))
        self.world.command_arm(self._q_cmd)

    # --- state out -----------------------------------------------------------------------------

    def tcp_pose(self) -> tuple:
        return self.world.tcp_pose()

    def close(self) -> None:
        self.world.close()


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v if n <= limit else v * (limit / n)
