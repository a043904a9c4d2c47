"""Per-task motion plans for the scripted teleoperator, built from a few shared skills.

ROS-free. A plan is a list of `Waypoint`s for the TCP (position, yaw about the base z axis with
the hand pointing down, gripper width), planned once from the scene at the start of a
demonstration, as a person plans a motion from what they see; `operator.Operator` then steers the
TCP toward each waypoint in turn with a SpaceMouse-like twist. Every planner draws its own variety
from the rng: approach directions and heights, grasp points and grasp yaw, how far a joint is
moved, which side or face is pushed.

The shared skills: press the button, push the switch knob along y, grasp-and-pull the drawer knob
along x, push the drawer closed, move the sliding door by its handle along y, grasp and lift a
block top-down, place a held block onto a surface (the cabinet tray or the open drawer) and let
go, push a block along y from its side with the closed gripper, rotate a grasped block about z and
let go, stack one block on another, unstack, push a block off the desk's front edge into the open
drawer.

`arrange_scene` turns a random scene into one where a task makes sense and its motion is feasible
(the joint that must move has room, the block to handle lies where the hand can reach it, the
other blocks are out of the way), with the arm placed near the task, as where a previous task of a
long play session ended.

Geometry (base frame, from `taksie_sim_bridge.assets`; measured on the FR3 stand-in): the
fingertips reach `TIP` below the TCP; closed, the two fingers form a probe `PROBE_ALONG` in half
extent along the closing axis and `PROBE_ACROSS` across it; the hand body starts `HAND_BOTTOM`
above the TCP and spans `HAND_HALF` (across, along the closing axis).
"""

import math
from dataclasses import dataclass, field, replace

import numpy as np

from taksie_common import fr3, geometry, tasks
from taksie_common.scene_state import BLOCKS, SWITCH_ON, BlockState, SceneState
from taksie_common.tasks import DRAWER_MOVE, STACK_DZ
from taksie_sim_bridge import assets

TOP_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # TCP z down, fingers closing along base y
OPEN, CLOSED = fr3.GRIPPER_MAX_WIDTH, 0.0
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


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def _v(*xyz) -> np.ndarray:
    return np.array(xyz, dtype=float)


# --- will the hand fit? ------------------------------------------------------------------------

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
    checks = grasp_checks(np.asarray(pos) + _v(0, 0, dz), up, hover_dz, sweep)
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


# --- shared skills -----------------------------------------------------------------------------

def hover(rng, target: np.ndarray, yaw: float, gripper: float, height=(0.05, 0.11),
          spread: float = 0.03, **kw) -> Waypoint:
    """A point above `target` from which to go down: the approach direction varies with it."""
    a = _u(rng, -math.pi, math.pi)
    r = _u(rng, 0.0, spread)
    return Waypoint(target + _v(r * math.cos(a), r * math.sin(a), _u(rng, *height)), yaw, gripper,
                    tol=0.02, yaw_tol=0.15, free=True, label='hover', **kw)


def grasp_checks(centre: np.ndarray, up: float, hover_dz: float, sweep=()) -> list:
    """Where the hand must fit to grasp a block at `centre` and lift it by `up` (and turn it by
    the angles of `sweep`): (TCP position, gripper width, yaw offset) triples."""
    lifted = centre + _v(0, 0, up)
    return ([(centre, OPEN, 0.0), (centre + _v(0, 0, hover_dz), OPEN, 0.0), (lifted, CLOSED, 0.0)]
            + [(lifted, CLOSED, d) for d in sweep])


def grasp_block(rng, state: SceneState, block: BlockState, preferred_yaw: float, lift=(0.08, 0.13),
                hover_height=(0.035, 0.08), approach: Waypoint | None = None, prelude: bool = False,
                sweep=(), dz=(-0.003, 0.006), drift: float = 0.01) -> tuple:
    """Top-down grasp of a block and a lift. Returns (waypoints, hand yaw, the TCP's height above
    the block's centre). The hand yaw is the one nearest `preferred_yaw` at which the hand fits
    on the way down, at the grasp and lifted (and, with `sweep`, turning by those angles)."""
    jitter = _u(rng, -0.08, 0.08)
    dz = _u(rng, *dz)
    up = _u(rng, *lift)
    h = _u(rng, *hover_height)
    off_along, off_across = _u(rng, -0.004, 0.004), _u(rng, -0.005, 0.005)
    a, r = _u(rng, -math.pi, math.pi), _u(rng, 0.0, 0.03)
    hover_off = _v(r * math.cos(a), r * math.sin(a), h)
    lift_off = _v(_u(rng, -drift, drift), _u(rng, -drift, drift), up)
    centre = block.pos + _v(0, 0, dz)

    def grasp_point(yaw: float) -> np.ndarray:
        return centre + off_along * _v(-math.sin(yaw), math.cos(yaw), 0) \
            + off_across * _v(math.cos(yaw), math.sin(yaw), 0)

    def fits(yaw: float, hover_at: np.ndarray) -> bool:
        p = grasp_point(yaw)
        checks = [(p, OPEN, 0.0), (p + _v(0, 0, 0.02), OPEN, 0.0), (p + hover_at, OPEN, 0.0),
                  (p + lift_off, CLOSED, 0.0)] + [(p + lift_off, CLOSED, d) for d in sweep]
        return not any(hand_hits(state, q, yaw + d, w, 0.008) for q, w, d in checks)

    cands = [g + jitter for g in grasp_yaws(block.yaw, preferred_yaw)]
    yaw = next((g for g in cands if fits(g, hover_off)), None)
    if yaw is None:  # straight down from above, then
        hover_off = _v(0, 0, h)
        yaw = next((g for g in cands if fits(g, hover_off)), cands[0])
    p = grasp_point(yaw)
    wps = [] if approach is None else [approach]
    wps += [Waypoint(p + hover_off, yaw, OPEN, tol=0.02, yaw_tol=0.15, free=True, label='hover'),
            Waypoint(p + _v(0, 0, _u(rng, 0.012, 0.025)), yaw, OPEN, tol=0.01, label='pre-grasp'),
            Waypoint(p, yaw, OPEN, tol=0.004, yaw_tol=0.05, cap=0.07, label='grasp'),
            Waypoint(p, yaw, CLOSED, tol=0.01, yaw_tol=0.2, wait_gripper=True,
                     dwell=_u(rng, 0.0, 0.15), label='close'),
            Waypoint(p + lift_off, yaw, CLOSED, tol=0.012, yaw_tol=0.15, dwell=_u(rng, 0.0, 0.2),
                     cap=0.18, label='lift')]
    if prelude:
        wps = [replace(w, prelude=True) for w in wps]
    return wps, yaw, dz


