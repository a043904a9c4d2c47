"""The desk as the scripted operator sees it, ROS-free: the hand's and the desk's geometry, waypoints,
and whether the hand fits (base frame, from `taksie_sim_bridge.assets`; measured on the FR3
stand-in). The fingertips reach `TIP` below the TCP; closed, the two fingers form a probe
`PROBE_ALONG` in half extent along the closing axis and `PROBE_ACROSS` across it; the hand body
starts `HAND_BOTTOM` above the TCP and spans `HAND_HALF` (across, along the closing axis).
"""

import math
from dataclasses import dataclass

import numpy as np

from taksie_common import fr3, geometry
from taksie_common.scene_state import SceneState
from taksie_sim_bridge import assets


TOP_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # TCP z down, fingers closing along base y


OPEN = fr3.GRIPPER_MAX_WIDTH


CLOSED = 0.0


HALF = assets.BLOCK_SIZE / 2


DROP = 0.002  # m above a surface that a block is set down in a scene, to settle onto it


TIP = 0.013


PROBE_ALONG = 0.031


PROBE_ACROSS = 0.0145


HAND_BOTTOM = 0.033


HAND_HALF = (0.036, 0.106)


TABLE_Z = HALF  # a block's centre resting on the desk top


TRAY_Z = assets.TRAY_FLOOR_Z + HALF


DRAWER_Z = assets.DRAWER_FLOOR_Z + HALF


CABINET_Z = 0.19  # TCP height that clears the cabinet walls with a block in the hand


# Where a block can be handled comfortably on the desk top (x, y): inside the randomizer's region.
TABLE_REGION = ((0.45, 0.57), (-0.28, 0.28))


TRAY_SPOT = ((0.685, 0.715), (-0.29, -0.13))  # tray spots where the hand fits between the walls


DRAWER_Y = (0.06, 0.165)  # drawer spots where the open fingers clear the drawer's side walls


DRAWER_X = (0.29, 0.33)  # drawer spots the hand reaches down to, in front of the desk's edge (0.40)


START_BOX = ((0.36, 0.58), (-0.40, 0.40), (0.10, 0.26))  # where a demonstration may start


DRAWER_PUSH_Y = (0.02, 0.18)  # where a block is pushed off the desk's edge into the drawer


@dataclass(frozen=True)
class Waypoint:
    """One target of the TCP, with how to reach it.

    `free`: in free space, so that the operator may pause, let go, overshoot and correct on the
    way; otherwise it is touching or carrying something and moves steadily. `wait_gripper`: hold
    once reached until the fingers stop moving. `cap`: m/s the hand never exceeds on the way.
    """

    pos: np.ndarray
    yaw: float
    gripper: float
    speed: float = 1.0  # factor on the operator's pace
    tol: float = 0.006  # m
    yaw_tol: float = 0.06  # rad
    dwell: float = 0.0  # s to hold once reached
    wait_gripper: bool = False
    free: bool = False
    cap: float = 0.22
    prelude: bool = False  # unrecorded set-up before the demonstration proper
    label: str = ''

    def __post_init__(self):
        object.__setattr__(self, 'pos', np.asarray(self.pos, dtype=float))


def tcp_quat(yaw: float) -> np.ndarray:
    """The top-down TCP orientation turned by `yaw` about the base z axis."""
    return geometry.normalize(geometry.mul(geometry.from_rotvec([0.0, 0.0, yaw]), TOP_DOWN))


def tcp_yaw(quat) -> float:
    """Yaw of the TCP's x axis in the base xy plane."""
    x, y, z, w = quat
    return math.atan2(2 * (x * y + z * w), 1 - 2 * (y * y + z * z))


def grasp_yaw(block_yaw: float, preferred: float) -> float:
    """The hand yaw nearest `preferred` at which the fingers close on two opposite faces."""
    k = round((preferred - block_yaw) / (math.pi / 2))
    return block_yaw + k * math.pi / 2


