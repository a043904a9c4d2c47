"""The policy diagnostics: the label ceiling's measures and the oracle's observation."""
import numpy as np
import pytest

from taksie_bringup.label_ceiling import loo_r2, still, zero_share
from taksie_bringup.oracle import FEATURES, features
from taksie_learning.episodes import Episode


def demo(speed: float, pause: int = 0, n: int = 40, seed: int = 0, steps: np.ndarray | None = None) -> Episode:
    """A straight 40-step move along x at ``speed`` m/step, with ``pause`` still steps mid-way (or
    the given ``steps``)."""
    if steps is None:
        steps = np.full(n, speed)
        steps[n // 2:n // 2 + pause] = 0.0
    n = len(steps)
    x = np.concatenate([[0.4], 0.4 + np.cumsum(steps)])
    poses = np.zeros((n + 1, 7))
    poses[:, 0], poses[:, 6] = x, 1.0
    actions = np.zeros((n, 7))
    actions[:, 0], actions[:, 6] = steps, 1.0
    return Episode(name=f'd{seed}', frames=np.zeros((n + 1, 2, 2, 3), np.uint8), stamps=np.arange(n + 1) / 15,
                   ee_pose=poses, gripper=np.full(n + 1, 0.08), joints=np.zeros((n + 1, 7)), actions=actions,
                   instruction='x', metadata={'task': 'open_drawer'})


def test_still_labels_are_counted_inside_a_demo_only():
    actions = np.zeros((10, 7))
    actions[2:8, 0] = 0.005
    actions[4, 0] = 0.0  # one pause inside
    assert still(actions).sum() == 5 and zero_share(actions) == pytest.approx(1 / 6)


def test_one_operator_is_predictable_and_a_varied_one_is_not():
    same = [demo(0.005, seed=i) for i in range(6)]
    varied = [demo(s, pause=p, seed=i) for i, (s, p) in enumerate([(0.002, 0), (0.008, 5), (0.004, 10),
                                                                    (0.007, 0), (0.003, 8), (0.006, 3)])]
    assert loo_r2(varied, 1) < loo_r2(same, 1) + 1e-9
    assert loo_r2(varied, 5) < 0.9


def test_the_last_motion_explains_an_operator_s_pace():
    t = np.arange(40)
    paced = [demo(0.0, seed=i, steps=0.005 * (1 + 0.6 * np.sin(0.3 * t + phase)))  # speeding up, slowing down
             for i, phase in enumerate(np.linspace(0, 2 * np.pi, 6, endpoint=False))]
    assert loo_r2(paced, 5, motion=True) > loo_r2(paced, 5) + 0.3


def test_the_oracle_sees_pose_width_joints_scene_and_task():
    x = features(np.zeros((5, 3)), np.tile([0, 0, 0, -1.0], (5, 1)), np.full(5, 0.08), np.zeros((5, 7)),
                 np.arange(18.0), 'open_drawer')
    assert x.shape == (5, FEATURES) and x.dtype == np.float32
    assert np.all(x[:, 6] == 1.0)  # the quaternion's sign is fixed (w >= 0)
    assert x[0, 15:33].tolist() == list(np.arange(18.0)) and x[0, 33:].sum() == 1.0