def place_held(rng, spot: np.ndarray, yaw: float, surface_z: float, dz: float,
               carry_z: float, via: list = (), gap=(0.004, 0.015), retreat=(0.025, 0.06),
               width: float = OPEN) -> list:
    """Carry the held block (grasped with the TCP `dz` above its centre) at `carry_z` over
    `spot`, set it down on the surface at height `surface_z` and let go."""
    above = _v(spot[0], spot[1], carry_z)
    release_z = surface_z + HALF + _u(rng, *gap) + dz
    wps = [Waypoint(p, yaw, CLOSED, tol=0.02, yaw_tol=0.15, cap=0.18, label='carry') for p in via]
    wps += [Waypoint(above, yaw, CLOSED, tol=0.01, yaw_tol=0.06, cap=0.18, label='over'),
            Waypoint(_v(spot[0], spot[1], release_z), yaw, CLOSED, tol=0.005, cap=0.10,
                     label='set down'),
            Waypoint(_v(spot[0], spot[1], release_z), yaw, width, tol=0.012, yaw_tol=0.2,
                     wait_gripper=True, dwell=_u(rng, 0.05, 0.3), label='release'),
            Waypoint(_v(spot[0], spot[1], release_z + _u(rng, *retreat)), yaw, width, tol=0.015,
                     yaw_tol=0.2, label='retreat')]
    return wps


def push_line(rng, start: np.ndarray, end: np.ndarray, yaw: float, hover_height=(0.04, 0.09),
              retreat=(0.02, 0.05), speed: float = 1.0, cap: float = 0.12) -> list:
    """Closed-gripper push: above `start`, down to it, along to `end`, back off a little and up."""
    d = end - start
    back = -d / max(np.linalg.norm(d), 1e-9) * _u(rng, 0.005, 0.02)
    return [hover(rng, start, yaw, CLOSED, hover_height, spread=0.015, wait_gripper=True),
            Waypoint(start, yaw, CLOSED, tol=0.005, yaw_tol=0.06, cap=0.08, label='at contact'),
            Waypoint(end, yaw, CLOSED, speed=speed, tol=0.006, yaw_tol=0.1, cap=cap, label='push'),
            Waypoint(end + back + _v(0, 0, _u(rng, *retreat)), yaw, CLOSED, tol=0.015,
                     yaw_tol=0.2, label='retreat')]


def press_button(rng, state: SceneState) -> list:
    """Press the button down with the closed gripper and let it come back up."""
    top = _v(*assets.handle_position('button', 0.0))
    yaw = _u(rng, -0.5, 0.5)
    p = top + _v(_u(rng, -0.006, 0.006), _u(rng, -0.006, 0.006), TIP - _u(rng, 0.016, 0.021))
    up = p + _v(_u(rng, -0.01, 0.01), _u(rng, -0.01, 0.01), _u(rng, 0.04, 0.08))
    return [hover(rng, p, yaw, CLOSED, (0.03, 0.08), spread=0.02, wait_gripper=True),
            Waypoint(p, yaw, CLOSED, tol=0.003, yaw_tol=0.15, cap=0.05, dwell=_u(rng, 0.0, 0.2),
                     label='press'),
            Waypoint(up, yaw, CLOSED, tol=0.015, yaw_tol=0.2, label='release')]


def push_switch(rng, state: SceneState, sign: int) -> list:
    """Push the switch knob along `sign` * y to the other side of SWITCH_ON."""
    v0 = state.switch
    v1 = _u(rng, 0.058, 0.072) if sign > 0 else _u(rng, 0.008, 0.022)
    yaw = (math.pi / 2 if rng.random() < 0.6 else 0.0) + _u(rng, -0.15, 0.15)
    reach = abs(math.cos(yaw)) * PROBE_ALONG + abs(math.sin(yaw)) * PROBE_ACROSS  # probe half-y
    knob = _v(*assets.handle_position('switch', v0))
    z = knob[2] + TIP - 0.005 + _u(rng, -0.004, 0.006)
    x = knob[0] + _u(rng, -0.005, 0.005)
    start = _v(x, knob[1] - sign * (0.015 + reach + _u(rng, 0.008, 0.016)), z)
    end = _v(x, assets.SWITCH_XY[1] + v1 - sign * (0.015 + reach - 0.001), z)
    return push_line(rng, start, end, yaw, cap=0.08)


# Near the base the top-down hand reaches only low: the elbow is fully folded (fr3_joint4 at its
# limit) nearer than about x = 0.20 at z = -0.10 but x = 0.32 at z = +0.02 (at y = 0.1; better
# farther left, worse at y = 0), and the wrist meets the front edge of the robot's stand.
DRAWER_REACH = 0.165  # the farthest the hand can follow the drawer knob out
CLOSE_FROM = (0.135, 0.145)  # how far open the drawer is for close_drawer: the hand reaches its front


def _grip_knob(rng, state: SceneState) -> tuple:
    """Hover, down to the drawer knob and grip it. Returns (waypoints, grip point, yaw)."""
    knob = _v(*assets.handle_position('drawer', state.drawer))
    yaw = _u(rng, -0.15, 0.15)
    p = knob + _v(_u(rng, -0.004, 0.002), _u(rng, -0.003, 0.003), _u(rng, -0.003, 0.006))
    approach = Waypoint(p + _v(-_u(rng, 0.0, 0.04), _u(rng, -0.03, 0.03), _u(rng, 0.09, 0.14)), yaw,
                        OPEN, tol=0.02, yaw_tol=0.15, free=True, label='hover')
    return [approach,
            Waypoint(p + _v(0, 0, _u(rng, 0.03, 0.05)), yaw, OPEN, tol=0.008, label='above knob'),
            Waypoint(p, yaw, OPEN, tol=0.004, yaw_tol=0.05, cap=0.07, label='at knob'),
            Waypoint(p, yaw, CLOSED, tol=0.01, yaw_tol=0.2, wait_gripper=True,
                     dwell=_u(rng, 0.05, 0.25), label='grip knob')], p, yaw


def _slide_and_let_go(rng, target: np.ndarray, yaw: float, label: str, back: np.ndarray) -> list:
    return [Waypoint(target, yaw, CLOSED, tol=0.008, yaw_tol=0.1, cap=0.12, label=label),
            Waypoint(target, yaw, OPEN, tol=0.02, yaw_tol=0.2, wait_gripper=True,
                     dwell=_u(rng, 0.0, 0.2), label='let go'),
            Waypoint(target + back, yaw, OPEN, tol=0.015, yaw_tol=0.2, label='retreat')]


