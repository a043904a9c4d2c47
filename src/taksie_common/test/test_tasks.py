"""The task catalogue and its success detectors, on hand-built scene states (no physics).

Every task gets a start state that meets its precondition, a "now" state in which the task
happened (success) and some in which it did not (too little, wrong way, still in the hand, ...),
plus a state in which the task's precondition does not hold.
"""

import json
import math
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from taksie_common import tasks
from taksie_common.scene_state import BLOCKS, BlockState, SceneState, SceneStateError
from taksie_common.tasks import TASKS, UnknownTaskError

HALF = 0.0225  # half a block edge: a block resting on the desk top has its centre this high
TRAY_Z = 0.015 + HALF
DRAWER_Z = -0.155 + HALF
HOME_Y = {'red': -0.15, 'blue': 0.0, 'pink': 0.15}


# --- builders --------------------------------------------------------------------------------

def quat(yaw: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """x, y, z, w of a yaw about z after a roll about x (world frame: R = Rz(yaw) Rx(roll))."""
    cy, sy, cr, sr = math.cos(yaw / 2), math.sin(yaw / 2), math.cos(roll / 2), math.sin(roll / 2)
    return np.array([cy * sr, sy * sr, sy * cr, cy * cr])


def block(x=0.5, y=0.0, z=HALF, yaw=0.0, contacts=('table',), roll=0.0) -> BlockState:
    return BlockState(np.array([x, y, z], dtype=float), quat(yaw, roll), frozenset(contacts))


def scene(**fields) -> SceneState:
    """Drawer and door shut, lights off, the three blocks apart on the table; `fields` override."""
    state = SceneState(drawer=0.0, slider=0.0, switch=0.01, led=0, lightbulb=0,
                       blocks={n: block(y=y) for n, y in HOME_Y.items()})
    return replace(state, **fields)


def moved(state: SceneState, name: str, **changes) -> SceneState:
    """`state` with block `name` rebuilt from its current pose and `changes` (x, y, z, yaw, ...)."""
    b = state.blocks[name]
    args = dict(x=b.pos[0], y=b.pos[1], z=b.pos[2], yaw=b.yaw, contacts=tuple(b.contacts))
    args.update(changes)
    return replace(state, blocks={**state.blocks, name: block(**args)})


def held(state: SceneState, name: str, z: float = 0.15) -> SceneState:
    return moved(state, name, z=z, contacts=('robot',))


def stacked(state: SceneState, top: str, bottom: str, **top_changes) -> SceneState:
    """`top` resting on `bottom` (contacts both ways)."""
    b = state.blocks[bottom]
    state = moved(state, bottom, contacts=tuple(b.contacts | {top}))
    changes = dict(x=b.pos[0], y=b.pos[1], z=b.pos[2] + 2 * HALF, contacts=(bottom,))
    changes.update(top_changes)
    return moved(state, top, **changes)


@dataclass
class Case:
    start: SceneState
    happened: SceneState
    not_happened: dict  # label -> now state (from `start`), or (start, now), where it did not happen
    unmet: SceneState  # a state in which the task's precondition is false
    extra_happened: dict = field(default_factory=dict)  # label -> (start, now) that also succeed

    def pair(self, label: str) -> tuple:
        value = self.not_happened.get(label, self.extra_happened.get(label))
        return value if isinstance(value, tuple) else (self.start, value)


# --- one case per task -----------------------------------------------------------------------

def _joint_case(key: str, start: float, sign: int, enough: float, little: float, bad: float) -> Case:
    s = scene(**{key: start})
    return Case(s, replace(s, **{key: start + sign * enough}),
                {'too_little': replace(s, **{key: start + sign * little}),
                 'wrong_way': replace(s, **{key: start - sign * 0.02}),
                 'unchanged': s},
                scene(**{key: bad}))


def _lights(key: str, value: int) -> dict:
    """Scene fields for `key` (led or lightbulb) at `value`, the switch agreeing with the bulb."""
    if key == 'lightbulb':
        return {'lightbulb': value, 'switch': 0.06 if value else 0.01}
    return {key: value}


def _toggle_case(key: str, to: int) -> Case:
    other = 'lightbulb' if key == 'led' else 'led'
    s = scene(**_lights(key, 1 - to), **_lights(other, 1 - to))
    return Case(s, replace(s, **_lights(key, to)),
                {'unchanged': s,
                 'the_other_light': replace(s, **_lights(other, to)),
                 'was_already_so': (replace(s, **_lights(key, to)), replace(s, **_lights(key, to)))},
                scene(**_lights(key, to)))


def _push_case(name: str, sign: int) -> Case:
    s = scene()
    y = s.blocks[name].pos[1]
    return Case(s, moved(s, name, y=y + sign * 0.15),
                {'too_little': moved(s, name, y=y + sign * 0.05),
                 'wrong_way': moved(s, name, y=y - sign * 0.15),
                 'along_x_only': moved(s, name, x=0.5 + 0.15),
                 'lifted_not_pushed': held(moved(s, name, y=y + sign * 0.15), name)},
                held(s, name))


def _rotate_case(name: str, sign: int) -> Case:
    s = moved(scene(), name, yaw=0.4)
    return Case(s, moved(s, name, yaw=0.4 + sign * math.pi / 2),
                {'too_little': moved(s, name, yaw=0.4 + sign * math.radians(45)),
                 'wrong_way': moved(s, name, yaw=0.4 - sign * math.pi / 2),
                 'tipped_over': moved(s, name, yaw=0.4 + sign * math.pi / 2, roll=math.radians(50)),
                 'carried_away': moved(s, name, yaw=0.4 + sign * math.pi / 2, y=s.blocks[name].pos[1] + 0.2)},
                stacked(s, next(b for b in BLOCKS if b != name), name),
                # past +-180 deg the yaw wraps: 3.0 -> 3.0 + 90 deg is read as -1.71 rad.
                {'across_the_wrap': (moved(s, name, yaw=3.0 * sign),
                                     moved(s, name, yaw=3.0 * sign + sign * math.pi / 2))})


def _lift_case(name: str, surface: str) -> Case:
    z = {'table': HALF, 'slider': TRAY_Z, 'drawer': DRAWER_Z}[surface]
    s = moved(scene(drawer=0.2 if surface == 'drawer' else 0.0), name, z=z, contacts=(surface,))
    other = {'table': 'slider', 'slider': 'drawer', 'drawer': 'table'}[surface]
    return Case(s, held(s, name, z=z + 0.10),
                {'too_low': held(s, name, z=z + 0.03),
                 'not_in_hand': moved(s, name, z=z + 0.10, contacts=()),
                 'still_on_surface': moved(s, name, z=z + 0.10, contacts=('robot', surface)),
                 'other_block_lifted': held(s, next(b for b in BLOCKS if b != name), z=z + 0.1),
                 'from_elsewhere': (moved(s, name, contacts=(other,)), held(s, name, z=z + 0.10))},
                moved(s, name, contacts=(surface, 'robot')))


def _place_case(surface: str) -> Case:
    drawer = 0.2 if surface == 'drawer' else 0.0
    s = held(scene(drawer=drawer), 'blue')
    z = TRAY_Z if surface == 'slider' else DRAWER_Z
    return Case(s, moved(s, 'blue', z=z, contacts=(surface,)),
                {'still_in_hand': moved(s, 'blue', z=z, contacts=(surface, 'robot')),
                 'on_the_table': moved(s, 'blue', z=HALF, contacts=('table',)),
                 'unchanged': s,
                 'was_not_held': (scene(drawer=drawer),
                                  moved(scene(drawer=drawer), 'blue', z=z, contacts=(surface,)))},
                scene(drawer=drawer))


def _push_into_drawer_case() -> Case:
    s = scene(drawer=0.2)
    inside = moved(s, 'pink', x=0.3, z=DRAWER_Z, contacts=('drawer',))
    return Case(s, inside,
                {'still_touching_robot': moved(s, 'pink', x=0.3, z=DRAWER_Z, contacts=('drawer', 'robot')),
                 'stayed_on_table': moved(s, 'pink', y=0.2),
                 'was_in_drawer_already': (inside, moved(inside, 'pink', y=0.18))},
                scene(drawer=0.0))


def _stack_case() -> Case:
    s = scene()
    beside = moved(moved(s, 'blue', y=-0.15 + 2 * HALF, contacts=('table', 'red')),
                   'red', contacts=('table', 'blue'))
    return Case(s, stacked(s, 'blue', 'red'),
                {'side_by_side': beside,
                 'still_in_hand': stacked(s, 'blue', 'red', contacts=('red', 'robot')),
                 'unchanged': s},
                stacked(s, 'pink', 'red'),
                {'three_high': (s, stacked(stacked(s, 'blue', 'red'), 'pink', 'blue'))})


def _unstack_case() -> Case:
    s = stacked(scene(), 'blue', 'red')
    return Case(s, moved(moved(s, 'blue', y=0.08, z=HALF, contacts=('table',)), 'red',
                         contacts=('table',)),
                {'still_on_top': moved(s, 'blue', yaw=0.3),
                 'in_the_hand': held(s, 'blue'),
                 'in_the_air': moved(s, 'blue', z=0.2, contacts=())},
                scene())


def case(name: str) -> Case:
    joint = {'open_drawer': ('drawer', 0.02, 1, 0.18, 0.08, 0.2),
             'close_drawer': ('drawer', 0.22, -1, 0.18, 0.08, 0.05),
             'move_slider_left': ('slider', 0.02, 1, 0.2, 0.1, 0.25),
             'move_slider_right': ('slider', 0.28, -1, 0.2, 0.1, 0.05)}
    toggle = {'turn_on_led': ('led', 1), 'turn_off_led': ('led', 0),
              'turn_on_lightbulb': ('lightbulb', 1), 'turn_off_lightbulb': ('lightbulb', 0)}
    if name in joint:
        return _joint_case(*joint[name])
    if name in toggle:
        return _toggle_case(*toggle[name])
    if name in ('place_in_slider', 'place_in_drawer'):
        return _place_case(name.rsplit('_', 1)[1])
    if name == 'push_into_drawer':
        return _push_into_drawer_case()
    if name == 'stack_block':
        return _stack_case()
    if name == 'unstack_block':
        return _unstack_case()
    verb, colour, _, where = name.split('_')
    if verb == 'lift':
        return _lift_case(colour, where)
    sign = 1 if where == 'left' else -1
    return (_push_case if verb == 'push' else _rotate_case)(colour, sign)


CASES = {name: case(name) for name in sorted(TASKS)}
NOT_HAPPENED = [(name, label) for name, c in CASES.items() for label in c.not_happened]
EXTRA = [(name, label) for name, c in CASES.items() for label in c.extra_happened]


# --- detectors -------------------------------------------------------------------------------

def test_catalogue_has_the_34_calvin_tasks():
    assert len(TASKS) == 34
    assert all(name == t.name for name, t in TASKS.items())


@pytest.mark.parametrize('name', sorted(TASKS))
def test_start_state_meets_the_precondition(name):
    c = CASES[name]
    assert TASKS[name].precondition(c.start)
    assert not TASKS[name].precondition(c.unmet)


@pytest.mark.parametrize('name', sorted(TASKS))
def test_success_when_the_task_happened(name):
    c = CASES[name]
    assert TASKS[name].success(c.start, c.happened) is True


@pytest.mark.parametrize('name', sorted(TASKS))
def test_no_success_from_the_start_state_itself(name):
    c = CASES[name]
    assert not TASKS[name].success(c.start, c.start)


@pytest.mark.parametrize('name,label', NOT_HAPPENED, ids=[f'{n}-{l}' for n, l in NOT_HAPPENED])
def test_no_success_when_the_task_did_not_happen(name, label):
    start, now = CASES[name].pair(label)
    assert TASKS[name].success(start, now) is False


@pytest.mark.parametrize('name,label', EXTRA, ids=[f'{n}-{l}' for n, l in EXTRA])
def test_success_in_further_ways(name, label):
    start, now = CASES[name].pair(label)
    assert TASKS[name].precondition(start)
    assert TASKS[name].success(start, now) is True


def test_drawer_and_slider_thresholds_are_calvins():
    s = scene()
    assert TASKS['open_drawer'].success(s, replace(s, drawer=0.125))
    assert not TASKS['open_drawer'].success(s, replace(s, drawer=0.115))
    assert TASKS['move_slider_left'].success(s, replace(s, slider=0.155))
    assert not TASKS['move_slider_left'].success(s, replace(s, slider=0.145))


def test_moving_the_top_block_onto_another_block_is_a_stack_not_an_unstack():
    start = stacked(scene(), 'blue', 'red')
    now = stacked(moved(start, 'red', contacts=('table',)), 'blue', 'pink')
    assert TASKS['stack_block'].success(start, now)
    assert not TASKS['unstack_block'].success(start, now)  # it must end on the table


def test_lift_precondition_needs_a_free_block():
    s = stacked(scene(), 'blue', 'red')
    assert not TASKS['lift_red_block_table'].precondition(s)  # blue is on it
    assert not TASKS['lift_blue_block_table'].precondition(s)  # on red, not on the table
    assert TASKS['lift_pink_block_table'].precondition(s)


def test_relative_rpy_of_a_pure_yaw():
    roll, pitch, yaw = tasks.relative_rpy(quat(2.5), quat(2.5 + 1.0))
    assert yaw == pytest.approx(1.0) and abs(roll) < 1e-9 and abs(pitch) < 1e-9
    roll, _, yaw = tasks.relative_rpy(quat(0.0), quat(0.0, roll=0.7))
    assert roll == pytest.approx(0.7) and abs(yaw) < 1e-9


# --- the catalogue's words -------------------------------------------------------------------

def test_every_task_has_an_instruction():
    for t in TASKS.values():
        assert t.instruction.strip() and t.instruction == t.instruction.strip()
    assert len({t.instruction for t in TASKS.values()}) == len(TASKS)


def test_categories():
    counts = {}
    for t in TASKS.values():
        counts[t.category] = counts.get(t.category, 0) + 1
    assert counts == {'drawer': 2, 'slider': 2, 'led': 2, 'lightbulb': 2, 'push': 6, 'lift': 9,
                      'place': 2, 'rotate': 6, 'stack': 2, 'push_into_drawer': 1}


@pytest.mark.parametrize('name', sorted(TASKS))
def test_antonyms_and_negative_prompts(name):
    t = TASKS[name]
    if t.category in ('lift', 'place', 'push_into_drawer'):
        assert t.antonym is None
        assert t.negative_prompt == ''
        return
    other = TASKS[t.antonym]
    assert other.antonym == name and other.name != name
    assert other.category == t.category
    assert t.negative_prompt == other.instruction != t.instruction


def test_antonyms_are_opposite_in_their_detectors():
    """What succeeds for a task does not succeed for its antonym."""
    for name, t in TASKS.items():
        if t.antonym:
            c = CASES[name]
            assert not TASKS[t.antonym].success(c.start, c.happened), name


def test_get():
    assert tasks.get('open_drawer') is TASKS['open_drawer']
    with pytest.raises(UnknownTaskError) as err:
        tasks.get('open_the_fridge')
    assert isinstance(err.value, KeyError)
    message = str(err.value)
    assert "'open_the_fridge'" in message
    assert all(name in message for name in TASKS)


# --- scene state JSON ------------------------------------------------------------------------

def _full_state() -> SceneState:
    s = stacked(scene(drawer=0.2, slider=0.13, switch=0.06, led=1, lightbulb=1), 'pink', 'red')
    s = moved(s, 'blue', yaw=-2.0)
    return replace(s, arm=[0.0, -0.78, 0.0, -2.35, 0.0, 1.57, 0.78], gripper=0.05, stamp=12.5)


def test_scene_state_json_round_trip():
    s = _full_state()
    back = SceneState.from_json(s.to_json())
    for key in ('drawer', 'slider', 'switch', 'led', 'lightbulb', 'arm', 'gripper', 'stamp'):
        assert getattr(back, key) == getattr(s, key), key
    assert set(back.blocks) == set(BLOCKS)
    for name, b in s.blocks.items():
        np.testing.assert_allclose(back.blocks[name].pos, b.pos)
        np.testing.assert_allclose(back.blocks[name].quat, b.quat)
        assert back.blocks[name].contacts == b.contacts
    assert back.blocks['blue'].yaw == pytest.approx(-2.0)
    assert json.loads(s.to_json())['blocks']['red']['contacts'] == ['pink', 'table']


def test_from_dict_normalises_the_quaternion_and_defaults():
    d = scene().to_dict()
    d['blocks']['red']['quat'] = [0, 0, 0, 2.0]
    del d['blocks']['blue']['quat'], d['arm'], d['gripper'], d['stamp']
    s = SceneState.from_dict(d)
    np.testing.assert_allclose(s.blocks['red'].quat, [0, 0, 0, 1])
    np.testing.assert_allclose(s.blocks['blue'].quat, [0, 0, 0, 1])
    assert s.arm is None and s.gripper is None and s.stamp == 0.0


def _broken(edit):
    d = _full_state().to_dict()
    edit(d)
    return d


BAD = {
    'missing_field': (lambda d: d.pop('switch'), "field 'switch'"),
    'missing_block_pos': (lambda d: d['blocks']['red'].pop('pos'), "field 'pos'"),
    'drawer_out_of_range': (lambda d: d.update(drawer=0.5), 'drawer = 0.5 is outside'),
    'slider_out_of_range': (lambda d: d.update(slider=-0.1), 'slider = -0.1 is outside'),
    'switch_out_of_range': (lambda d: d.update(switch=0.2), 'switch = 0.2 is outside'),
    'led_not_binary': (lambda d: d.update(led=2), 'led must be 0 or 1'),
    'lightbulb_not_binary': (lambda d: d.update(lightbulb=-1), 'lightbulb must be 0 or 1'),
    'unknown_block': (lambda d: d['blocks'].update(green=d['blocks']['red']), "unknown block 'green'"),
    'short_position': (lambda d: d['blocks']['red'].update(pos=[0.5, 0.0]), "block 'red': pos needs 3"),
    'zero_quaternion': (lambda d: d['blocks']['blue'].update(quat=[0, 0, 0, 0]),
                        "block 'blue': quaternion"),
    'nan_position': (lambda d: d['blocks']['red'].update(pos=[0.5, float('nan'), 0.0]), 'not finite'),
    'not_a_number': (lambda d: d.update(drawer='open'), 'malformed value'),
    'arm_of_six': (lambda d: d.update(arm=[0.0] * 6), 'arm needs 7 joint positions, got 6'),
}


@pytest.mark.parametrize('label', sorted(BAD))
def test_from_dict_errors_name_the_problem(label):
    edit, words = BAD[label]
    with pytest.raises(SceneStateError) as err:
        SceneState.from_dict(_broken(edit))
    assert words in str(err.value)


@pytest.mark.parametrize('text,words', [('{"drawer": ', 'not JSON'), ('[1, 2]', 'JSON object')])
def test_from_json_errors(text, words):
    with pytest.raises(SceneStateError, match=words):
        SceneState.from_json(text)
