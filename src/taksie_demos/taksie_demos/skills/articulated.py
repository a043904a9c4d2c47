"""Planners for the articulated parts: press the button, push the switch knob along y, grasp and
pull the drawer knob, push the drawer closed, move the sliding door by its handle.
"""

import math

import numpy as np

from taksie_common.scene_state import SceneState
from taksie_common.tasks import DRAWER_MOVE
from taksie_sim_bridge import assets

from .desk import CLOSED, HAND_BOTTOM, OPEN, PROBE_ACROSS, PROBE_ALONG, TIP, uniform, vec, Waypoint
from .moves import hover, push_line


def press_button(rng, state: SceneState) -> list:
    """Press the button down with the closed gripper and let it come back up."""
    top = vec(*assets.handle_position('button', 0.0))
    yaw = uniform(rng, -0.5, 0.5)
    p = top + vec(uniform(rng, -0.006, 0.006), uniform(rng, -0.006, 0.006), TIP - uniform(rng, 0.016, 0.021))
    up = p + vec(uniform(rng, -0.01, 0.01), uniform(rng, -0.01, 0.01), uniform(rng, 0.04, 0.08))
    return [hover(rng, p, yaw, CLOSED, (0.03, 0.08), spread=0.02, wait_gripper=True),
            Waypoint(p, yaw, CLOSED, tol=0.003, yaw_tol=0.15, cap=0.05, dwell=uniform(rng, 0.0, 0.2),
                     label='press'),
            Waypoint(up, yaw, CLOSED, tol=0.015, yaw_tol=0.2, label='release')]


def push_switch(rng, state: SceneState, sign: int) -> list:
    """Push the switch knob along `sign` * y to the other side of SWITCH_ON."""
    v0 = state.switch
    v1 = uniform(rng, 0.058, 0.072) if sign > 0 else uniform(rng, 0.008, 0.022)
    yaw = (math.pi / 2 if rng.random() < 0.6 else 0.0) + uniform(rng, -0.15, 0.15)
    reach = abs(math.cos(yaw)) * PROBE_ALONG + abs(math.sin(yaw)) * PROBE_ACROSS  # probe half-y
    knob = vec(*assets.handle_position('switch', v0))
    z = knob[2] + TIP - 0.005 + uniform(rng, -0.004, 0.006)
    x = knob[0] + uniform(rng, -0.005, 0.005)
    start = vec(x, knob[1] - sign * (0.015 + reach + uniform(rng, 0.008, 0.016)), z)
    end = vec(x, assets.SWITCH_XY[1] + v1 - sign * (0.015 + reach - 0.001), z)
    return push_line(rng, start, end, yaw, cap=0.08)


# Near the base the top-down hand reaches only low: the elbow is fully folded (fr3_joint4 at its
# limit) nearer than about x = 0.20 at z = -0.10 but x = 0.32 at z = +0.02 (at y = 0.1; better
# farther left, worse at y = 0), and the wrist meets the front edge of the robot's stand.
DRAWER_REACH = 0.165  # the farthest the hand can follow the drawer knob out


CLOSE_FROM = (0.135, 0.145)  # how far open the drawer is for close_drawer: the hand reaches its front


def _grip_knob(rng, state: SceneState) -> tuple:
    """Hover, down to the drawer knob and grip it. Returns (waypoints, grip point, yaw)."""
    knob = vec(*assets.handle_position('drawer', state.drawer))
    yaw = uniform(rng, -0.15, 0.15)
    p = knob + vec(uniform(rng, -0.004, 0.002), uniform(rng, -0.003, 0.003), uniform(rng, -0.003, 0.006))
    approach = Waypoint(p + vec(-uniform(rng, 0.0, 0.04), uniform(rng, -0.03, 0.03), uniform(rng, 0.09, 0.14)), yaw,
                        OPEN, tol=0.02, yaw_tol=0.15, free=True, label='hover')
    return [approach,
            Waypoint(p + vec(0, 0, uniform(rng, 0.03, 0.05)), yaw, OPEN, tol=0.008, label='above knob'),
            Waypoint(p, yaw, OPEN, tol=0.004, yaw_tol=0.05, cap=0.07, label='at knob'),
            Waypoint(p, yaw, CLOSED, tol=0.01, yaw_tol=0.2, wait_gripper=True,
                     dwell=uniform(rng, 0.05, 0.25), label='grip knob')], p, yaw


def _slide_and_let_go(rng, target: np.ndarray, yaw: float, label: str, back: np.ndarray) -> list:
    return [Waypoint(target, yaw, CLOSED, tol=0.008, yaw_tol=0.1, cap=0.12, label=label),
            Waypoint(target, yaw, OPEN, tol=0.02, yaw_tol=0.2, wait_gripper=True,
                     dwell=uniform(rng, 0.0, 0.2), label='let go'),
            Waypoint(target + back, yaw, OPEN, tol=0.015, yaw_tol=0.2, label='retreat')]