def pull_drawer(rng, state: SceneState) -> list:
    """Grip the drawer knob from above and pull the drawer out toward the robot."""
    d0 = state.drawer
    d1 = min(DRAWER_REACH, d0 + DRAWER_MOVE + _u(rng, 0.015, 0.05))  # past the detector's 12 cm
    wps, p, yaw = _grip_knob(rng, state)
    pulled = p + _v(d0 - d1, _u(rng, -0.004, 0.004), 0.0)
    # Out there the hand cannot rise far (see DRAWER_REACH): it lets go and backs off a little.
    return wps + _slide_and_let_go(rng, pulled, yaw, 'pull',
                                   _v(0, _u(rng, -0.01, 0.01), _u(rng, 0.004, 0.012)))


def push_drawer_closed(rng, state: SceneState) -> list:
    """Shut the drawer by pushing its front panel with the closed gripper, left of the knob (to the
    right the hand cannot reach so near the base): over the open drawer, over the panel's top
    edge, down in front of it (the palm, which overhangs the fingers, stays above the panel) and
    push."""
    d0 = state.drawer
    d1 = _u(rng, 0.002, max(0.003, d0 - 0.128))
    yaw = _u(rng, -0.12, 0.12)
    face = assets.DESK_X[0] - 0.02
    top = -0.045  # the panel's top edge
    y = _u(rng, 0.17, 0.22)
    z = top - HAND_BOTTOM + _u(rng, 0.005, 0.012)  # the palm just above the panel's top
    start = _v(face - d0 - PROBE_ACROSS - _u(rng, 0.012, 0.02), y, z)
    end = _v(face - d1 - PROBE_ACROSS + 0.003, y + _u(rng, -0.004, 0.004), z)
    above = _v(start[0] + _u(rng, 0.04, 0.07), y + _u(rng, -0.02, 0.02), _u(rng, 0.0, 0.03))
    edge = _v(start[0], y, top + TIP + _u(rng, 0.012, 0.02))
    return [Waypoint(above, yaw, CLOSED, tol=0.02, yaw_tol=0.15, free=True, wait_gripper=True,
                     label='over the drawer'),
            Waypoint(edge, yaw, CLOSED, tol=0.006, yaw_tol=0.08, cap=0.1, label='over its edge'),
            Waypoint(start, yaw, CLOSED, tol=0.005, yaw_tol=0.06, cap=0.08, label='at contact'),
            Waypoint(end, yaw, CLOSED, tol=0.003, yaw_tol=0.1, cap=0.12, label='push'),
            Waypoint(end + _v(-_u(rng, 0.005, 0.02), 0, _u(rng, 0.03, 0.06)), yaw, CLOSED, tol=0.015,
                     yaw_tol=0.2, label='retreat')]


HANDLE_GRIP_DZ = (0.016, 0.02)  # TCP above the door handle's centre: the palm clears the door top


def move_door(rng, state: SceneState, sign: int) -> list:
    """Move the sliding door by `sign` * y, gripping its handle or pushing it from the side."""
    s0 = state.slider
    lo, hi = assets.SLIDER_RANGE
    s1 = float(np.clip(s0 + sign * _u(rng, 0.17, 0.22), lo + 0.012, hi - 0.012))
    handle = _v(*assets.handle_position('slider', s0))
    yaw = _u(rng, -0.06, 0.06)
    z = handle[2] + _u(rng, *HANDLE_GRIP_DZ)
    # The handle stands out 35 mm from the door: the fingers keep a few mm off the door's face.
    x = handle[0] - 0.003 + _u(rng, -0.002, 0.002)
    if rng.random() < 0.6:
        p = _v(x, handle[1] + _u(rng, -0.003, 0.003), z)
        return [hover(rng, p, yaw, OPEN, (0.05, 0.10), spread=0.02),
                Waypoint(p + _v(0, 0, _u(rng, 0.02, 0.035)), yaw, OPEN, tol=0.008,
                         label='above handle'),
                Waypoint(p, yaw, OPEN, tol=0.004, yaw_tol=0.05, cap=0.07, label='at handle'),
                Waypoint(p, yaw, CLOSED, tol=0.01, yaw_tol=0.2, wait_gripper=True,
                         dwell=_u(rng, 0.05, 0.25), label='grip handle')] + \
            _slide_and_let_go(rng, p + _v(0, s1 - s0, 0), yaw, 'slide',
                              _v(-_u(rng, 0.0, 0.02), 0, _u(rng, 0.04, 0.08)))
    start = _v(x, handle[1] - sign * (0.015 + PROBE_ALONG + _u(rng, 0.008, 0.016)), z)
    end = _v(x, handle[1] + (s1 - s0) - sign * (0.015 + PROBE_ALONG - 0.001), z)
    return push_line(rng, start, end, yaw, cap=0.12)


DRAWER_GRASP_DZ = (0.008, 0.012)  # grasp blocks in the drawer high: the palm clears its walls


def lift(rng, state: SceneState, name: str, surface: str) -> list:
    """Grasp the block from the desk top, the cabinet tray or the open drawer and lift it."""
    block = state.blocks[name]
    if surface == 'table':
        wps, _, _ = grasp_block(rng, state, block, _u(rng, -0.6, 0.6), lift=(0.065, 0.11))
        return wps
    if surface == 'slider':  # down between the cabinet walls, over the door
        wps, yaw, _ = grasp_block(rng, state, block, 0.0, lift=(0.08, 0.12),
                                  hover_height=(0.07, 0.11))
        start, start_yaw = start_pose(state)
        if not path_clear(state, start, start_yaw, wps[0].pos, yaw, OPEN):  # up and over, then
            via = _v(0.56, block.pos[1] + _u(rng, -0.04, 0.04), CABINET_Z + _u(rng, 0.0, 0.03))
            wps = [Waypoint(via, yaw, OPEN, tol=0.03, yaw_tol=0.3, free=True,
                            label='in front of the cabinet'),
                   replace(wps[0], pos=_v(*wps[0].pos[:2], max(wps[0].pos[2], CABINET_Z - 0.02)))
                   ] + wps[1:]
        return wps
    # In the open drawer, in front of the desk's edge, near the base: from just above it, down.
    wps, _, _ = grasp_block(rng, state, block, 0.0, lift=(0.07, 0.10), hover_height=(0.08, 0.11),
                            dz=DRAWER_GRASP_DZ)
    wps[0] = replace(wps[0], pos=_v(block.pos[0] + _u(rng, -0.01, 0.005),
                                    block.pos[1] + _u(rng, -0.02, 0.02), wps[0].pos[2]))
    return wps


def _turn_sweep(turn: float) -> tuple:
    return tuple(turn * f for f in (0.25, 0.5, 0.75, 1.0))


