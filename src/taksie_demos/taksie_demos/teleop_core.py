"""Teleoperation: a device's twist stream, a dead-man switch and a gripper width into the arm's
command contract. ROS-free; `teleop.py` is the node.

A SpaceMouse or VR driver publishes a twist (device units: SpaceMouse axes lie in [-1, 1], a VR
controller's velocities in m/s and rad/s), a gripper command and an enable button. Motion goes out
only while enable is held and fresh and the device stream is fresh; otherwise the arm is told to
stop (one zero twist) and then nothing, so that MoveIt Servo's own timeout halts it too.
"""

import math
from dataclasses import dataclass

import numpy as np

from taksie_common import fr3


@dataclass(frozen=True)
class TeleopConfig:
    linear_scale: float = 0.1  # m/s per device unit
    angular_scale: float = 0.5  # rad/s per device unit
    speed_scale: float = 1.0  # the operator's speed knob, 0 .. 1
    max_linear_speed: float = 0.25  # m/s, never exceeded whatever the device says
    max_angular_speed: float = 1.0  # rad/s
    deadband: float = 0.02  # device units below which an axis reads as zero (SpaceMouse drift)
    input_timeout: float = 0.1  # s: a device stream older than this stops the arm
    enable_timeout: float = 0.5  # s: the enable button must be re-sent at least this often

    def __post_init__(self):
        for name, lo, hi in (('linear_scale', 0.0, 10.0), ('angular_scale', 0.0, 10.0),
                             ('speed_scale', 0.0, 1.0),
                             ('max_linear_speed', 0.0, fr3.CARTESIAN_SPEED_HARD),
                             ('max_angular_speed', 0.0, fr3.CARTESIAN_ROT_SPEED_HARD),
                             ('deadband', -1e-9, 1.0), ('input_timeout', 0.0, 10.0),
                             ('enable_timeout', 0.0, 10.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and lo < value <= hi):
                raise ValueError(f'{name} = {value!r} must lie in ({max(lo, 0.0)}, {hi}]')


class TeleopError(ValueError):
    """A device message that cannot be turned into a command."""


class Teleop:
    def __init__(self, config: TeleopConfig = TeleopConfig()):
        self.config = config
        self._twist = None  # (linear, angular) in device units
        self._twist_time = -math.inf
        self._enabled = False
        self._enable_time = -math.inf
        self._moving = False
        self.gripper_target = None

    def on_twist(self, linear, angular, frame_id: str, now: float) -> None:
        lin = np.asarray(linear, dtype=float)
        ang = np.asarray(angular, dtype=float)
        if not (np.all(np.isfinite(lin)) and np.all(np.isfinite(ang))):
            raise TeleopError(f'device twist is not finite: {lin.tolist()} {ang.tolist()}')
        if frame_id not in fr3.BASE_FRAMES + ('',):
            raise TeleopError(f'device twist frame {frame_id!r} is not the base frame')
        db = self.config.deadband
        self._twist = (np.where(np.abs(lin) < db, 0.0, lin), np.where(np.abs(ang) < db, 0.0, ang))
        self._twist_time = now

    def on_enable(self, pressed: bool, now: float) -> None:
        self._enabled = bool(pressed)
        self._enable_time = now

    def on_gripper(self, width: float) -> float | None:
        """The width to command now, or None while the dead-man is released."""
        w = float(width)
        if not math.isfinite(w):
            raise TeleopError(f'gripper command {width!r} is not a number')
        w = min(max(w, 0.0), fr3.GRIPPER_MAX_WIDTH)
        self.gripper_target = w
        return w if self._enable_held(self._enable_time) else None

    def enabled(self, now: float) -> bool:
        return self._enable_held(now)

    def _enable_held(self, now: float) -> bool:
        return self._enabled and now - self._enable_time <= self.config.enable_timeout

    def command(self, now: float) -> tuple | None:
        """(linear m/s, angular rad/s) to send now, or None to send nothing."""
        cfg = self.config
        live = (self._enable_held(now) and self._twist is not None
                and now - self._twist_time <= cfg.input_timeout)
        if not live:
            if self._moving:
                self._moving = False
                return np.zeros(3), np.zeros(3)  # one explicit stop, then silence
            return None
        lin = self._twist[0] * cfg.linear_scale * cfg.speed_scale
        ang = self._twist[1] * cfg.angular_scale * cfg.speed_scale
        v, w = np.linalg.norm(lin), np.linalg.norm(ang)
        if v > cfg.max_linear_speed:
            lin = lin * (cfg.max_linear_speed / v)
        if w > cfg.max_angular_speed:
            ang = ang * (cfg.max_angular_speed / w)
        self._moving = True
        return lin, ang
