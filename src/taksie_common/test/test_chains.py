"""Long-horizon chains: preconditions in sequence, distinct categories, determinism, scene mapping."""
import pytest

from taksie_common import chains, tasks
from taksie_common.chains import Symbols, from_scene, replay, sample_chain

from test_tasks import case, held, scene, stacked

START = Symbols(drawer_open=False, slider_left=False, led=0, lightbulb=1, places=('table', 'table', 'slider'))


def test_chains_hold_their_preconditions_with_distinct_categories():
    for seed in range(200):
        chain = sample_chain(START, seed)
        assert chain is not None and len(chain) == 5
        states = replay(START, chain)  # raises where a precondition fails
        assert len({tasks.TASKS[n].category for n in chain}) == 5
        for before, name in zip(states, chain):
            if before.held is not None:
                assert tasks.TASKS[name].category == 'place'  # a lifted block is placed next
        assert states[-1].held is None


def test_chains_are_deterministic_in_the_seed_and_vary_across_seeds():
    assert sample_chain(START, 7) == sample_chain(START, 7)
    assert len({tuple(sample_chain(START, s)) for s in range(50)}) > 30


def test_replay_names_the_broken_step():
    with pytest.raises(ValueError, match='close_drawer'):
        replay(START, ['close_drawer'])
    with pytest.raises(ValueError, match='place_in_drawer'):
        replay(START, ['lift_red_block_table', 'place_in_drawer'])  # the drawer is shut


def test_no_chain_when_too_few_categories_apply():
    assert sample_chain(START, 0, length=11) is None


def test_symbols_from_scene_states():
    s = from_scene(scene(drawer=0.2, slider=0.25, led=1))
    assert s.drawer_open and s.slider_left and s.led == 1 and s.places == ('table',) * 3 and s.stack is None
    assert from_scene(held(scene(), 'blue')).held == 'blue'
    st = from_scene(stacked(scene(), 'red', 'pink'))
    assert st.stack == ('red', 'pink') and st.place('red') == 'stack' and st.place('pink') == 'table'


@pytest.mark.parametrize('name', sorted(tasks.TASKS))
def test_symbolic_preconditions_agree_with_the_detectors_cases(name):
    c = case(name)
    pre = chains.RULES[name][0]
    assert pre(from_scene(c.start)) == tasks.TASKS[name].precondition(c.start) is True
    assert pre(from_scene(c.unmet)) is tasks.TASKS[name].precondition(c.unmet) is False
