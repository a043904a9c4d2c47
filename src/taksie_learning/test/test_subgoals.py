"""Subgoal selection on synthetic embedding paths whose distance curves have known turning points.

The curves are smooth (cosines, circles): LOWESS with its robustness iterations reshapes sharp
corners of exactly piecewise-linear curves (residuals are zero almost everywhere there), so a
corner's position after smoothing is not a "known" answer, while a smooth symmetric peak stays put.
"""
from types import SimpleNamespace

import numpy as np
import pytest

from taksie_learning import subgoals as sg


def cosine_demo(T: int = 81, period: int = 40) -> np.ndarray:
    """1-D embeddings x(t) = 1 - cos(2 pi t / period): the distance to the start (and to the final
    frame, x(80) = 0) peaks at t = 20, 60 and dips smoothly to 0 at t = 40."""
    t = np.arange(T)
    return (1.0 - np.cos(2 * np.pi * t / period))[:, None]


def circles(*loops: tuple[int, tuple[int, int], float]) -> np.ndarray:
    """A 4-D path starting at the origin that runs once round each (steps, plane, radius) circle
    through the origin; the distance from a circle's start peaks half way round."""
    parts = [np.zeros((1, 4))]
    for steps, (a, b), radius in loops:
        w = 2 * np.pi / steps
        t = np.arange(1, steps + 1)
        part = np.zeros((steps, 4))
        part[:, a], part[:, b] = radius * (1 - np.cos(w * t)), radius * np.sin(w * t)
        parts.append(part)
    return np.concatenate(parts)


def test_released_rule_selects_the_frame_after_each_turn():
    # anchor 0: peak at 20 -> 21; anchor 21: distance to x(21) peaks at 40 -> 41;
    # anchor 41: peak at 60 -> 61; anchor 61: monotone to the end -> final frame 80.
    assert sg.select_released(cosine_demo()) == [21, 41, 61, 80]


def test_released_rule_on_two_orthogonal_loops():
    # From anchor 21 (half way round loop 1) the distance grows to the origin, then along the
    # orthogonal loop 2 it peaks half way round (t = 60) -> 61.
    emb = circles((40, (0, 1), 1.0), (40, (2, 3), 1.0))
    assert sg.select_released(emb) == [21, 61, 80]
    # min-max normalisation: the scale of the embedding does not matter
    assert sg.select_released(emb * 1e-3) == sg.select_released(emb * 1e3) == [21, 61, 80]


def test_rise_threshold_ignores_gentle_turns():
    # loop 2 at radius 0.5 barely bends the distance from anchor 21 (slope 6e-4 < 0.001 at its top)
    emb = circles((40, (0, 1), 1.0), (40, (2, 3), 0.5))
    assert sg.select_released(emb) == [21, 80]
    assert sg.select_released(emb, rise=0.0, fall=0.0) == [21, 61, 80]
    # the paper appendix's stricter pair sees neither turn (normalised slope 0.003 at the first)
    assert sg.select_released(circles((40, (0, 1), 1.0), (40, (2, 3), 1.0)), rise=0.02, fall=-0.02) == [80]


def test_interval_window_on_both_sides():
    one_loop = circles((40, (0, 1), 1.0))               # peak at 20 -> candidate 21
    assert sg.select_released(one_loop[:29]) == [21, 28]  # 21 <= 28 - 7
    assert sg.select_released(one_loop[:28]) == [27]      # 21 > 27 - 7: too close to the end
    early = circles((8, (0, 1), 1.0))                   # peak at 4 -> candidate 5 < 7
    early = np.concatenate([early, early[-1] + np.outer(np.arange(1, 41), [0, 0, 1, 0])])
    assert sg.select_released(early) == [len(early) - 1]
    assert sg.select_released(early, min_interval=3) == [5, len(early) - 1]


@pytest.mark.parametrize('T', [1, 2, 3, 6, 7, 8, 14, 15, 16])
def test_short_demos_terminate_with_the_final_frame(T):
    emb = np.random.default_rng(T).normal(size=(T, 3))
    for select in (sg.select_released, sg.select_paper):
        keys = select(emb)
        assert keys[-1] == T - 1
        assert keys == sorted(set(keys))
    if T <= 14:  # no room for an intermediate subgoal 7 frames from both ends
        assert sg.select_released(emb) == [T - 1]