def rotate(rng, state: SceneState, name: str, sign: int) -> list:
    """Grasp the block, lift it a little, turn it by about a quarter turn (`sign` + is left,
    counter-clockwise seen from above), set it down and let go."""
    block = state.blocks[name]
    turn = sign * _u(rng, math.radians(75), math.radians(100))
    wps, yaw, dz = grasp_block(rng, state, block, -turn / 2 + _u(rng, -0.3, 0.3), lift=(0.008, 0.02),
                               hover_height=(0.035, 0.07), sweep=_turn_sweep(turn), drift=0.012)
    up = wps[-1].pos
    turned = yaw + turn
    down = _v(up[0], up[1], block.pos[2] - DROP + dz + _u(rng, 0.002, 0.006))
    wps[-1] = replace(wps[-1], dwell=0.0, label='lift a little')
    wps += [Waypoint(up, turned, CLOSED, tol=0.01, yaw_tol=0.06, cap=0.1, label='turn'),
            Waypoint(down, turned, CLOSED, tol=0.005, yaw_tol=0.08, cap=0.06, label='set down'),
            Waypoint(down, turned, OPEN, tol=0.012, yaw_tol=0.2, wait_gripper=True,
                     dwell=_u(rng, 0.05, 0.25), label='release'),
            Waypoint(down + _v(0, 0, _u(rng, 0.025, 0.06)), turned, OPEN, tol=0.015, yaw_tol=0.2,
                     label='retreat')]
    return wps


def push_block_line(block: BlockState, sign: int, yaw: float, dx=0.0, gap=0.015, dist=0.15,
                    z=TIP + 0.012) -> tuple:
    """(start, end) of the TCP to push `block` by `dist` along `sign` * y, hand at `yaw`."""
    reach = abs(math.cos(yaw)) * PROBE_ALONG + abs(math.sin(yaw)) * PROBE_ACROSS
    corner = HALF * (abs(math.cos(block.yaw)) + abs(math.sin(block.yaw)))
    x = block.pos[0] + dx
    start = _v(x, block.pos[1] - sign * (corner + reach + gap), z)
    end = _v(x, block.pos[1] + sign * (dist - HALF - reach), z)
    return start, end


def push_fits(state: SceneState, start, end, yaw: float, margin: float = 0.006) -> bool:
    return not any(hand_hits(state, start + f * (end - start) + _v(0, 0, dz), yaw, CLOSED, margin)
                   for f, dz in ((0, 0.04), (0, 0), (0.5, 0), (1, 0), (1, 0.04)))


def push_block(rng, state: SceneState, name: str, sign: int) -> list:
    """Push the block along `sign` * y with the closed gripper against its side."""
    block = state.blocks[name]
    first = math.pi / 2 if rng.random() < 0.7 else 0.0
    jitter = _u(rng, -0.2, 0.2)
    dx, gap, dist = _u(rng, -0.006, 0.006), _u(rng, 0.01, 0.02), _u(rng, 0.13, 0.17)
    z = TIP + _u(rng, 0.009, 0.016)
    other = math.pi / 2 - first
    for yaw in (first + jitter, first, first - jitter, other + jitter, other, other - jitter):
        start, end = push_block_line(block, sign, yaw, dx, gap, dist, z)
        if push_fits(state, start, end, yaw):
            break
    else:
        yaw = first + jitter
        start, end = push_block_line(block, sign, yaw, dx, gap, dist, z)
    end = end + _v(_u(rng, -0.008, 0.008), 0, 0)
    return push_line(rng, start, end, yaw, cap=0.12)


def drawer_push_line(block: BlockState, yaw: float, dy=0.0, gap=0.015, z=TIP + 0.012,
                     past=0.006) -> tuple:
    """(start, end) of the TCP to push `block` off the desk's front edge, toward the robot."""
    corner = HALF * (abs(math.cos(block.yaw)) + abs(math.sin(block.yaw)))
    start = _v(block.pos[0] + corner + PROBE_ACROSS + gap, block.pos[1] + dy, z)
    end = _v(assets.DESK_X[0] + PROBE_ACROSS - past, block.pos[1] + dy, z)
    return start, end


def push_into_drawer(rng, state: SceneState) -> list:
    """Push the block nearest the desk's front edge off it, into the open drawer below."""
    name = _drawer_push_candidate(state)
    block = state.blocks[name]
    jitter = _u(rng, -0.2, 0.2)
    dy, gap, past = _u(rng, -0.006, 0.006), _u(rng, 0.01, 0.02), _u(rng, 0.0, 0.012)
    z = TIP + _u(rng, 0.009, 0.016)
    for yaw in (jitter, jitter / 2, 0.0):
        start, end = drawer_push_line(block, yaw, dy, gap, z, past)
        if push_fits(state, start, end, yaw):
            break
    return push_line(rng, start, end + _v(0, _u(rng, -0.005, 0.005), 0), yaw, cap=0.13,
                     retreat=(0.03, 0.06))


def _set_down_yaw(state: SceneState, spot: np.ndarray, z: float, yaws, width: float):
    """The first of `yaws` at which the open hand fits at `spot` at TCP height `z`, and above."""
    return clear_yaw(state, [(_v(spot[0], spot[1], z), width, 0.0),
                             (_v(spot[0], spot[1], z + 0.06), width, 0.0)], yaws)


def place(rng, state: SceneState, surface: str) -> list:
    """Prelude: grasp a free block from the desk top and lift it; then carry and set it down."""
    name = nearest(state, _graspable_on_table(state))[0]
    block = state.blocks[name]
    width = _u(rng, 0.065, 0.08)
    if surface == 'slider':
        carry = CABINET_Z + _u(rng, 0.0, 0.03)
        wps, yaw, dz = grasp_block(rng, state, block, _u(rng, -0.5, 0.5),
                                   lift=(carry - block.pos[2],) * 2, prelude=True)
        floor, region = assets.TRAY_FLOOR_Z, TRAY_SPOT
    else:  # the open drawer: down in front of the desk's edge
        carry = _u(rng, 0.08, 0.11)
        wps, yaw, dz = grasp_block(rng, state, block, _u(rng, -0.5, 0.5),
                                   lift=(carry - block.pos[2],) * 2, prelude=True)
        carry = _u(rng, -0.03, 0.0)  # over the open drawer, about the desk top's height
        floor = assets.DRAWER_FLOOR_Z
        region = ((max(assets.DESK_X[0] - state.drawer + 0.045, DRAWER_X[0]), DRAWER_X[1]), DRAWER_Y)
    gap = (0.004, 0.015) if surface == 'slider' else (0.025, 0.045)
    jitter = _u(rng, -0.12, 0.12)
    spot, yaw_in = None, None
    for _ in range(30):
        spot = _free_spot(rng, state, region, surface, exclude=name)
        yaw_in = _set_down_yaw(state, spot, floor + HALF + gap[0] + dz,
                               (jitter, jitter / 2, 0.0), width)
        if yaw_in is not None:
            break
    yaw_in = 0.0 if yaw_in is None else yaw_in
    via = []
    if surface == 'slider':
        via = [_v(0.56 + _u(rng, -0.02, 0.01), spot[1] + _u(rng, -0.03, 0.03), carry)]
    return wps + place_held(rng, spot, yaw_in, floor, dz, carry, via=via, gap=gap,
                            retreat=(0.03, 0.07), width=width)


