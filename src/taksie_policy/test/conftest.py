"""Small policy configs shared by the tests."""
import pytest

from taksie_policy.model import PolicyConfig

from taksie_common.testing import own_domain

own_domain('taksie_policy')

TINY = dict(image_size=16, channels=(8, 16), groups=4, embed_dim=16, hidden=32, blocks=2, time_dim=8,
            num_train_timesteps=20, inference_steps=4)


@pytest.fixture
def tiny_config() -> PolicyConfig:
    return PolicyConfig(**TINY)
