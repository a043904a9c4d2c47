"""Long-horizon task chains (CALVIN's LH-MTLC) over a symbolic view of the scene.

A chain is `length` tasks whose preconditions hold one after another when each task's effect is
applied to a symbolic state (drawer open, slider left, LED, bulb, where each block is, the stack),
with no two tasks of one category, drawn deterministically from a seed. At run time the scene is
not reset between subtasks and the numeric preconditions of `taksie_common.tasks` are checked on
the real scene before each one; the symbolic model only plans.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .scene_state import BLOCKS, SLIDER_RANGE, SceneState
from .tasks import DRAWER_MOVE, STACK_DZ, TASKS, episode_seed

PLACES = ('table', 'slider', 'drawer', 'robot', 'stack')  # 'stack': on top of another block


@dataclass(frozen=True)
class Symbols:
    drawer_open: bool
    slider_left: bool
    led: int
    lightbulb: int
    places: tuple  # (place of red, blue, pink) from PLACES
    stack: tuple | None = None  # (top, bottom) block names

    def place(self, block: str) -> str:
        return self.places[BLOCKS.index(block)]

    def with_place(self, block: str, place: str) -> 'Symbols':
        places = list(self.places)
        places[BLOCKS.index(block)] = place
        return dataclasses.replace(self, places=tuple(places))

    @property
    def held(self) -> str | None:
        return next((b for b in BLOCKS if self.place(b) == 'robot'), None)

    def free(self, block: str, surface: str) -> bool:
        """On ``surface``, not held and not under another block."""
        return self.place(block) == surface and not (self.stack and self.stack[1] == block)


def from_scene(scene: SceneState) -> Symbols:
    """The symbolic view of a scene state (a block's place from its contacts and height)."""
    places, stack = [], None
    for b in BLOCKS:
        state = scene.blocks.get(b)
        contacts = state.contacts if state is not None else frozenset()
        below = [o for o in BLOCKS if o in contacts and state.pos[2] > scene.blocks[o].pos[2] + STACK_DZ]
        if 'robot' in contacts:  # in the hand, or being grasped
            places.append('robot')
        elif below:
            places.append('stack')
            stack = (b, below[0])
        else:
            places.append(next((s for s in ('drawer', 'slider', 'table') if s in contacts), 'table'))
    return Symbols(scene.drawer >= DRAWER_MOVE, scene.slider >= sum(SLIDER_RANGE) / 2,
                   int(scene.led), int(scene.lightbulb), tuple(places), stack)


Rule = tuple[Callable[[Symbols], bool], Callable[[Symbols], Symbols]]


def _rules() -> dict[str, Rule]:
    r = dataclasses.replace
    idle = (lambda s: s.held is None)
    rules: dict[str, Rule] = {
        'open_drawer': (lambda s: idle(s) and not s.drawer_open, lambda s: r(s, drawer_open=True)),
        'close_drawer': (lambda s: idle(s) and s.drawer_open, lambda s: r(s, drawer_open=False)),
        'move_slider_left': (lambda s: idle(s) and not s.slider_left, lambda s: r(s, slider_left=True)),
        'move_slider_right': (lambda s: idle(s) and s.slider_left, lambda s: r(s, slider_left=False)),
        'turn_on_led': (lambda s: idle(s) and s.led == 0, lambda s: r(s, led=1)),
        'turn_off_led': (lambda s: idle(s) and s.led == 1, lambda s: r(s, led=0)),
        'turn_on_lightbulb': (lambda s: idle(s) and s.lightbulb == 0, lambda s: r(s, lightbulb=1)),
        'turn_off_lightbulb': (lambda s: idle(s) and s.lightbulb == 1, lambda s: r(s, lightbulb=0)),
        'place_in_slider': (lambda s: s.held is not None, lambda s: s.with_place(s.held, 'slider')),
        'place_in_drawer': (lambda s: s.held is not None and s.drawer_open,
                            lambda s: s.with_place(s.held, 'drawer')),
        'push_into_drawer': (
            lambda s: idle(s) and s.drawer_open and any(s.free(b, 'table') for b in BLOCKS),
            lambda s: s.with_place(next(b for b in BLOCKS if s.free(b, 'table')), 'drawer')),
        'stack_block': (lambda s: idle(s) and s.stack is None and sum(s.free(b, 'table') for b in BLOCKS) >= 2,
                        lambda s: _stack(s)),
        'unstack_block': (lambda s: idle(s) and s.stack is not None,
                          lambda s: r(s.with_place(s.stack[0], 'table'), stack=None)),
    }
    for b in BLOCKS:
        for side in ('left', 'right'):
            for kind in ('rotate', 'push'):
                rules[f'{kind}_{b}_block_{side}'] = (lambda s, b=b: idle(s) and s.free(b, 'table'), lambda s: s)
        for surface in ('table', 'slider', 'drawer'):
            rules[f'lift_{b}_block_{surface}'] = (
                lambda s, b=b, surface=surface: idle(s) and s.free(b, surface)
                and (surface != 'drawer' or s.drawer_open),
                lambda s, b=b: s.with_place(b, 'robot'))
    return rules


def _stack(s: Symbols) -> Symbols:
    bottom, top = [b for b in BLOCKS if s.free(b, 'table')][:2]
    return dataclasses.replace(s.with_place(top, 'stack'), stack=(top, bottom))


RULES = _rules()
assert set(RULES) == set(TASKS), 'every task needs a symbolic rule'


def allowed(s: Symbols) -> list[str]:
    """Tasks whose symbolic precondition holds; with a block in the hand, only placing it."""
    names = sorted(n for n, (pre, _) in RULES.items() if pre(s))
    if s.held is not None:
        names = [n for n in names if TASKS[n].category == 'place']
    return names


def chain_seeds(n: int, seed: int) -> list[int]:
    """``n`` scene seeds for chains, stable per (seed, index) and apart from the demos' seeds."""
    return [episode_seed(seed, 'chain', i) for i in range(n)]


def sample_chain(start: Symbols, seed: int, length: int = 5) -> list[str] | None:
    """``length`` tasks from ``start``: preconditions hold in sequence, categories distinct, a
    block that is lifted is placed next. Deterministic in ``seed``; None when no chain exists."""
    if length > len({t.category for t in TASKS.values()}):
        return None
    rng = np.random.default_rng(seed)

    def extend(s: Symbols, chain: list[str], used: set) -> list[str] | None:
        if len(chain) == length:
            return chain
        options = [n for n in allowed(s) if TASKS[n].category not in used]
        if len(chain) == length - 1:  # the last task may not leave a block in the hand
            options = [n for n in options if TASKS[n].category != 'lift']
        for i in rng.permutation(len(options)):
            name = options[i]
            found = extend(RULES[name][1](s), chain + [name], used | {TASKS[name].category})
            if found:
                return found
        return None

    return extend(start, [], set())


def replay(start: Symbols, chain: list[str]) -> list[Symbols]:
    """The symbolic state before each task and after the last; ValueError where a precondition fails."""
    states = [start]
    for name in chain:
        pre, effect = RULES[name]
        if not pre(states[-1]):
            raise ValueError(f'{name}: its precondition does not hold after {chain[:len(states) - 1]}')
        states.append(effect(states[-1]))
    return states