def stack(rng, state: SceneState) -> list:
    """Take the block nearest the hand and set it on the nearest other one, faces lined up."""
    names = _graspable_on_table(state)
    top = nearest(state, names)[0]
    bottoms = [n for n in names if n != top and _stackable_on(state, n)] or \
        [n for n in names if n != top]
    t = state.blocks[top]
    bottom = min(bottoms, key=lambda n: float(np.linalg.norm(state.blocks[n].pos - t.pos)))
    b = state.blocks[bottom]
    wps, yaw, dz = grasp_block(rng, state, t, _u(rng, -0.5, 0.5), lift=(0.075, 0.10))
    carry = wps[-1].pos[2]
    width = _u(rng, 0.06, 0.08)
    surface_z = b.pos[2] - DROP + HALF
    jitter = _u(rng, -0.08, 0.08)
    yaws = [g + jitter for g in grasp_yaws(b.yaw, yaw)]  # faces lined up with the lower block's
    yaw_on = _set_down_yaw(state, b.pos, surface_z + HALF + dz, yaws, width)
    yaw_on = yaws[0] if yaw_on is None else yaw_on
    spot = b.pos + _v(_u(rng, -0.004, 0.004), _u(rng, -0.004, 0.004), 0)
    wps[-1] = replace(wps[-1], dwell=0.0)
    return wps + place_held(rng, spot, yaw_on, surface_z, dz, carry, gap=(0.003, 0.008),
                            width=width)


def _stackable_on(state: SceneState, name: str) -> bool:
    b = state.blocks[name]
    z = b.pos[2] - DROP + assets.BLOCK_SIZE + HALF
    return _set_down_yaw(state, b.pos, z, grasp_yaws(b.yaw, 0.0), OPEN) is not None


def unstack(rng, state: SceneState) -> list:
    """Take the top block off the stack and set it down on the desk top nearby."""
    top, bottom = _stack_in(state)
    t = state.blocks[top]
    wps, yaw, dz = grasp_block(rng, state, t, _u(rng, -0.5, 0.5), lift=(0.04, 0.07),
                               hover_height=(0.04, 0.08))
    carry = wps[-1].pos[2]
    wps[-1] = replace(wps[-1], dwell=0.0)
    width = _u(rng, 0.06, 0.08)
    jitter = _u(rng, -0.3, 0.3)
    spot, yaw_down = None, None
    for _ in range(30):
        spot = _free_spot(rng, state, TABLE_REGION, 'table', exclude=top, near=t.pos,
                          dist=(0.09, 0.15), clearance=0.085)
        yaw_down = _set_down_yaw(state, spot, TABLE_Z + 0.01 + dz,
                                 (yaw + jitter, yaw, yaw - jitter, yaw + math.pi / 2, yaw - math.pi / 2),
                                 width)
        if yaw_down is not None:
            break
    yaw_down = yaw + jitter if yaw_down is None else yaw_down
    return wps + place_held(rng, spot, yaw_down, 0.0, dz, carry, gap=(0.003, 0.01), width=width)


# --- the catalogue of planners -----------------------------------------------------------------

def plan(task: str, state: SceneState, rng) -> list:
    """The waypoints a person would follow to do `task` from `state`."""
    if task == 'open_drawer':
        return pull_drawer(rng, state)
    if task == 'close_drawer':
        return push_drawer_closed(rng, state)
    if task in ('move_slider_left', 'move_slider_right'):
        return move_door(rng, state, 1 if task.endswith('left') else -1)
    if task in ('turn_on_led', 'turn_off_led'):
        return press_button(rng, state)
    if task in ('turn_on_lightbulb', 'turn_off_lightbulb'):
        return push_switch(rng, state, 1 if task == 'turn_on_lightbulb' else -1)
    if task == 'place_in_slider':
        return place(rng, state, 'slider')
    if task == 'place_in_drawer':
        return place(rng, state, 'drawer')
    if task == 'push_into_drawer':
        return push_into_drawer(rng, state)
    if task == 'stack_block':
        return stack(rng, state)
    if task == 'unstack_block':
        return unstack(rng, state)
    kind, name = task.split('_')[:2]
    if kind == 'rotate':
        return rotate(rng, state, name, 1 if task.endswith('left') else -1)
    if kind == 'push':
        return push_block(rng, state, name, 1 if task.endswith('left') else -1)
    if kind == 'lift':
        return lift(rng, state, name, task.rsplit('_', 1)[1])
    raise KeyError(f'no planner for task {task!r}')


# --- reading a scene ---------------------------------------------------------------------------

def where(block: BlockState) -> str:
    """'table', 'slider', 'drawer' (or 'robot', 'stacked'): what a block rests on."""
    c = block.contacts
    for surface in ('robot', 'drawer', 'slider', 'table'):
        if surface in c:
            return surface
    if c & set(BLOCKS):
        return 'stacked'
    z = block.pos[2]
    if z < -0.05:
        return 'drawer'
    if z > TABLE_Z + assets.BLOCK_SIZE / 2:
        return 'stacked'
    x, y = block.pos[:2]
    tray = assets.TRAY_X[0] <= x <= assets.TRAY_X[1] and assets.TRAY_Y[0] <= y <= assets.TRAY_Y[1]
    return 'slider' if tray else 'table'


def _level(surface: str) -> str:
    return {'stacked': 'table'}.get(surface, surface)


def _graspable_on_table(state: SceneState) -> list:
    """Blocks resting on the desk top with room for the open fingers, in a reachable spot."""
    (x0, x1), (y0, y1) = TABLE_REGION
    out = []
    for name in BLOCKS:
        b = state.blocks.get(name)
        if b is None or where(b) != 'table' or 'robot' in b.contacts:
            continue
        if not (x0 - 0.01 <= b.pos[0] <= x1 + 0.01 and y0 - 0.01 <= b.pos[1] <= y1 + 0.01):
            continue
        if any(np.linalg.norm(b.pos[:2] - o.pos[:2]) < 0.10 for n, o in state.blocks.items()
               if n != name and abs(o.pos[2] - b.pos[2]) < 0.08):
            continue
        if can_grasp(state, b.pos, b.yaw, margin=0.006):
            out.append(name)
    return out


