"""The catalogue of planners: a task and a scene -> its plan."""

from taksie_common.scene_state import SceneState

from .articulated import move_door, press_button, pull_drawer, push_drawer_closed, push_switch
from .blocks import lift, place, push_block, push_into_drawer, rotate, stack, unstack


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
