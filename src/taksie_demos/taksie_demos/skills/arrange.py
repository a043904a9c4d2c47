"""A start scene for a task: the joint that must move has room, the block to handle lies where the
hand can reach it, the other blocks are out of the way, the arm near the task (as where a previous
task of a long play session ended) or, for a `far` start, anywhere over the desk or at home (where a
long-horizon chain starts its first task, or a task of another part of the desk ended); and the
arm's kinematics for it. A `chain` start arranges nothing: the random scene as the sim drew it, the
arm at home, as `evaluate`'s chains start.
"""

import math
from dataclasses import dataclass, field, replace

import numpy as np

from taksie_common import fr3, tasks
from taksie_common.scene_state import BLOCKS, SWITCH_ON, BlockState, SceneState
from taksie_sim_bridge import assets

from .articulated import CLOSE_FROM
from .blocks import DRAWER_GRASP_DZ, drawer_push_line, push_block_line, push_fits, turn_sweep
from .desk import (CLOSED, DRAWER_PUSH_Y, DRAWER_X, DRAWER_Y, DRAWER_Z, DROP, HALF, OPEN, START_BOX,
                   TABLE_REGION, TABLE_Z, TIP, TRAY_SPOT, TRAY_Z, can_grasp, hand_hits, uniform, vec)
from .reach import kinematics
from .scene import in_box, level, where


class Infeasible(ValueError):
    """The scene cannot be arranged for the task."""

def _quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def _rest(pos, yaw: float, surface: str) -> BlockState:
    z = {'table': TABLE_Z, 'slider': TRAY_Z, 'drawer': DRAWER_Z}[surface] + DROP
    return BlockState(vec(pos[0], pos[1], z), _quat(yaw), frozenset({surface}))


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
                if n != name and b is not None and level(self.surface[n]) == surface]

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
            xy = vec(uniform(self.rng, x0, x1), uniform(self.rng, y0, y1))
            a = uniform(self.rng, -math.pi, math.pi) if yaw is None else yaw
            if any(in_box(xy, box) for box in keepout):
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
            if any(in_box(b.pos[:2], box) for box in grown):
                self.put(n, 'table', keepout=grown)

    def evict(self, surface: str, box: tuple, keep: tuple = ()) -> None:
        """Moves the blocks on `surface` within the xy box to free spots on the desk top."""
        for n in BLOCKS:
            b = self.blocks.get(n)
            if b is not None and n not in keep and self.surface[n] == surface and in_box(b.pos[:2], box):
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


def _drawer(sc: _Scene, task: str, rng) -> np.ndarray:
    s = sc.state
    if task == 'open_drawer':
        if s.drawer > 0.035:
            sc.set_drawer(uniform(rng, 0.0, 0.03))
        return vec(*assets.handle_position('drawer', s.drawer))
    if not CLOSE_FROM[0] <= s.drawer <= CLOSE_FROM[1]:
        sc.set_drawer(uniform(rng, *CLOSE_FROM))
    return vec(assets.DESK_X[0], 0.2, 0.0)


def _slider(sc: _Scene, task: str, rng) -> np.ndarray:
    s, left = sc.state, task.endswith('left')
    if left and s.slider > 0.11:
        s.slider = uniform(rng, 0.0, 0.10)
    if not left and s.slider < 0.19:
        s.slider = uniform(rng, 0.20, 0.30)
    h = assets.handle_position('slider', s.slider)
    y_end = h[1] + (0.23 if left else -0.23)
    sc.clear((), (((0.50, 0.64), (min(h[1], y_end) - 0.12, max(h[1], y_end) + 0.12)),))
    return vec(*h)


def _led(sc: _Scene, task: str, rng) -> np.ndarray:
    sc.state.led = 0 if task == 'turn_on_led' else 1
    return vec(*assets.handle_position('button', 0.0))


def _lightbulb(sc: _Scene, task: str, rng) -> np.ndarray:
    s, on = sc.state, task == 'turn_on_lightbulb'
    if on and s.switch > 0.03:
        s.switch = uniform(rng, 0.005, 0.025)
    if not on and s.switch < 0.05:
        s.switch = uniform(rng, 0.055, 0.075)
    s.lightbulb = int(s.switch > SWITCH_ON)
    sc.clear((), (((0.40, 0.56), (0.26, 0.55)),))
    return vec(*assets.handle_position('switch', s.switch))