def _stack_in(state: SceneState) -> tuple:
    """(top, bottom) of a stack of two blocks, by their positions."""
    for top in BLOCKS:
        for bottom in BLOCKS:
            if top == bottom or top not in state.blocks or bottom not in state.blocks:
                continue
            t, b = state.blocks[top].pos, state.blocks[bottom].pos
            if t[2] > b[2] + STACK_DZ and np.linalg.norm(t[:2] - b[:2]) < 0.03:
                return top, bottom
    raise ValueError('no stack of two blocks in the scene')


def _drawer_push_candidate(state: SceneState) -> str:
    """The block on the desk top nearest its front edge, in line with the open drawer."""
    best = None
    for name in BLOCKS:
        b = state.blocks.get(name)
        if b is None or where(b) != 'table':
            continue
        if DRAWER_PUSH_Y[0] - 0.005 <= b.pos[1] <= DRAWER_PUSH_Y[1] + 0.005 and b.pos[0] < 0.53:
            if best is None or b.pos[0] < state.blocks[best].pos[0]:
                best = name
    if best is None:
        raise ValueError('no block on the desk top in front of the open drawer')
    return best



def _free_spot(rng, state: SceneState, region: tuple, surface: str, exclude: str = '',
               near=None, dist=(0.0, 1.0), clearance: float = 0.09) -> np.ndarray:
    """A random (x, y, z) in `region` on `surface`, `clearance` from every other block there."""
    (x0, x1), (y0, y1) = region
    z = {'table': TABLE_Z, 'slider': TRAY_Z, 'drawer': DRAWER_Z}[surface]
    others = [b.pos[:2] for n, b in state.blocks.items()
              if n != exclude and _level(where(b)) == surface]
    best, best_gap = None, -1.0
    for _ in range(200):
        if near is not None:
            a, r = _u(rng, -math.pi, math.pi), _u(rng, *dist)
            xy = np.asarray(near[:2]) + r * _v(math.cos(a), math.sin(a))
            if not (x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1):
                continue
        else:
            xy = _v(_u(rng, x0, x1), _u(rng, y0, y1))
        gap = min((float(np.linalg.norm(xy - o)) for o in others), default=1.0)
        if gap >= clearance:
            return _v(xy[0], xy[1], z)
        if gap > best_gap:
            best, best_gap = xy, gap
    if best is None:
        raise ValueError(f'no free spot on the {surface} in {region}')
    return _v(best[0], best[1], z)


def _in_box(xy, box) -> bool:
    (x0, x1), (y0, y1) = box
    return x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1


# --- arranging a start scene -------------------------------------------------------------------

class Infeasible(ValueError):
    """The scene cannot be arranged for the task."""


def _quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def _rest(pos, yaw: float, surface: str) -> BlockState:
    z = {'table': TABLE_Z, 'slider': TRAY_Z, 'drawer': DRAWER_Z}[surface] + DROP
    return BlockState(_v(pos[0], pos[1], z), _quat(yaw), frozenset({surface}))


@dataclass
class _Scene:
    """A scene being arranged: its fixtures (in `state`) and where each block rests."""

    state: SceneState
    rng: np.random.Generator
    surface: dict = field(default_factory=dict)  # block -> 'table' / 'slider' / 'drawer' / 'stacked'

    def __post_init__(self):
        self.blocks = {}
        loose = []
        for n, b in self.state.blocks.items():
            surface = where(b)
            if surface in ('robot', 'stacked') or (surface == 'table' and abs(b.pos[2] - TABLE_Z) > 0.01):
                loose.append(n)  # held, stacked or fallen over: put it back on the desk top
                self.surface[n] = 'table'
                continue
            self.surface[n] = surface
            self.blocks[n] = _rest(b.pos, b.yaw, surface)
        for n in loose:
            self.put(n, 'table')

    def scene(self) -> SceneState:
        blocks = {n: BlockState(b.pos.copy(), b.quat.copy(), b.contacts)
                  for n, b in self.blocks.items() if b is not None}
        return replace(self.state, blocks=blocks, stamp=0.0)

    def others(self, name: str, surface: str) -> list:
        return [b.pos[:2] for n, b in self.blocks.items()
                if n != name and b is not None and _level(self.surface[n]) == surface]

    def put(self, name: str, surface: str, region: tuple | None = None, yaw: float | None = None,
            clearance: float = 0.085, keepout: tuple = (), accept=None) -> None:
        """Puts a block at a random free spot of `region` on `surface`, `clearance` from the
        others there, outside `keepout`, where accept(position, yaw) holds."""
        if region is None:
            region = {'table': TABLE_REGION, 'slider': TRAY_SPOT, 'drawer': self.drawer_region()}[surface]
        (x0, x1), (y0, y1) = region
        self.blocks.pop(name, None)
        others = self.others(name, surface)
        for _ in range(300):
            xy = _v(_u(self.rng, x0, x1), _u(self.rng, y0, y1))
            a = _u(self.rng, -math.pi, math.pi) if yaw is None else yaw
            if any(_in_box(xy, box) for box in keepout):
                continue
            if any(np.linalg.norm(xy - o) < clearance for o in others):
                continue
            block = _rest(xy, a, surface)
            if accept is not None and not accept(block):
                continue
            self.surface[name] = surface
            self.blocks[name] = block
            return
        raise Infeasible(f'no room for the {name} block on the {surface}')

    def drawer_region(self) -> tuple:
        d = self.state.drawer
        (x0, x1), (y0, y1) = assets.DRAWER_INSIDE
        return (x0 - d + 0.01, x1 - d - 0.01), (y0 + 0.01, y1 - 0.01)

    def set_drawer(self, value: float) -> None:
        """Moves the drawer, and the blocks in it along with it."""
        delta = value - self.state.drawer
        for n, b in self.blocks.items():
            if self.surface[n] == 'drawer':
                b.pos[0] -= delta
        self.state.drawer = value

    def clear(self, keep: tuple, boxes: tuple) -> None:
        """Moves every other block on the desk top out of the xy boxes."""
        for n in BLOCKS:
            b = self.blocks.get(n)
            if b is None or n in keep or self.surface[n] != 'table':
                continue
            grown = tuple(_grow(box, HALF) for box in boxes)
            if any(_in_box(b.pos[:2], box) for box in grown):
                self.put(n, 'table', keepout=grown)

    def evict(self, surface: str, box: tuple, keep: tuple = ()) -> None:
        """Moves the blocks on `surface` within the xy box to free spots on the desk top."""
        for n in BLOCKS:
            b = self.blocks.get(n)
            if b is not None and n not in keep and self.surface[n] == surface and _in_box(b.pos[:2], box):
                self.put(n, 'table')

    def graspable(self, sweep=(), dz: float = 0.0, up: float = 0.06):
        """An accept() for blocks that the hand can grasp (and, lifted by `up`, turn by `sweep`)."""
        return lambda b: can_grasp(self.state, b.pos, b.yaw, sweep=sweep, dz=dz, up=up)