def test_constant_embeddings_select_only_the_final_frame():
    emb = np.ones((40, 5))
    assert sg.select_released(emb) == [39]
    assert sg.select_released(emb, rise=0.0, fall=0.0) == [39]
    assert sg.select_paper(emb, rise=0.0, fall=0.0) == [39]


def test_random_walks_respect_the_interval_rule_and_are_deterministic():
    with_intermediate = 0
    for seed in range(20):
        emb = np.cumsum(np.random.default_rng(seed).normal(size=(90, 8)), axis=0)
        keys = sg.select_released(emb)
        assert keys == sg.select_released(emb.copy())
        last, prev = len(emb) - 1, 0
        for key in keys[:-1]:
            assert key - prev >= 7 and last - key >= 7
            prev = key
        assert keys[-1] == last
        with_intermediate += len(keys) > 1
    assert with_intermediate >= 5   # the checks above were not vacuous


def test_distances_fn_is_the_same_as_embeddings():
    emb = circles((40, (0, 1), 1.0), (40, (2, 3), 1.0))
    calls = []

    def dist(anchor: int) -> np.ndarray:
        calls.append(anchor)
        return np.linalg.norm(emb[anchor:] - emb[anchor], axis=1)

    assert sg.select_released(dist, T=len(emb)) == sg.select_released(emb) == [21, 61, 80]
    assert calls == [0, 21, 61]
    with pytest.raises(ValueError, match='T'):
        sg.select_released(dist)
    with pytest.raises(ValueError, match=r'distances_fn\(0\) gave shape'):
        sg.select_released(lambda a: np.zeros(3), T=len(emb))


def test_paper_variant_selects_local_maxima_of_distance_to_final():
    assert sg.select_paper(cosine_demo()) == [20, 60, 80]
    assert sg.select_paper(cosine_demo(), min_interval=45) == [80]   # 20 < 45; 60 > 80 - 45
    # cut at 75 frames the final value is c = x(74) = 1.59, so |x(t) - c| also peaks where x dips
    # to 0 (t = 40): maxima 20 (d 0.41), 40 (d 1.59), 60 (d 0.41), and 60 is 14 >= 7 from the end
    assert sg.select_paper(cosine_demo()[:75]) == [20, 40, 60, 74]
    assert sg.select_paper(cosine_demo()[:67]) == [20, 40, 66]         # 60 is only 6 from the end


def test_params_are_validated():
    with pytest.raises(ValueError, match='^frac:'):
        sg.select_released(np.zeros((5, 2)), frac=0.0)
    with pytest.raises(ValueError, match='^min_interval:'):
        sg.select_paper(np.zeros((5, 2)), min_interval=0)
    with pytest.raises(ValueError, match='embeddings'):
        sg.select_released(np.zeros(5))


def test_fixed_interval():
    assert sg.select_fixed(61, 20) == [20, 40, 60]
    assert sg.select_fixed(60, 20) == [20, 40, 59]
    assert sg.select_fixed(20, 20) == [19]
    assert sg.select_fixed(1) == [0]
    assert [sg.fixed_goal(i, 30, 20) for i in (0, 9, 10, 29)] == [20, 29, 29, 29]
    with pytest.raises(ValueError, match='^k:'):
        sg.select_fixed(10, 0)


def test_select_dispatches_each_rule_and_embeds_only_when_it_needs_to():
    frames = np.zeros((50, 2, 2, 3), np.uint8)
    calls = []

    def embed(f):
        calls.append(len(f))
        return np.cumsum(np.ones((len(f), 2)), axis=0)

    assert sg.select('fixed', embed, frames, 16) == [16, 32, 48, 49] and not calls
    assert sg.select('released', embed, frames)[-1] == 49 and calls == [50]
    assert sg.select('paper', embed, frames)[-1] == 49
    poses, cmd, widths, expected = reach_grasp_lift()
    demo = SimpleNamespace(ee_pose=poses, actions=np.concatenate([np.zeros((len(cmd), 6)), cmd[:, None]], 1),
                           gripper=widths)
    assert sg.select('waypoints', embed, np.zeros((len(poses), 2, 2, 3)), demo=demo) == [expected[1], expected[-1]]
    assert calls == [50, 50]
    with pytest.raises(ValueError, match='rule'):
        sg.select('every', embed, frames)


