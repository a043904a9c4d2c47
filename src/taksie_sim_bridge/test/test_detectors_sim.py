"""The success detectors on scene states read back from the real PyBullet world.

Contacts, joint values and lights come from physics here: each case puts the scene into a state
(`set_state`, then `settle`), or moves a desk joint, or drives the arm through `core.Bridge` with
scripted waypoints, and judges the task from what `World.state()` reports.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from taksie_common import fr3
from taksie_common.scene_state import BlockState, SceneState
from taksie_common.tasks import TASKS
from taksie_sim_bridge import assets
from taksie_sim_bridge.core import Bridge, Mode
from taksie_sim_bridge.scripted import CLOSED, OPEN, Follower, Waypoint

HALF = assets.BLOCK_SIZE / 2
DROP = 0.002  # m above the surface a block is set down, so that it settles onto it
TABLE = {'red': (0.50, -0.15), 'blue': (0.50, 0.0), 'pink': (0.50, 0.15)}
TRAY_CENTRE = (sum(assets.TRAY_X) / 2, -0.20, assets.TRAY_FLOOR_Z + HALF + DROP)
DRAWER_OPEN = 0.20


def _drawer_centre(drawer: float) -> tuple:
    (x0, x1), (y0, y1) = assets.DRAWER_INSIDE
    return ((x0 + x1) / 2 - drawer, (y0 + y1) / 2, assets.DRAWER_FLOOR_Z + HALF + DROP)


def quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def block(x, y, z=HALF + DROP, yaw=0.0, contacts=()) -> BlockState:
    return BlockState(np.array([x, y, z], dtype=float), quat(yaw), frozenset(contacts))


def scene(**fields) -> SceneState:
    """Drawer and door shut, lights off, blocks apart on the table, the arm at home."""
    state = SceneState(drawer=0.0, slider=0.0, switch=0.01, led=0, lightbulb=0,
                       blocks={n: block(x, y) for n, (x, y) in TABLE.items()},
                       arm=list(fr3.HOME), gripper=fr3.GRIPPER_MAX_WIDTH)
    return replace(state, **fields)


def put(state: SceneState, name: str, pos, yaw: float = 0.0, contacts=()) -> SceneState:
    return replace(state, blocks={**state.blocks, name: block(*pos, yaw=yaw, contacts=contacts)})


def on_top(state: SceneState, top: str, bottom: str, yaw: float = 0.0) -> SceneState:
    b = state.blocks[bottom].pos
    return put(state, top, (b[0], b[1], b[2] + assets.BLOCK_SIZE + DROP), yaw)


def held(state: SceneState, name: str) -> SceneState:
    """A start state with `name` in the hand: detectors only compare start and now, so it need
    not come from physics."""
    x, y = TABLE[name]
    return put(state, name, (x, y, 0.15), contacts=('robot',))


@pytest.fixture(scope='module')
def bridge():
    b = Bridge(seed=0)
    yield b
    b.close()


@pytest.fixture(scope='module')
def world(bridge):
    """The one World of this module (the bridge's own), used directly for set-state cases."""
    return bridge.world


def settled(world, state: SceneState, seconds: float = 0.3) -> SceneState:
    world.set_state(state)
    world.settle(seconds)
    return world.state()


def move_joint(world, link: str, value: float, ticks: int = 24) -> SceneState:
    """Sets a desk joint (drawer, door, switch) as a hand would leave it, and lets physics run."""
    world._pb.resetJointState(world.desk, world.desk_joint[link], value, 0.0)
    for _ in range(ticks):
        world.step()
    return world.state()


# --- blocks and surfaces -----------------------------------------------------------------------

def test_blocks_resting_on_the_table_touch_only_the_table(world):
    s = settled(world, scene())
    for name, (x, y) in TABLE.items():
        b = s.blocks[name]
        assert b.contacts == {'table'}, name
        np.testing.assert_allclose(b.pos, [x, y, HALF], atol=2e-3)
        for task in (f'push_{name}_block_left', f'rotate_{name}_block_right', f'lift_{name}_block_table'):
            assert TASKS[task].precondition(s), task
        assert not TASKS[f'lift_{name}_block_slider'].precondition(s)
        assert not TASKS[f'lift_{name}_block_drawer'].precondition(s)


def test_a_block_in_the_tray_reads_slider(world):
    s = settled(world, put(scene(), 'pink', TRAY_CENTRE))
    assert s.blocks['pink'].contacts == {'slider'}
    assert TASKS['lift_pink_block_slider'].precondition(s)
    assert not TASKS['lift_pink_block_table'].precondition(s)
    lifted = put(s, 'pink', s.blocks['pink'].pos + [0, 0, 0.08], contacts=('robot',))
    assert TASKS['lift_pink_block_slider'].success(s, lifted)
    assert not TASKS['lift_pink_block_table'].success(s, lifted)


def test_a_block_in_the_open_drawer_reads_drawer(world):
    s = settled(world, put(scene(drawer=DRAWER_OPEN), 'blue', _drawer_centre(DRAWER_OPEN)))
    assert s.drawer == pytest.approx(DRAWER_OPEN, abs=1e-3)
    assert s.blocks['blue'].contacts == {'drawer'}
    assert TASKS['lift_blue_block_drawer'].precondition(s)
    assert not TASKS['lift_blue_block_table'].precondition(s)


def test_push_into_drawer(world):
    start = settled(world, scene(drawer=DRAWER_OPEN))
    assert TASKS['push_into_drawer'].precondition(start)
    inside = settled(world, put(scene(drawer=DRAWER_OPEN), 'blue', _drawer_centre(DRAWER_OPEN)))
    assert TASKS['push_into_drawer'].success(start, inside)
    still_out = settled(world, put(scene(drawer=DRAWER_OPEN), 'blue', (0.45, 0.05)))
    assert still_out.blocks['blue'].contacts == {'table'}
    assert not TASKS['push_into_drawer'].success(start, still_out)
    assert not TASKS['push_into_drawer'].success(inside, inside)  # it was in the drawer already


def test_place_in_slider_and_drawer(world):
    start = held(scene(drawer=DRAWER_OPEN), 'blue')
    assert TASKS['place_in_slider'].precondition(start)
    assert TASKS['place_in_drawer'].precondition(start)
    in_tray = settled(world, put(scene(drawer=DRAWER_OPEN), 'blue', TRAY_CENTRE))
    in_drawer = settled(world, put(scene(drawer=DRAWER_OPEN), 'blue', _drawer_centre(DRAWER_OPEN)))
    on_table = settled(world, scene(drawer=DRAWER_OPEN))
    assert TASKS['place_in_slider'].success(start, in_tray)
    assert TASKS['place_in_drawer'].success(start, in_drawer)
    assert not TASKS['place_in_slider'].success(start, in_drawer)
    assert not TASKS['place_in_drawer'].success(start, in_tray)
    assert not TASKS['place_in_slider'].success(start, on_table)
    # From the table (not held) into the tray is no "place".
    assert not TASKS['place_in_slider'].success(on_table, in_tray)


# --- stacking ----------------------------------------------------------------------------------

def test_a_block_set_on_another_reads_stacked(world):
    start = settled(world, scene())
    assert TASKS['stack_block'].precondition(start)
    now = settled(world, on_top(scene(), 'blue', 'red'))
    assert now.blocks['blue'].contacts == {'red'}
    assert now.blocks['red'].contacts == {'table', 'blue'}
    assert now.blocks['blue'].pos[2] == pytest.approx(3 * HALF, abs=2e-3)
    assert TASKS['stack_block'].success(start, now)
    assert not TASKS['unstack_block'].success(start, now)
    assert not TASKS['stack_block'].precondition(now)


def test_blocks_side_by_side_are_not_stacked(world):
    start = settled(world, scene())
    x, y = TABLE['red']
    now = settled(world, put(scene(), 'blue', (x, y + assets.BLOCK_SIZE)))
    assert now.blocks['blue'].contacts <= {'table', 'red'} and 'table' in now.blocks['blue'].contacts
    assert not TASKS['stack_block'].success(start, now)


def test_unstack_when_the_top_block_is_back_on_the_table(world):
    stack = on_top(scene(), 'blue', 'red')
    start = settled(world, stack)
    assert TASKS['unstack_block'].precondition(start)
    off = settled(world, put(stack, 'blue', (0.45, 0.08)))
    assert off.blocks['blue'].contacts == {'table'}
    assert TASKS['unstack_block'].success(start, off)
    turned_on_top = settled(world, on_top(scene(), 'blue', 'red', yaw=0.3))
    assert not TASKS['unstack_block'].success(start, turned_on_top)
    assert not TASKS['stack_block'].success(start, turned_on_top)


# --- pushing and rotating ------------------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(TABLE))
@pytest.mark.parametrize('side,sign', [('left', 1), ('right', -1)])
def test_rotate(world, name, side, sign):
    x, y = TABLE[name]
    start = settled(world, put(scene(), name, (x, y), yaw=0.3))
    assert TASKS[f'rotate_{name}_block_{side}'].precondition(start)
    other = 'right' if side == 'left' else 'left'
    turned = settled(world, put(scene(), name, (x, y), yaw=0.3 + sign * math.pi / 2))
    assert turned.blocks[name].contacts == {'table'}
    assert TASKS[f'rotate_{name}_block_{side}'].success(start, turned)
    assert not TASKS[f'rotate_{name}_block_{other}'].success(start, turned)
    little = settled(world, put(scene(), name, (x, y), yaw=0.3 + sign * math.radians(30)))
    assert not TASKS[f'rotate_{name}_block_{side}'].success(start, little)


@pytest.mark.parametrize('side,sign', [('left', 1), ('right', -1)])
def test_push(world, side, sign):
    x, y = TABLE['blue']
    start = settled(world, scene())
    far = settled(world, put(scene(), 'blue', (x + 0.05, y + sign * 0.14)))
    near = settled(world, put(scene(), 'blue', (x, y + sign * 0.06)))
    assert TASKS[f'push_blue_block_{side}'].success(start, far)
    assert not TASKS[f'push_blue_block_{side}'].success(start, near)
    other = 'right' if side == 'left' else 'left'
    assert not TASKS[f'push_blue_block_{other}'].success(start, far)


# --- desk joints and lights -----------------------------------------------------------------------

@pytest.mark.parametrize('task,link,start,end,expected', [
    ('open_drawer', 'drawer', 0.02, 0.20, True),
    ('open_drawer', 'drawer', 0.02, 0.10, False),
    ('close_drawer', 'drawer', 0.22, 0.03, True),
    ('close_drawer', 'drawer', 0.22, 0.14, False),
    ('close_drawer', 'drawer', 0.02, 0.20, False),
    ('move_slider_left', 'door', 0.02, 0.25, True),
    ('move_slider_left', 'door', 0.02, 0.12, False),
    ('move_slider_right', 'door', 0.28, 0.05, True),
    ('move_slider_right', 'door', 0.05, 0.28, False),
])
def test_drawer_and_slider_from_joint_values(world, task, link, start, end, expected):
    key = 'slider' if link == 'door' else link
    s = settled(world, scene(**{key: start}), 0.1)
    assert getattr(s, key) == pytest.approx(start, abs=1e-3)
    now = move_joint(world, link, end)
    assert getattr(now, key) == pytest.approx(end, abs=2e-3)  # friction holds it where it was left
    assert TASKS[task].success(s, now) is expected


def test_the_lightbulb_follows_the_switch(world):
    off = settled(world, scene(switch=0.01, lightbulb=0), 0.1)
    assert off.lightbulb == 0 and TASKS['turn_on_lightbulb'].precondition(off)
    halfway = move_joint(world, 'switch', 0.035)
    assert halfway.lightbulb == 0
    assert not TASKS['turn_on_lightbulb'].success(off, halfway)
    on = move_joint(world, 'switch', 0.065)
    assert on.lightbulb == 1
    assert TASKS['turn_on_lightbulb'].success(off, on)
    assert not TASKS['turn_off_lightbulb'].success(off, on)
    back = move_joint(world, 'switch', 0.015)
    assert back.lightbulb == 0
    assert TASKS['turn_off_lightbulb'].success(on, back)


def _press(world, depth: float, ticks: int) -> None:
    """Holds the button `depth` down for `ticks` physics ticks, then lets its spring return it."""
    for _ in range(ticks):
        world._pb.resetJointState(world.desk, world.desk_joint['button'], depth, 0.0)
        world.step()
    world.settle(0.2)


def test_the_led_toggles_on_a_press_of_the_button_joint(world):
    off = settled(world, scene(led=0), 0.1)
    _press(world, 0.004, 20)  # not far enough
    assert world.state().led == 0
    _press(world, 0.010, 30)  # held down: one press edge, one toggle
    on = world.state()
    assert on.led == 1
    assert TASKS['turn_on_led'].success(off, on)
    assert not TASKS['turn_off_led'].success(off, on)
    _press(world, 0.010, 2)
    again = world.state()
    assert again.led == 0
    assert TASKS['turn_off_led'].success(on, again)
    assert not TASKS['turn_on_led'].success(off, again)


# --- scripted motion through the bridge ----------------------------------------------------------

def drive(bridge, waypoints, every: int = 16) -> None:
    """Streams `waypoints` as pose targets every `every` physics ticks, as open_drawer does."""
    follower = Follower(waypoints, timeout=6.0)
    ticks = 0
    while not follower.done:
        if ticks % every == 0:
            pos, orientation, width = follower.update(bridge.tcp_pose()[0], bridge.time)
            bridge.command_pose(pos, orientation, 'base')
            bridge.command_gripper(width)
        bridge.step()
        ticks += 1
        assert bridge.mode is not Mode.REFLEX, bridge.errors


def _start(bridge, state: SceneState, task: str) -> SceneState:
    bridge.reset(state=state)
    bridge.world.settle(0.2)  # the blocks come to rest; the arm holds where reset put it
    bridge.set_task(task)
    return bridge.scene_state()


def _grasp_at(pos, lift: float = 0.10) -> list:
    above = np.array([0.0, 0.0, lift])
    return [Waypoint(pos + above, OPEN),
            Waypoint(pos, OPEN, tolerance=0.004),
            Waypoint(pos, CLOSED, dwell=0.6),
            Waypoint(pos + above, CLOSED, dwell=0.3)]


def test_scripted_lift_from_the_table(bridge):
    start = _start(bridge, scene(), 'lift_red_block_table')
    assert TASKS['lift_red_block_table'].precondition(start)
    drive(bridge, _grasp_at(start.blocks['red'].pos))
    now = bridge.scene_state()
    assert now.blocks['red'].contacts == {'robot'}
    assert now.blocks['red'].pos[2] - start.blocks['red'].pos[2] > 0.08
    assert bridge.task_success() == ('lift_red_block_table', True)
    assert not TASKS['lift_blue_block_table'].success(start, now)


def test_scripted_grasp_beside_the_block_lifts_nothing(bridge):
    start = _start(bridge, scene(), 'lift_red_block_table')
    # 0.10 m to the red block's right, clear of it and of the blue block on its left.
    drive(bridge, _grasp_at(start.blocks['red'].pos + np.array([0.0, -0.10, 0.0])))
    now = bridge.scene_state()
    assert now.blocks['red'].contacts == {'table'}
    np.testing.assert_allclose(now.blocks['red'].pos, start.blocks['red'].pos, atol=3e-3)
    assert bridge.task_success() == ('lift_red_block_table', False)


@pytest.mark.parametrize('led,task', [(0, 'turn_on_led'), (1, 'turn_off_led')])
def test_scripted_button_press_toggles_the_led(bridge, led, task):
    start = _start(bridge, scene(led=led, gripper=0.0), task)
    assert TASKS[task].precondition(start)
    button = np.array(assets.handle_position('button', 0.0))
    drive(bridge, [Waypoint(button + [0, 0, 0.08], CLOSED),
                   Waypoint(button - [0, 0, 0.008], CLOSED, tolerance=0.003, dwell=0.2),
                   Waypoint(button + [0, 0, 0.08], CLOSED)])
    assert bridge.scene_state().led == 1 - led
    assert bridge.task_success() == (task, True)


def test_scripted_hover_over_the_button_leaves_the_led(bridge):
    start = _start(bridge, scene(led=0, gripper=0.0), 'turn_on_led')
    button = np.array(assets.handle_position('button', 0.0))
    drive(bridge, [Waypoint(button + [0, 0, 0.08], CLOSED),
                   Waypoint(button + [0, 0, 0.03], CLOSED, tolerance=0.003, dwell=0.2),
                   Waypoint(button + [0, 0, 0.08], CLOSED)])
    assert bridge.scene_state().led == start.led == 0
    assert bridge.task_success() == ('turn_on_led', False)