def uniform(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def vec(*xyz) -> np.ndarray:
    return np.array(xyz, dtype=float)


def obstacles(state: SceneState) -> list:
    """Boxes (x0, x1, y0, y1, z0, z1) of the desk's parts that the hand must not touch: the desk
    top, the robot's stand, the cabinet walls, the sliding door and its handle (where they are
    now), the bases of the button and the switch, the drawer's front and sides."""
    tx0, tx1 = assets.TRAY_X
    ty0, ty1 = assets.TRAY_Y
    dx = tx0 - 0.03
    door_y = ty0 + state.slider
    bx, by = assets.BUTTON_XY
    sx, sy = assets.SWITCH_XY
    return [(assets.DESK_X[0], assets.DESK_X[1], assets.DESK_Y[0], assets.DESK_Y[1], -0.04, 0.0),
            (-0.12, 0.10, -0.12, 0.12, -0.75, 0.0),
            (tx1, tx1 + 0.03, ty0 - 0.02, ty1 + 0.02, 0.0, 0.15),
            (tx0, tx1, ty0 - 0.02, ty0, 0.0, 0.13),
            (tx0, tx1, ty1, ty1 + 0.02, 0.0, 0.13),
            (tx0 - 0.035, tx0 - 0.005, ty0 - 0.02, ty0, 0.0, 0.10),
            (dx - 0.01, dx + 0.01, door_y, door_y + assets.DOOR_WIDTH, 0.0, 0.10),
            (dx - 0.045, dx - 0.01, door_y + 0.095, door_y + 0.125, 0.04, 0.07),  # its handle
            (bx - 0.03, bx + 0.03, by - 0.03, by + 0.03, 0.0, 0.02),
            (sx - 0.03, sx + 0.03, sy - 0.025, sy + 0.105, 0.0, 0.015)] + drawer_walls(state.drawer)


def drawer_walls(d: float) -> list:
    """The drawer's front panel and side walls, pulled out by `d`."""
    x0 = assets.DESK_X[0] - d
    y0, y1 = assets.DRAWER_Y
    z = assets.DRAWER_FLOOR_Z
    return [(x0 - 0.02, x0, y0, y1, -0.165, -0.045),
            (x0, x0 + 0.26, y0, y0 + 0.01, z, -0.09),
            (x0, x0 + 0.26, y1 - 0.01, y1, z, -0.09)]


def can_grasp(state: SceneState, pos, block_yaw: float, sweep=(), dz: float = 0.0, up: float = 0.06,
              hover_dz: float = 0.05, margin: float = 0.012) -> bool:
    """Whether some top-down grasp of a block at `pos` (with room to turn by `sweep`) fits."""
    checks = grasp_checks(np.asarray(pos) + vec(0, 0, dz), up, hover_dz, sweep)
    return any(not any(hand_hits(state, p, g + d, w, margin) for p, w, d in checks)
               for g in grasp_yaws(block_yaw, 0.0))


def _rect_hits_box(c, yaw: float, half: tuple, box: tuple) -> bool:
    """Whether a rectangle (centre, yaw, half extents across / along the closing axis) overlaps
    an axis-aligned box in xy (separating axes)."""
    x0, x1, y0, y1 = box
    u = np.array([math.cos(yaw), math.sin(yaw)])  # across the closing axis (TCP x)
    v = np.array([-math.sin(yaw), math.cos(yaw)])  # along it
    bc = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    bh = np.array([(x1 - x0) / 2, (y1 - y0) / 2])
    d = np.asarray(c[:2]) - bc
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), u, v):
        r_rect = half[0] * abs(u @ axis) + half[1] * abs(v @ axis)
        r_box = bh[0] * abs(axis[0]) + bh[1] * abs(axis[1])
        if abs(d @ axis) > r_rect + r_box:
            return False
    return True


Z_MARGIN = 0.003


def hand_hits(state: SceneState, pos, yaw: float, width: float = OPEN, margin: float = 0.006) -> bool:
    """Whether the hand (palm and fingers) with the TCP at `pos` would touch the desk's parts
    (`margin` to spare sideways, `Z_MARGIN` up and down)."""
    pos = np.asarray(pos, dtype=float)
    parts = [((HAND_HALF[0] + margin, HAND_HALF[1] + margin), pos[2] + HAND_BOTTOM, pos[2] + 0.14),
             ((PROBE_ACROSS + margin, width / 2 + 0.03 + margin), pos[2] - TIP, pos[2] + HAND_BOTTOM)]
    for x0, x1, y0, y1, z0, z1 in obstacles(state):
        for half, h0, h1 in parts:
            if h0 < z1 + Z_MARGIN and h1 > z0 - Z_MARGIN and \
                    _rect_hits_box(pos, yaw, half, (x0, x1, y0, y1)):
                return True
    return False


def clear_yaw(state: SceneState, checks, candidates) -> float | None:
    """The first yaw among `candidates` at which the hand fits at every (pos, width, dyaw) of
    `checks`."""
    for yaw in candidates:
        if not any(hand_hits(state, p, yaw + dyaw, w) for p, w, dyaw in checks):
            return yaw
    return None


def path_clear(state: SceneState, a, yaw_a: float, b, yaw_b: float, width: float,
               step: float = 0.01) -> bool:
    """Whether the hand fits all along the straight line from `a` to `b`, turning from `yaw_a`
    to `yaw_b` on the way (or already turned)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    turn = math.atan2(math.sin(yaw_b - yaw_a), math.cos(yaw_b - yaw_a))
    n = max(2, int(np.linalg.norm(b - a) / step) + 1)
    return not any(hand_hits(state, a + f * (b - a), yaw, width, 0.01)
                   for f in np.linspace(0, 1, n) for yaw in (yaw_a + f * turn, yaw_b))


def grasp_yaws(block_yaw: float, preferred: float) -> list:
    """The two hand yaws that close the fingers on opposite faces of a block (the hand is the same
    turned by half a turn), each the one nearest `preferred`, the nearer first."""
    base = grasp_yaw(block_yaw, preferred)
    other = base + (math.pi / 2 if preferred > base else -math.pi / 2)
    return [base, other]


def grasp_checks(centre: np.ndarray, up: float, hover_dz: float, sweep=()) -> list:
    """Where the hand must fit to grasp a block at `centre` and lift it by `up` (and turn it by
    the angles of `sweep`): (TCP position, gripper width, yaw offset) triples."""
    lifted = centre + vec(0, 0, up)
    return ([(centre, OPEN, 0.0), (centre + vec(0, 0, hover_dz), OPEN, 0.0), (lifted, CLOSED, 0.0)]
            + [(lifted, CLOSED, d) for d in sweep])
