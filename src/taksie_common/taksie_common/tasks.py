"""The task catalogue: CALVIN's 34 tasks with their instructions, antonyms and success detectors.

A detector judges success from the scene state at the start of the task and now, as CALVIN's do
(`calvin_env` thresholds: drawer 0.12 m, slider 0.15 m, block push 0.1 m, lift 0.05 m,
rotation 60 deg). The antonym instruction is the generator's negative prompt (empty when the task
has no opposite). A precondition says whether the task makes sense from a scene state, which the
long-horizon chain sampler needs. A progress measure says how far the detector's quantity moved
toward its threshold (0 none, 1 there), so that a failed rollout shows how near it came.
"""

import math
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .scene_state import BLOCKS, DRAWER_RANGE, SLIDER_RANGE, SWITCH_ON, SceneState

DRAWER_MOVE = 0.12
SLIDER_MOVE = 0.15
PUSH_MOVE = 0.10
LIFT_HEIGHT = 0.05
ROTATE_MIN, ROTATE_MAX = math.radians(60), math.radians(180)
TILT_MAX = math.radians(30)
ROTATE_MAX_SHIFT = 0.10
STACK_DZ = 0.02  # the top block's centre is at least this much above the lower one's

Detector = Callable[[SceneState, SceneState], bool]
Precondition = Callable[[SceneState], bool]
Progress = Callable[[SceneState, SceneState], float]


@dataclass(frozen=True)
class Task:
    name: str
    category: str
    instruction: str
    antonym: str | None  # name of the opposite task, or None
    success: Detector
    precondition: Precondition
    measure: Progress | None = None  # the detector's quantity toward its threshold; None: success only
    # The task starts with a block in the hand (its precondition); every harness sets it up by
    # grasping the block before the task starts, as the demonstrator did before recording.
    starts_holding: bool = False
    # Done with the fingers closed: pressing, switching, pushing (the demonstrator closes them first).
    closed_hand: bool = False

    def progress(self, start: SceneState, now: SceneState) -> float:
        """How far the scene moved from ``start`` toward success, in [0, 1] (1 on success)."""
        if self.success(start, now):
            return 1.0
        if self.measure is None:
            return 0.0
        return float(min(max(self.measure(start, now), 0.0), 1.0))

    @property
    def negative_prompt(self) -> str:
        return TASKS[self.antonym].instruction if self.antonym else ''


class UnknownTaskError(KeyError):
    def __str__(self) -> str:
        return f'unknown task {self.args[0]!r}; known tasks: {", ".join(sorted(TASKS))}'


def episode_seed(base: int, task: str, index: int) -> int:
    """A stable seed per (base seed, task, demo index), independent of job order."""
    return zlib.crc32(f'{base}/{task}/{index}'.encode()) & 0x7FFFFFFF