def pull_drawer(rng, state: SceneState) -> list:
    """Grip the drawer knob from above and pull the drawer out toward the robot."""
    d0 = state.drawer
    d1 = min(DRAWER_REACH, d0 + DRAWER_MOVE + uniform(rng, 0.015, 0.05))  # past the detector's 12 cm
    wps, p, yaw = _grip_knob(rng, state)
    pulled = p + vec(d0 - d1, uniform(rng, -0.004, 0.004), 0.0)
    # Out there the hand cannot rise far (see DRAWER_REACH): it lets go and backs off a little.
    return wps + _slide_and_let_go(rng, pulled, yaw, 'pull',
                                   vec(0, uniform(rng, -0.01, 0.01), uniform(rng, 0.004, 0.012)))


def push_drawer_closed(rng, state: SceneState) -> list:
    """Shut the drawer by pushing its front panel with the closed gripper, left of the knob (to the
    right the hand cannot reach so near the base): over the open drawer, over the panel's top
    edge, down in front of it (the palm, which overhangs the fingers, stays above the panel) and
    push."""
    d0 = state.drawer
    d1 = uniform(rng, 0.002, max(0.003, d0 - 0.128))
    yaw = uniform(rng, -0.12, 0.12)
    face = assets.DESK_X[0] - 0.02
    top = -0.045  # the panel's top edge
    y = uniform(rng, 0.17, 0.22)
    z = top - HAND_BOTTOM + uniform(rng, 0.005, 0.012)  # the palm just above the panel's top
    start = vec(face - d0 - PROBE_ACROSS - uniform(rng, 0.012, 0.02), y, z)
    end = vec(face - d1 - PROBE_ACROSS + 0.003, y + uniform(rng, -0.004, 0.004), z)
    above = vec(start[0] + uniform(rng, 0.04, 0.07), y + uniform(rng, -0.02, 0.02), uniform(rng, 0.0, 0.03))
    edge = vec(start[0], y, top + TIP + uniform(rng, 0.012, 0.02))
    return [Waypoint(above, yaw, CLOSED, tol=0.02, yaw_tol=0.15, free=True, wait_gripper=True,
                     label='over the drawer'),
            Waypoint(edge, yaw, CLOSED, tol=0.006, yaw_tol=0.08, cap=0.1, label='over its edge'),
            Waypoint(start, yaw, CLOSED, tol=0.005, yaw_tol=0.06, cap=0.08, label='at contact'),
            Waypoint(end, yaw, CLOSED, tol=0.003, yaw_tol=0.1, cap=0.12, label='push'),
            Waypoint(end + vec(-uniform(rng, 0.005, 0.02), 0, uniform(rng, 0.03, 0.06)), yaw, CLOSED, tol=0.015,
                     yaw_tol=0.2, label='retreat')]


HANDLE_GRIP_DZ = (0.016, 0.02)  # TCP above the door handle's centre: the palm clears the door top


def move_door(rng, state: SceneState, sign: int) -> list:
    """Move the sliding door by `sign` * y, gripping its handle or pushing it from the side."""
    s0 = state.slider
    lo, hi = assets.SLIDER_RANGE
    s1 = float(np.clip(s0 + sign * uniform(rng, 0.17, 0.22), lo + 0.012, hi - 0.012))
    handle = vec(*assets.handle_position('slider', s0))
    yaw = uniform(rng, -0.06, 0.06)
    z = handle[2] + uniform(rng, *HANDLE_GRIP_DZ)
    # The handle stands out 35 mm from the door: the fingers keep a few mm off the door's face.
    x = handle[0] - 0.003 + uniform(rng, -0.002, 0.002)
    if rng.random() < 0.6:
        p = vec(x, handle[1] + uniform(rng, -0.003, 0.003), z)
        return [hover(rng, p, yaw, OPEN, (0.05, 0.10), spread=0.02),
                Waypoint(p + vec(0, 0, uniform(rng, 0.02, 0.035)), yaw, OPEN, tol=0.008,
                         label='above handle'),
                Waypoint(p, yaw, OPEN, tol=0.004, yaw_tol=0.05, cap=0.07, label='at handle'),
                Waypoint(p, yaw, CLOSED, tol=0.01, yaw_tol=0.2, wait_gripper=True,
                         dwell=uniform(rng, 0.05, 0.25), label='grip handle')] + \
            _slide_and_let_go(rng, p + vec(0, s1 - s0, 0), yaw, 'slide',
                              vec(-uniform(rng, 0.0, 0.02), 0, uniform(rng, 0.04, 0.08)))
    start = vec(x, handle[1] - sign * (0.015 + PROBE_ALONG + uniform(rng, 0.008, 0.016)), z)
    end = vec(x, handle[1] + (s1 - s0) - sign * (0.015 + PROBE_ALONG - 0.001), z)
    return push_line(rng, start, end, yaw, cap=0.12)