def test_stats_counts_the_final_frame_and_intervals_from_frame_zero():
    s = sg.stats([[21, 61, 80], [30], [0]])
    assert s.demos == 3
    assert s.mean_subgoals == pytest.approx(5 / 3)
    assert s.mean_interval == pytest.approx((21 + 40 + 19 + 30) / 4)   # one-frame demo: no interval
    assert (s.min_interval, s.max_interval) == (19, 40)


def reach_grasp_lift(T_move: int = 20, T_down: int = 10, T_hold: int = 8, T_up: int = 10) -> tuple:
    """A top-down grasp as the steady operator makes it: across, down, close and wait, up. Poses
    (T, 7) with a fixed orientation, commands (T-1,), widths (T,); frame indices of the corner
    above the block, the grasp (the close command), the fingers settled, and the end."""
    across = np.stack([np.linspace(0.4, 0.5, T_move + 1), np.zeros(T_move + 1), np.full(T_move + 1, 0.1)], 1)
    down = np.stack([np.full(T_down, 0.5), np.zeros(T_down), np.linspace(0.1, 0.03, T_down + 1)[1:]], 1)
    hold = np.repeat(down[-1:], T_hold, axis=0)
    up = np.stack([np.full(T_up, 0.5), np.zeros(T_up), np.linspace(0.03, 0.1, T_up + 1)[1:]], 1)
    pos = np.concatenate([across, down, hold, up])
    T = len(pos)
    poses = np.concatenate([pos, np.tile([1.0, 0.0, 0.0, 0.0], (T, 1))], axis=1)
    grasp = T_move + T_down
    cmd = np.where(np.arange(T - 1) < grasp, 1.0, -1.0)
    widths = np.full(T, 0.08)
    widths[grasp + 1:grasp + 5] = [0.07, 0.055, 0.045, 0.041]  # one step's lag, then closing
    widths[grasp + 5:] = 0.041
    return poses, cmd, widths, (T_move, grasp, grasp + 4, T - 1)


def test_waypoints_are_the_path_corners_the_gripper_change_and_its_settling():
    poses, cmd, widths, (corner, grasp, settled, last) = reach_grasp_lift()
    assert sg.select_waypoints(poses, cmd, widths, min_interval=1) == [corner, grasp, settled, last]


def test_waypoints_closer_than_min_interval_merge_into_the_later():
    poses, cmd, widths, (corner, grasp, settled, last) = reach_grasp_lift(T_down=3)
    assert sg.select_waypoints(poses, cmd, widths, min_interval=4) == [grasp, settled, last]


def test_waypoints_by_default_lie_at_least_the_chosen_interval_apart():
    poses, cmd, widths, (corner, grasp, settled, last) = reach_grasp_lift()
    keys = sg.select_waypoints(poses, cmd, widths)
    assert keys == [grasp, last]  # the corner and the settling lie closer than 16 to their successors
    assert min(np.diff([0] + keys)) >= sg.WAYPOINT_MIN_INTERVAL


def test_waypoints_count_rotation_on_the_path():
    T = 30
    poses = np.zeros((T, 7))
    poses[:, 0] = np.concatenate([np.full(15, 0.5), np.linspace(0.5, 0.6, 16)[1:]])
    yaw = np.concatenate([np.linspace(0.0, 1.0, 15), np.full(15, 1.0)])  # turn in place, then move
    poses[:, 5], poses[:, 6] = np.sin(yaw / 2), np.cos(yaw / 2)
    keys = sg.select_waypoints(poses, np.ones(T - 1), np.full(T, 0.08), min_interval=4)
    assert keys == [14, 29]
    assert sg.select_waypoints(poses, np.ones(T - 1), np.full(T, 0.08), rotation_scale=0.001, min_interval=4) == [29]


def test_waypoint_rule_needs_the_demo_and_checks_its_shapes():
    frames = np.zeros((10, 2, 2, 3), np.uint8)
    with pytest.raises(ValueError, match='waypoints'):
        sg.select('waypoints', None, frames)
    with pytest.raises(ValueError, match='gripper commands'):
        sg.select_waypoints(np.zeros((10, 7)), np.ones(10), np.zeros(10))