def get(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError as err:
        raise UnknownTaskError(name) from err


# --- helpers on block states -------------------------------------------------------------------

def _on(state: SceneState, block: str, surface: str) -> bool:
    return block in state.blocks and surface in state.blocks[block].contacts


def _held(state: SceneState, block: str) -> bool:
    """In the hand and touching nothing else: lifted."""
    return block in state.blocks and state.blocks[block].contacts == frozenset({'robot'})


def _stacked_pairs(state: SceneState) -> set:
    """(top, bottom) pairs of blocks resting on one another, not held by the robot."""
    pairs = set()
    for top in BLOCKS:
        for bottom in BLOCKS:
            if top == bottom or top not in state.blocks or bottom not in state.blocks:
                continue
            t, b = state.blocks[top], state.blocks[bottom]
            if bottom in t.contacts and 'robot' not in t.contacts and t.pos[2] > b.pos[2] + STACK_DZ:
                pairs.add((top, bottom))
    return pairs


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def relative_rpy(start_quat: np.ndarray, now_quat: np.ndarray) -> tuple:
    """Roll, pitch, yaw of the rotation from the start orientation to now, in the world frame."""
    r = _quat_to_matrix(now_quat) @ _quat_to_matrix(start_quat).T
    yaw = math.atan2(r[1, 0], r[0, 0])
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    roll = math.atan2(r[2, 1], r[2, 2])
    return roll, pitch, yaw


# --- detectors ---------------------------------------------------------------------------------

def _joint_moved(key: str, threshold: float) -> Detector:
    if threshold > 0:
        return lambda s, n: getattr(n, key) - getattr(s, key) > threshold
    return lambda s, n: getattr(n, key) - getattr(s, key) < threshold


def _toggled(key: str, to: int) -> Detector:
    return lambda s, n: getattr(s, key) == 1 - to and getattr(n, key) == to


def _rotated(block: str, sign: int) -> Detector:
    def success(s: SceneState, n: SceneState) -> bool:
        if block not in s.blocks or block not in n.blocks:
            return False
        roll, pitch, yaw = relative_rpy(s.blocks[block].quat, n.blocks[block].quat)
        shift = np.linalg.norm(n.blocks[block].pos - s.blocks[block].pos)
        return bool(ROTATE_MIN < sign * yaw < ROTATE_MAX and abs(roll) < TILT_MAX
                    and abs(pitch) < TILT_MAX and shift <= ROTATE_MAX_SHIFT)
    return success


def _pushed(block: str, sign: int) -> Detector:
    def success(s: SceneState, n: SceneState) -> bool:
        if not (_on(s, block, 'table') and _on(n, block, 'table')):
            return False
        return bool(sign * (n.blocks[block].pos[1] - s.blocks[block].pos[1]) > PUSH_MOVE)
    return success


def _lifted(block: str, surface: str) -> Detector:
    def success(s: SceneState, n: SceneState) -> bool:
        return bool(_on(s, block, surface) and _held(n, block)
                    and n.blocks[block].pos[2] - s.blocks[block].pos[2] > LIFT_HEIGHT)
    return success


def _placed(surface: str) -> Detector:
    def success(s: SceneState, n: SceneState) -> bool:
        return any(_held(s, b) and _on(n, b, surface) and not _on(n, b, 'robot') for b in BLOCKS)
    return success


def _pushed_into_drawer(s: SceneState, n: SceneState) -> bool:
    return any(_on(s, b, 'table') and _on(n, b, 'drawer') and not _on(n, b, 'robot')
               for b in BLOCKS)


def _stacked(s: SceneState, n: SceneState) -> bool:
    return bool(_stacked_pairs(n) - _stacked_pairs(s))


def _unstacked(s: SceneState, n: SceneState) -> bool:
    """The top block of a stack now rests on the table, off the block it was on."""
    for top, bottom in _stacked_pairs(s):
        t = n.blocks.get(top)
        if t is not None and bottom not in t.contacts and 'robot' not in t.contacts \
                and 'table' in t.contacts:
            return True
    return False


# --- progress toward the thresholds -----------------------------------------------------------

def _joint_progress(key: str, threshold: float) -> Progress:
    return lambda s, n: (getattr(n, key) - getattr(s, key)) / threshold


def _switch_progress(to: int) -> Progress:
    """The lightbulb's switch toward the position where the bulb changes."""
    def progress(s: SceneState, n: SceneState) -> float:
        need = SWITCH_ON - s.switch if to else s.switch - SWITCH_ON
        moved = n.switch - s.switch if to else s.switch - n.switch
        return moved / max(need, 1e-3)
    return progress


def _rotate_progress(block: str, sign: int) -> Progress:
    def progress(s: SceneState, n: SceneState) -> float:
        if block not in s.blocks or block not in n.blocks:
            return 0.0
        return sign * relative_rpy(s.blocks[block].quat, n.blocks[block].quat)[2] / ROTATE_MIN
    return progress


def _push_progress(block: str, sign: int) -> Progress:
    def progress(s: SceneState, n: SceneState) -> float:
        if block not in s.blocks or block not in n.blocks:
            return 0.0
        return sign * (n.blocks[block].pos[1] - s.blocks[block].pos[1]) / PUSH_MOVE
    return progress


def _lift_progress(block: str) -> Progress:
    """Half for the block in the hand, the rest for its height."""
    def progress(s: SceneState, n: SceneState) -> float:
        if block not in s.blocks or not _held(n, block):
            return 0.0
        return 0.5 + 0.5 * (n.blocks[block].pos[2] - s.blocks[block].pos[2]) / LIFT_HEIGHT
    return progress


# --- preconditions -----------------------------------------------------------------------------

def _always(_: SceneState) -> bool:
    return True


def _room(key: str, delta: float, bounds: tuple) -> Precondition:
    if delta > 0:
        return lambda s: getattr(s, key) + delta <= bounds[1] + 1e-3
    return lambda s: getattr(s, key) + delta >= bounds[0] - 1e-3


def _state_is(key: str, value: int) -> Precondition:
    return lambda s: getattr(s, key) == value


def _free_on(block: str, surface: str) -> Precondition:
    return lambda s: (_on(s, block, surface) and 'robot' not in s.blocks[block].contacts
                      and not any(t for t, b in _stacked_pairs(s) if b == block))


def _any_held(s: SceneState) -> bool:
    return any(_held(s, b) for b in BLOCKS)


def _drawer_open(s: SceneState) -> bool:
    return s.drawer >= DRAWER_MOVE


# --- the catalogue -----------------------------------------------------------------------------

def _build() -> dict:
    tasks = [
        Task('open_drawer', 'drawer', 'open the drawer', 'close_drawer',
             _joint_moved('drawer', DRAWER_MOVE), _room('drawer', DRAWER_MOVE, DRAWER_RANGE),
             _joint_progress('drawer', DRAWER_MOVE)),
        Task('close_drawer', 'drawer', 'close the drawer', 'open_drawer',
             _joint_moved('drawer', -DRAWER_MOVE), _room('drawer', -DRAWER_MOVE, DRAWER_RANGE),
             _joint_progress('drawer', -DRAWER_MOVE), closed_hand=True),
        Task('move_slider_left', 'slider', 'move the sliding door to the left', 'move_slider_right',
             _joint_moved('slider', SLIDER_MOVE), _room('slider', SLIDER_MOVE, SLIDER_RANGE),
             _joint_progress('slider', SLIDER_MOVE)),
        Task('move_slider_right', 'slider', 'move the sliding door to the right', 'move_slider_left',
             _joint_moved('slider', -SLIDER_MOVE), _room('slider', -SLIDER_MOVE, SLIDER_RANGE),
             _joint_progress('slider', -SLIDER_MOVE)),
        Task('turn_on_led', 'led', 'press the button to turn on the led', 'turn_off_led',
             _toggled('led', 1), _state_is('led', 0), closed_hand=True),
        Task('turn_off_led', 'led', 'press the button to turn off the led', 'turn_on_led',
             _toggled('led', 0), _state_is('led', 1), closed_hand=True),
        Task('turn_on_lightbulb', 'lightbulb', 'move the switch to turn on the light bulb',
             'turn_off_lightbulb', _toggled('lightbulb', 1), _state_is('lightbulb', 0), _switch_progress(1),
             closed_hand=True),
        Task('turn_off_lightbulb', 'lightbulb', 'move the switch to turn off the light bulb',
             'turn_on_lightbulb', _toggled('lightbulb', 0), _state_is('lightbulb', 1), _switch_progress(0),
             closed_hand=True),
        Task('place_in_slider', 'place', 'put the grasped block into the sliding cabinet', None,
             _placed('slider'), _any_held, starts_holding=True),
        Task('place_in_drawer', 'place', 'put the grasped block into the drawer', None,
             _placed('drawer'), lambda s: _any_held(s) and _drawer_open(s), starts_holding=True),
        Task('push_into_drawer', 'push_into_drawer', 'push the block into the drawer', None,
             _pushed_into_drawer,
             lambda s: _drawer_open(s) and any(_free_on(b, 'table')(s) for b in BLOCKS), closed_hand=True),
        Task('stack_block', 'stack', 'stack the blocks on top of each other', 'unstack_block',
             _stacked, lambda s: not _stacked_pairs(s)),
        Task('unstack_block', 'stack', 'take the top block off the stack', 'stack_block',
             _unstacked, lambda s: bool(_stacked_pairs(s))),
    ]
    for block in BLOCKS:
        for side, sign, other in (('left', 1, 'right'), ('right', -1, 'left')):
            tasks.append(Task(f'rotate_{block}_block_{side}', 'rotate',
                              f'rotate the {block} block to the {side}',
                              f'rotate_{block}_block_{other}', _rotated(block, sign),
                              _free_on(block, 'table'), _rotate_progress(block, sign)))
            tasks.append(Task(f'push_{block}_block_{side}', 'push',
                              f'push the {block} block to the {side}',
                              f'push_{block}_block_{other}', _pushed(block, sign),
                              _free_on(block, 'table'), _push_progress(block, sign), closed_hand=True))
        for surface, where in (('table', 'table'), ('slider', 'sliding cabinet'),
                               ('drawer', 'drawer')):
            tasks.append(Task(f'lift_{block}_block_{surface}', 'lift',
                              f'lift the {block} block from the {where}', None,
                              _lifted(block, surface), _free_on(block, surface), _lift_progress(block)))
    return {t.name: t for t in tasks}


TASKS = _build()