def _grow(box: tuple, m: float) -> tuple:
    (x0, x1), (y0, y1) = box
    return (x0 - m, x1 + m), (y0 - m, y1 + m)


def _pushable(state: SceneState, sign: int):
    def accept(b: BlockState) -> bool:
        return any(push_fits(state, *push_block_line(b, sign, yaw, gap=0.02, dist=0.17), yaw, 0.012)
                   for yaw in (math.pi / 2, 0.0))
    return accept


def arrange_scene(task: str, state: SceneState, rng) -> SceneState:
    """A start scene for `task` made from `state` (raises Infeasible)."""
    state = replace(state, blocks={n: BlockState(b.pos.copy(), b.quat.copy(), b.contacts)
                                   for n, b in state.blocks.items()})
    sc = _Scene(state, rng)
    s = sc.state
    if task == 'open_drawer':
        if s.drawer > 0.035:
            sc.set_drawer(_u(rng, 0.0, 0.03))
        focus = _v(*assets.handle_position('drawer', s.drawer))
    elif task == 'close_drawer':
        if not CLOSE_FROM[0] <= s.drawer <= CLOSE_FROM[1]:
            sc.set_drawer(_u(rng, *CLOSE_FROM))
        focus = _v(assets.DESK_X[0], 0.2, 0.0)
    elif task in ('move_slider_left', 'move_slider_right'):
        left = task.endswith('left')
        if left and s.slider > 0.11:
            s.slider = _u(rng, 0.0, 0.10)
        if not left and s.slider < 0.19:
            s.slider = _u(rng, 0.20, 0.30)
        h = assets.handle_position('slider', s.slider)
        y_end = h[1] + (0.23 if left else -0.23)
        sc.clear((), (((0.50, 0.64), (min(h[1], y_end) - 0.12, max(h[1], y_end) + 0.12)),))
        focus = _v(*h)
    elif task in ('turn_on_led', 'turn_off_led'):
        s.led = 0 if task == 'turn_on_led' else 1
        focus = _v(*assets.handle_position('button', 0.0))
    elif task in ('turn_on_lightbulb', 'turn_off_lightbulb'):
        on = task == 'turn_on_lightbulb'
        if on and s.switch > 0.03:
            s.switch = _u(rng, 0.005, 0.025)
        if not on and s.switch < 0.05:
            s.switch = _u(rng, 0.055, 0.075)
        s.lightbulb = int(s.switch > SWITCH_ON)
        sc.clear((), (((0.40, 0.56), (0.26, 0.55)),))
        focus = _v(*assets.handle_position('switch', s.switch))
    elif task in ('place_in_slider', 'place_in_drawer', 'stack_block'):
        if task == 'place_in_drawer':
            if s.drawer < 0.17:
                sc.set_drawer(_u(rng, 0.17, 0.235))
            sc.evict('drawer', ((0.0, DRAWER_X[1] + 0.08), (-0.1, 0.3)))  # the exposed part
        if task == 'place_in_slider':
            (x0, x1), (y0, y1) = TRAY_SPOT
            sc.evict('slider', ((0.5, 0.9), (y0 - 0.09, y1 + 0.09)))
        need = 2 if task == 'stack_block' else 1
        table = [n for n in BLOCKS if sc.surface[n] == 'table']
        rest = [n for n in BLOCKS if n not in table]
        chosen = [str(n) for n in rng.permutation(table)][:need]
        chosen += [str(n) for n in rng.permutation(rest)][:need - len(chosen)]
        near = {'place_in_drawer': ((0.45, 0.50), (-0.05, 0.25)),
                'place_in_slider': ((0.45, 0.53), (-0.28, -0.02))}.get(task)
        try:
            sc.put(chosen[0], 'table', region=near, clearance=0.115, accept=sc.graspable())
        except Infeasible:  # no room there: anywhere on the desk top
            sc.put(chosen[0], 'table', clearance=0.115, accept=sc.graspable())
        if need == 2:  # the lower block within reach of a short carry
            a = sc.blocks[chosen[0]].pos[:2]
            sc.put(chosen[1], 'table', clearance=0.115, accept=lambda b: np.linalg.norm(
                b.pos[:2] - a) < 0.2 and can_grasp(sc.state, b.pos, b.yaw))
        focus = np.mean([sc.blocks[n].pos for n in chosen], axis=0)
    elif task == 'unstack_block':
        bottom, top = [str(n) for n in rng.permutation(BLOCKS)[:2]]
        sc.put(bottom, 'table', region=((0.46, 0.56), (-0.2, 0.2)), clearance=0.13,
               accept=sc.graspable(dz=assets.BLOCK_SIZE))
        b = sc.blocks[bottom]
        pos = b.pos + _v(_u(rng, -0.004, 0.004), _u(rng, -0.004, 0.004), assets.BLOCK_SIZE + DROP)
        sc.surface[top] = 'stacked'
        sc.blocks[top] = BlockState(pos, _quat(b.yaw + _u(rng, -0.3, 0.3)), frozenset({bottom}))
        sc.blocks[bottom] = replace(b, contacts=frozenset({'table', top}))
        focus = pos
    elif task == 'push_into_drawer':
        if s.drawer < 0.16:
            sc.set_drawer(_u(rng, 0.16, 0.235))
        name = str(rng.choice(BLOCKS))
        y = _u(rng, *DRAWER_PUSH_Y)
        sc.evict('drawer', ((0.0, assets.DESK_X[0]), (y - 0.10, y + 0.10)))  # where it will land
        sc.blocks.pop(name, None)
        sc.put(name, 'table', region=((0.435, 0.50), (y, y)), clearance=0.0, accept=lambda b: push_fits(
            sc.state, *drawer_push_line(b, 0.0, gap=0.02), 0.0, 0.012))
        sc.clear((name,), (((assets.DESK_X[0] - 0.1, 0.63), (y - 0.11, y + 0.11)),))
        focus = sc.blocks[name].pos
    else:
        kind, name = task.split('_')[:2]
        surface = task.rsplit('_', 1)[1] if kind == 'lift' else 'table'
        if kind == 'lift' and surface == 'drawer':
            if s.drawer < 0.18:
                sc.set_drawer(_u(rng, 0.18, 0.235))
            x_lo = max(assets.DESK_X[0] - s.drawer + 0.035, DRAWER_X[0])
            sc.evict('drawer', ((0.0, DRAWER_X[1] + 0.11), (-0.1, 0.3)), keep=(name,))
            sc.put(name, 'drawer', region=((x_lo, DRAWER_X[1]), DRAWER_Y), clearance=0.11,
                   accept=sc.graspable(dz=DRAWER_GRASP_DZ[0]))
        elif kind == 'lift' and surface == 'slider':
            sc.put(name, 'slider', clearance=0.0, accept=sc.graspable())
            y = sc.blocks[name].pos[1]
            sc.evict('slider', ((0.5, 0.9), (y - 0.13, y + 0.13)), keep=(name,))
        elif kind == 'push':
            sign = 1 if task.endswith('left') else -1
            region = ((0.46, 0.56), (-0.25, 0.09) if sign > 0 else (-0.09, 0.25))
            for n in BLOCKS:  # the others out of the way first
                if n != name and sc.surface[n] == 'table':
                    sc.blocks.pop(n)
            sc.put(name, 'table', region=region, clearance=0.0, accept=_pushable(s, sign))
            xy = sc.blocks[name].pos[:2]
            lane = ((xy[0] - 0.09, xy[0] + 0.09),
                    (xy[1] - 0.11, xy[1] + 0.26) if sign > 0 else (xy[1] - 0.26, xy[1] + 0.11))
            for n in BLOCKS:
                if n != name and sc.surface[n] == 'table':
                    sc.put(n, 'table', keepout=(_grow(lane, HALF),))
        elif kind == 'rotate':
            sign = 1 if task.endswith('left') else -1
            sc.put(name, 'table', clearance=0.12,
                   accept=sc.graspable(sweep=_turn_sweep(sign * math.radians(105)), up=0.014))
        else:  # lift from the table
            sc.put(name, 'table', clearance=0.12, accept=sc.graspable())
        focus = sc.blocks[name].pos.copy()
    out = sc.scene()
    pushes = tasks.get(task).closed_hand
    gripper = (CLOSED if pushes and rng.random() < 0.5  # as a push before left it
               else OPEN if rng.random() < 0.8 else _u(rng, 0.03, OPEN))
    out = replace(out, arm=start_arm(rng, focus, out, gripper), gripper=gripper)
    out.validate()
    return out


