"""Small generator configs shared by the tests."""
import pytest

from taksie_generator.model import GeneratorConfig

from taksie_common.testing import own_domain

own_domain('taksie_generator')

TINY = dict(image_size=16, fold=4, block_out_channels=(16, 32), attention_levels=(False, True), heads=2,
            norm_num_groups=8, text_dim=8, cross_attention_dim=16, feature_dim=6, progress_dim=8,
            gru_layers=1, num_train_timesteps=100)


@pytest.fixture
def tiny_config() -> GeneratorConfig:
    return GeneratorConfig(**TINY)
