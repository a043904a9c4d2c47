import pytest

from taksie_generator.train import TrainConfig


@pytest.mark.parametrize('bad', [dict(stage=3), dict(steps=0), dict(batch=0), dict(sample_steps=0)])
def test_bad_training_options_name_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        TrainConfig(**bad)
