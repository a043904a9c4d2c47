"""cache_goals: the generator's subgoals for recorded demos, as the graph would ask for them."""
from pathlib import Path

import numpy as np
import pytest

from taksie_generator import cache_goals
from taksie_generator.model import GeneratorConfig, SubgoalGenerator, save_generator
from taksie_learning import episodes, generated_goals, subgoals
from taksie_learning.representation import EncoderConfig, build_encoder, save_encoder
from taksie_learning.text import MiniLMText

from conftest import TINY

SAMPLE = Path(__file__).resolve().parents[3] / 'bags' / 'sample'


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp('cache')
    save_generator(root / 'generator', SubgoalGenerator(GeneratorConfig(**{**TINY, 'text_dim': MiniLMText().dim})))
    save_encoder(root / 'encoder', build_encoder(EncoderConfig(kind='tcn', dim=6, width=8, input_size=32),
                                                 random_init=True))
    bags = root / 'bags'
    bags.mkdir()
    for bag in episodes.find_bags(SAMPLE)[:2]:
        (bags / bag.name).symlink_to(bag)
    return root


def run(root, *extra):
    return cache_goals.main(['--bags', str(root / 'bags'), '--out', str(root / 'goals.safetensors'),
                             '--generator', str(root / 'generator'), '--encoder', str(root / 'encoder'),
                             '--steps', '2', '--no-progress', '--no-cache', *extra])


def test_one_subgoal_per_keyframe_generated_where_the_previous_is_reached(setup):
    assert run(setup) == 0
    goals, made = generated_goals.load(setup / 'goals.safetensors')
    assert made['steps'] == 2 and made['rule'] == subgoals.GROUND_TRUTH_RULE
    demos = episodes.load_all(setup / 'bags', cache=None)
    assert sorted(goals) == sorted(d.name for d in demos)
    for demo in demos:
        g = goals[demo.name]
        keys = subgoals.select(subgoals.GROUND_TRUTH_RULE, None, demo.frames, demo=demo)
        assert g.segments.tolist() == [[a, b] for a, b in zip([0] + keys[:-1], keys)]
        assert g.images.shape == (len(keys), 16, 16, 3) and g.images.dtype == np.uint8


def test_a_rerun_keeps_what_is_there_and_refuses_other_settings(setup, capsys):
    path = setup / 'goals.safetensors'
    if not path.exists():
        run(setup)
    before = generated_goals.load(path)[0]
    assert run(setup) == 0
    assert '2 already in' in capsys.readouterr().err
    after = generated_goals.load(path)[0]
    assert all(np.array_equal(before[n].images, after[n].images) for n in before)
    with pytest.raises(SystemExit):
        run(setup, '--seed', '1')
    assert 'use another --out' in capsys.readouterr().err
