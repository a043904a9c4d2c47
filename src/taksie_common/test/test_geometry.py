import numpy as np
import pytest

from taksie_common import geometry


def test_rotvec_round_trip_and_composition():
    v = np.array([0.3, -0.2, 1.1])
    q = geometry.from_rotvec(v)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert np.allclose(geometry.to_rotvec(q), v)
    assert np.allclose(geometry.rotation_between(q, geometry.mul(geometry.from_rotvec([0, 0, 0.5]), q)),
                       [0, 0, 0.5])


def test_step_towards_respects_both_limits():
    start = np.array([0.0, 0.0, 0.0, 1.0])
    goal = geometry.from_rotvec([0.0, 0.0, 1.0])
    pos, quat = geometry.step_towards(np.zeros(3), start, np.array([1.0, 0, 0]), goal, 0.1, 0.2)
    assert np.allclose(pos, [0.1, 0, 0])
    assert np.allclose(geometry.to_rotvec(quat), [0, 0, 0.2])
    pos, quat = geometry.step_towards(np.zeros(3), start, np.array([0.05, 0, 0]), goal, 0.1, 2.0)
    assert np.allclose(pos, [0.05, 0, 0]) and np.allclose(quat, goal)
