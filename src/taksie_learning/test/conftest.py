"""Shared test setup: one torch thread (the CI machine's cores are shared), small synthetic demos."""
import numpy as np
import pytest
import torch

torch.set_num_threads(1)


def _moving_square(T: int, seed: int, size: int = 64) -> np.ndarray:
    """uint8 (T, size, size, 3): a red square sliding left to right over a random flat background,
    its position the task progress."""
    rng = np.random.default_rng(seed)
    frames = np.empty((T, size, size, 3), np.uint8)
    frames[:] = rng.integers(0, 200, 3, dtype=np.uint8)
    side = size // 4
    for t in range(T):
        x = round((size - side) * t / max(T - 1, 1))
        frames[t, size // 2 - side // 2:size // 2 + side // 2, x:x + side] = (255, 0, 0)
    return frames


@pytest.fixture
def moving_square():
    """The demo factory ``moving_square(T, seed, size=64)``."""
    return _moving_square


@pytest.fixture
def square_episodes() -> list[np.ndarray]:
    """Six demos of 24..39 frames."""
    return [_moving_square(24 + 3 * i, seed=i) for i in range(6)]
