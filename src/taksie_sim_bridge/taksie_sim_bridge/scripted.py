"""Scripted motions as waypoint lists, and a follower that streams them as pose targets.

ROS-free: a motion is planned from a scene state, and `Follower` turns the TCP pose it is given
into the next pose target and gripper width, as a person with a SpaceMouse would steer.
"""

from dataclasses import dataclass

import numpy as np

from taksie_common.scene_state import SceneState

from . import assets

TOP_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # TCP z axis pointing down, fingers closing along y
HOME_TCP = np.array([0.307, 0.0, 0.487])
OPEN, CLOSED = 0.08, 0.0


@dataclass(frozen=True)
class Waypoint:
    pos: np.ndarray
    gripper: float
    dwell: float = 0.0  # s to wait once reached (e.g. for the gripper to close)
    tolerance: float = 0.006  # m


def open_drawer(state: SceneState) -> list:
    knob = np.array(assets.handle_position('drawer', state.drawer))
    pull = np.array([-0.15, 0.0, 0.0])
    above = np.array([0.0, 0.0, 0.10])
    return [Waypoint(knob + above, OPEN),
            Waypoint(knob, OPEN, tolerance=0.004),
            Waypoint(knob, CLOSED, dwell=0.6),
            Waypoint(knob + pull, CLOSED, tolerance=0.015),
            Waypoint(knob + pull, OPEN, dwell=0.4, tolerance=0.03),
            Waypoint(knob + pull + above + np.array([0.06, 0.0, 0.0]), OPEN, tolerance=0.02),
            Waypoint(HOME_TCP, OPEN, tolerance=0.02)]


class Follower:
    """Streams waypoints as pose targets at most `step` metres ahead of the TCP."""

    def __init__(self, waypoints: list, *, step: float = 0.08, timeout: float = 8.0):
        self.waypoints = list(waypoints)
        self.step = step
        self.timeout = timeout
        self.index = 0
        self._reached_at = None
        self._started_at = None

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    def update(self, tcp: np.ndarray, now: float) -> tuple:
        """(target position, orientation, gripper width) for this control step."""
        wp = self.waypoints[min(self.index, len(self.waypoints) - 1)]
        if self.done:
            return wp.pos, TOP_DOWN, wp.gripper
        if self._started_at is None:
            self._started_at = now
        if now - self._started_at > self.timeout:
            raise TimeoutError(f'waypoint {self.index} at {wp.pos.round(3).tolist()} not reached '
                               f'in {self.timeout} s (TCP at {tcp.round(3).tolist()})')
        if np.linalg.norm(wp.pos - tcp) <= wp.tolerance:
            if self._reached_at is None:
                self._reached_at = now
            if now - self._reached_at >= wp.dwell:
                self.index += 1
                self._reached_at = self._started_at = None
        d = wp.pos - tcp
        n = float(np.linalg.norm(d))
        target = wp.pos if n <= self.step else tcp + d * (self.step / n)
        return target, TOP_DOWN, wp.gripper