def start_arm(rng, focus: np.ndarray, state: SceneState, width: float = OPEN) -> list:
    """Arm joints with the hand a little away from `focus`, above the desk, pointing down, clear
    of the desk's parts and of the blocks."""
    (x0, x1), (y0, y1), (z0, z1) = START_BOX
    for _ in range(40):
        a, r = _u(rng, -math.pi, math.pi), _u(rng, 0.02, 0.10)
        pos = _v(np.clip(focus[0] + r * math.cos(a), x0, x1),
                 np.clip(focus[1] + r * math.sin(a), y0, y1),
                 np.clip(max(focus[2], 0.0) + _u(rng, 0.05, 0.14), z0, z1))
        yaw = _u(rng, -0.4, 0.4)
        if hand_hits(state, pos, yaw, width, margin=0.01) or any(
                np.linalg.norm(b.pos[:2] - pos[:2]) < 0.12 and b.pos[2] + HALF > pos[2] - TIP - 0.02
                for b in state.blocks.values()):
            continue
        q = kinematics().solve(pos, yaw)
        if q is not None:
            return [float(v) for v in q]
    return [float(v) for v in fr3.HOME]


class _Kinematics:
    """A private, physics-free PyBullet copy of the FR3 stand-in for inverse kinematics."""

    def __init__(self):
        import pybullet as pb
        self.pb = pb
        self.client = pb.connect(pb.DIRECT)
        self.robot = pb.loadURDF(str(assets.fr3_urdf()), useFixedBase=True,
                                 physicsClientId=self.client)
        links, joints = {}, {}
        for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=self.client)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        self.arm = [joints[n] for n in fr3.ARM_JOINTS]
        self.tcp_link = links['fr3_hand_tcp']
        n = sum(pb.getJointInfo(self.robot, j, physicsClientId=self.client)[2] != pb.JOINT_FIXED
                for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client)))
        self.lower = np.concatenate([fr3.JOINT_LOWER, np.zeros(n - 7)])
        self.upper = np.concatenate([fr3.JOINT_UPPER, np.full(n - 7, 0.04)])
        self.rest = np.concatenate([fr3.HOME, np.full(n - 7, 0.04)])

    def tcp_pose(self, q) -> tuple:
        """The TCP position (3,) and quaternion (4,) at arm joints `q`."""
        pb, c = self.pb, self.client
        for j, v in zip(self.arm, q):
            pb.resetJointState(self.robot, j, v, physicsClientId=c)
        s = pb.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True,
                            physicsClientId=c)
        return np.array(s[4]), np.array(s[5])

    def solve(self, pos: np.ndarray, yaw: float) -> np.ndarray | None:
        pb, c = self.pb, self.client
        quat = tcp_quat(yaw)
        for j, v in zip(self.arm, fr3.HOME):
            pb.resetJointState(self.robot, j, v, physicsClientId=c)
        q = None
        for _ in range(4):
            q = np.array(pb.calculateInverseKinematics(
                self.robot, self.tcp_link, pos.tolist(), quat.tolist(), lowerLimits=self.lower.tolist(),
                upperLimits=self.upper.tolist(), jointRanges=(self.upper - self.lower).tolist(),
                restPoses=self.rest.tolist(), maxNumIterations=100, residualThreshold=1e-6,
                physicsClientId=c)[:7])
            for j, v in zip(self.arm, q):
                pb.resetJointState(self.robot, j, v, physicsClientId=c)
        s = pb.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True, physicsClientId=c)
        margin = 0.15
        if (np.linalg.norm(np.array(s[4]) - pos) > 0.01
                or np.any(q < fr3.JOINT_LOWER + margin) or np.any(q > fr3.JOINT_UPPER - margin)):
            return None
        return q


_KIN = None


def start_pose(state: SceneState) -> tuple:
    """(TCP position, yaw) of the hand in a scene (the arm's home pose if the scene does not say)."""
    pos, quat = kinematics().tcp_pose(fr3.HOME if state.arm is None else state.arm)
    return pos, tcp_yaw(quat)


def start_tcp(state: SceneState) -> np.ndarray:
    """Where the hand is in a scene (the arm's home pose if the scene does not say)."""
    return start_pose(state)[0]


def nearest(state: SceneState, names: list) -> list:
    """`names` sorted by distance from the hand: a person takes the block nearest to hand."""
    tcp = start_tcp(state)
    return sorted(names, key=lambda n: float(np.linalg.norm(state.blocks[n].pos[:2] - tcp[:2])))


def kinematics() -> _Kinematics:
    global _KIN
    if _KIN is None:
        _KIN = _Kinematics()
    return _KIN
