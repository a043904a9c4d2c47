"""Validity of graph rollouts: the experimenter measures the policy's command stream over real DDS,
a throttled stream is flagged, flagged rollouts are rerun, and the report counts last tries."""
import time

import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from taksie_bringup.evaluate import row_key
from taksie_bringup.evaluation_report import report
from taksie_bringup.experimenter import Experimenter
from taksie_bringup.validity import MAX_TRIES, StreamMeter, attempt_stats, flags, last_tries, needs_rerun
from taksie_common import contract as c
from taksie_ros.qos import profile


def test_stream_meter_reads_rate_and_longest_gap_over_a_window():
    meter = StreamMeter()
    for t in [0.0, 0.1, 0.2, 0.3, 0.9, 1.0, 5.0]:
        meter.tick(t)
    got = meter.window(0.0, 1.0)
    assert got == {'hz': 6.0, 'gap_s': 0.6}
    assert meter.window(2.0, 3.0) == {'hz': 0.0, 'gap_s': 1.0}  # silence: the whole window is the gap


def stream(hz: float, seconds: float) -> list[dict]:
    meter = StreamMeter()
    for i in range(int(hz * seconds)):
        meter.tick(0.5 + i / hz)
    return attempt_stats(meter, 0.5, 0.5 + seconds, 2 * seconds, [])


def test_a_stream_below_90_percent_of_the_control_rate_is_flagged():
    assert flags({'task': 'open_drawer', **stream(15.0, 4.0)}) == []
    assert flags({'task': 'open_drawer', **stream(13.7, 4.0)}) == []
    slow = {'task': 'open_drawer', **stream(10.0, 4.0)}
    assert slow['real_time_factor'] == 0.5
    assert flags(slow) == ['open_drawer: commands at 10.0 Hz, below 90% of 15 Hz']
    chain = {'chain': 3, 'subtasks': [{'task': 'open_drawer', **stream(15.0, 4.0)},
                                      {'task': 'turn_on_led', **stream(9.0, 4.0)}]}
    assert len(flags(chain)) == 1 and flags(chain)[0].startswith('turn_on_led')
    assert flags({'task': 'open_drawer', 'success': False, 'reason': 'cannot set up the scene'}) == []


def test_flagged_rollouts_are_rerun_up_to_the_limit_and_the_last_try_counts():
    bad = {'task': 'open_drawer', 'seed': 1, 'success': False, 'invalid': ['slow']}
    good = {'task': 'open_drawer', 'seed': 1, 'success': True, 'invalid': []}
    assert needs_rerun([bad]) and not needs_rerun([bad, good]) and not needs_rerun([good])
    assert not needs_rerun([bad] * MAX_TRIES)
    other = {'task': 'turn_on_led', 'seed': 2, 'success': False, 'invalid': []}
    rows, reruns = last_tries([bad, other, good], row_key)
    assert rows == [good, other] and reruns == 1

    class Args:
        steps, demos = 360, 'bags/eval'
    for r in rows:
        r.update(real_time_factor=0.98, command_hz=15.0, command_gap_s=0.1)
    rows[0]['subgoal_latency_s'] = {'median': 0.4, 'max': 0.6}
    text = report({'taksie': rows}, Args, {}, {'taksie': reruns})
    assert '| taksie | 2 | 1 | 0 | 0.98 (0.98-0.98) | 15.0 (15.0-15.0) | 0.10 | 0.40 (0.40-0.40) |' in text
    assert '| taksie (' in text and '50.0 %' in text  # the success table counts the last tries


@pytest.mark.parametrize('hz, flagged', [(15.0, False), (10.0, True)])
def test_the_experimenter_measures_a_command_stream_over_dds(hz, flagged):
    """A stand-in policy publishes pose targets at ``hz`` (wall time) to a real experimenter node;
    its meter, read as `attempt` reads it, flags the throttled stream and passes the full one."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=44)  # outside generate's 60-100: a generation beside it is not heard
    ex = Experimenter(context=ctx)
    talker = Node('stand_in_policy', context=ctx)
    pub = talker.create_publisher(PoseStamped, c.TARGET_POSE.topic, profile(c.TARGET_POSE))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(ex)
    executor.add_node(talker)
    try:
        end = time.monotonic() + 5.0
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        ex.commands.reset()
        t0, wall0 = ex.now(), time.monotonic()
        next_send = wall0
        while time.monotonic() < wall0 + 3.0:
            if time.monotonic() >= next_send:
                pub.publish(PoseStamped())
                next_send += 1.0 / hz
            executor.spin_once(timeout_sec=0.002)
        stats = attempt_stats(ex.commands, t0, ex.now(), time.monotonic() - wall0, [])
    finally:
        executor.shutdown()
        ex.destroy_node()
        talker.destroy_node()
        rclpy.shutdown(context=ctx)
    assert stats['real_time_factor'] == pytest.approx(1.0, abs=0.02)
    assert stats['command_hz'] == pytest.approx(hz, rel=0.1)
    assert bool(flags({'task': 'open_drawer', **stats})) == flagged