def _place(sc: _Scene, task: str, rng) -> np.ndarray:
    """place_in_slider, place_in_drawer, stack_block: the block(s) to carry on the desk top."""
    if task == 'place_in_drawer':
        if sc.state.drawer < 0.17:
            sc.set_drawer(uniform(rng, 0.17, 0.235))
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
    return np.mean([sc.blocks[n].pos for n in chosen], axis=0)


def _unstack(sc: _Scene, task: str, rng) -> np.ndarray:
    bottom, top = [str(n) for n in rng.permutation(BLOCKS)[:2]]
    sc.put(bottom, 'table', region=((0.46, 0.56), (-0.2, 0.2)), clearance=0.13,
           accept=sc.graspable(dz=assets.BLOCK_SIZE))
    b = sc.blocks[bottom]
    pos = b.pos + vec(uniform(rng, -0.004, 0.004), uniform(rng, -0.004, 0.004), assets.BLOCK_SIZE + DROP)
    sc.surface[top] = 'stacked'
    sc.blocks[top] = BlockState(pos, _quat(b.yaw + uniform(rng, -0.3, 0.3)), frozenset({bottom}))
    sc.blocks[bottom] = replace(b, contacts=frozenset({'table', top}))
    return pos


def _push_into_drawer(sc: _Scene, task: str, rng) -> np.ndarray:
    if sc.state.drawer < 0.16:
        sc.set_drawer(uniform(rng, 0.16, 0.235))
    name = str(rng.choice(BLOCKS))
    y = uniform(rng, *DRAWER_PUSH_Y)
    sc.evict('drawer', ((0.0, assets.DESK_X[0]), (y - 0.10, y + 0.10)))  # where it will land
    sc.blocks.pop(name, None)
    sc.put(name, 'table', region=((0.435, 0.50), (y, y)), clearance=0.0, accept=lambda b: push_fits(
        sc.state, *drawer_push_line(b, 0.0, gap=0.02), 0.0, 0.012))
    sc.clear((name,), (((assets.DESK_X[0] - 0.1, 0.63), (y - 0.11, y + 0.11)),))
    return sc.blocks[name].pos


def _push(sc: _Scene, name: str, sign: int) -> None:
    """The block in the middle of the desk with a free lane on the side it goes to."""
    region = ((0.46, 0.56), (-0.25, 0.09) if sign > 0 else (-0.09, 0.25))
    for n in BLOCKS:  # the others out of the way first
        if n != name and sc.surface[n] == 'table':
            sc.blocks.pop(n)
    sc.put(name, 'table', region=region, clearance=0.0, accept=_pushable(sc.state, sign))
    xy = sc.blocks[name].pos[:2]
    lane = ((xy[0] - 0.09, xy[0] + 0.09),
            (xy[1] - 0.11, xy[1] + 0.26) if sign > 0 else (xy[1] - 0.26, xy[1] + 0.11))
    for n in BLOCKS:
        if n != name and sc.surface[n] == 'table':
            sc.put(n, 'table', keepout=(_grow(lane, HALF),))


def _block(sc: _Scene, task: str, rng) -> np.ndarray:
    """lift_<block>_<surface>, push_<block>_<side>, rotate_<block>_<side>."""
    s = sc.state
    kind, name = task.split('_')[:2]
    surface = task.rsplit('_', 1)[1] if kind == 'lift' else 'table'
    sign = 1 if task.endswith('left') else -1
    if kind == 'lift' and surface == 'drawer':
        if s.drawer < 0.18:
            sc.set_drawer(uniform(rng, 0.18, 0.235))
        x_lo = max(assets.DESK_X[0] - s.drawer + 0.035, DRAWER_X[0])
        sc.evict('drawer', ((0.0, DRAWER_X[1] + 0.11), (-0.1, 0.3)), keep=(name,))
        sc.put(name, 'drawer', region=((x_lo, DRAWER_X[1]), DRAWER_Y), clearance=0.11,
               accept=sc.graspable(dz=DRAWER_GRASP_DZ[0]))
    elif kind == 'lift' and surface == 'slider':
        sc.put(name, 'slider', clearance=0.0, accept=sc.graspable())
        y = sc.blocks[name].pos[1]
        sc.evict('slider', ((0.5, 0.9), (y - 0.13, y + 0.13)), keep=(name,))
    elif kind == 'push':
        _push(sc, name, sign)
    elif kind == 'rotate':
        sc.put(name, 'table', clearance=0.12,
               accept=sc.graspable(sweep=turn_sweep(sign * math.radians(105)), up=0.014))
    else:  # lift from the table
        sc.put(name, 'table', clearance=0.12, accept=sc.graspable())
    return sc.blocks[name].pos.copy()


# task -> its arranger (which returns the point the arm starts near); the other tasks are _block's
ARRANGERS = {'open_drawer': _drawer, 'close_drawer': _drawer,
             'move_slider_left': _slider, 'move_slider_right': _slider,
             'turn_on_led': _led, 'turn_off_led': _led,
             'turn_on_lightbulb': _lightbulb, 'turn_off_lightbulb': _lightbulb,
             'place_in_slider': _place, 'place_in_drawer': _place, 'stack_block': _place,
             'unstack_block': _unstack, 'push_into_drawer': _push_into_drawer}


# the arm near the task, anywhere over the desk or at home, at home; or the scene as drawn, arm at home
START_KINDS = ('near', 'far', 'home', 'chain')
HOME_SHARE = 0.25  # of the far starts, at fr3.HOME (a chain's first task starts there)


def check_start(start: str) -> None:
    """Raises ValueError naming the kinds unless ``start`` is one of :data:`START_KINDS`."""
    if start not in START_KINDS:
        raise ValueError(f'start must be one of {", ".join(START_KINDS)}, not {start!r}')


def arrange_scene(task: str, state: SceneState, rng, start: str = 'near') -> SceneState:
    """A start scene for `task` made from `state` (raises Infeasible). A `far` start draws the arm
    after everything a `near` one draws, so both share the scene; a `home` start puts the arm at
    fr3.HOME with the hand open, as a chain starts; a `chain` start keeps `state` as it is (blocks
    anywhere, others in the way, the hand open at home: a chain's first task), where the caller checks
    the task's precondition; the place tasks, which start with a block grasped near it, always start
    near."""
    check_start(start)
    state = replace(state, blocks={n: BlockState(b.pos.copy(), b.quat.copy(), b.contacts)
                                   for n, b in state.blocks.items()})
    if start == 'chain' and not tasks.get(task).starts_holding:
        out = replace(state, arm=[float(v) for v in fr3.HOME], gripper=OPEN)
        out.validate()
        return out
    sc = _Scene(state, rng)
    focus = ARRANGERS.get(task, _block)(sc, task, rng)
    out = sc.scene()
    pushes = tasks.get(task).closed_hand
    gripper = (CLOSED if pushes and rng.random() < 0.5  # as a push before left it
               else OPEN if rng.random() < 0.8 else uniform(rng, 0.03, OPEN))
    out = replace(out, arm=start_arm(rng, focus, out, gripper), gripper=gripper)
    if start == 'far' and not tasks.get(task).starts_holding:
        out = replace(out, arm=far_arm(rng, out, gripper))
    if start == 'home' and not tasks.get(task).starts_holding:
        out = replace(out, arm=[float(v) for v in fr3.HOME], gripper=OPEN)
    out.validate()
    return out


def far_arm(rng, state: SceneState, width: float) -> list:
    """Arm joints at home, or with the hand over a random point of the desk (as near it as a
    near start is to its task), wherever the task is."""
    if rng.random() < HOME_SHARE:
        return [float(v) for v in fr3.HOME]
    (x0, x1), (y0, y1), _ = START_BOX
    return start_arm(rng, vec(uniform(rng, x0, x1), uniform(rng, y0, y1), 0.0), state, width)


def start_arm(rng, focus: np.ndarray, state: SceneState, width: float = OPEN) -> list:
    """Arm joints with the hand a little away from `focus`, above the desk, pointing down, clear
    of the desk's parts and of the blocks."""
    (x0, x1), (y0, y1), (z0, z1) = START_BOX
    for _ in range(40):
        a, r = uniform(rng, -math.pi, math.pi), uniform(rng, 0.02, 0.10)
        pos = vec(np.clip(focus[0] + r * math.cos(a), x0, x1),
                 np.clip(focus[1] + r * math.sin(a), y0, y1),
                 np.clip(max(focus[2], 0.0) + uniform(rng, 0.05, 0.14), z0, z1))
        yaw = uniform(rng, -0.4, 0.4)
        if hand_hits(state, pos, yaw, width, margin=0.01) or any(
                np.linalg.norm(b.pos[:2] - pos[:2]) < 0.12 and b.pos[2] + HALF > pos[2] - TIP - 0.02
                for b in state.blocks.values()):
            continue
        q = kinematics().solve(pos, yaw)
        if q is not None:
            return [float(v) for v in q]
    return [float(v) for v in fr3.HOME]
