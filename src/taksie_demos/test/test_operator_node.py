"""The scripted operator's episode over the real generation graph (sim bridge, teleop, recorder,
client in one executor, as a `generate` worker runs them)."""
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from taksie_demos.generate import VR_DEVICE
from taksie_demos.operator_node import DemoClient, run_episode
from taksie_demos.recorder import RecorderNode
from taksie_demos.teleop import TeleopNode
from taksie_sim_bridge.client import Driver
from taksie_sim_bridge.node import SimBridgeNode


class StallingDriver(Driver):
    """A driver whose wait times out once, a few waits after the recording started: what a
    machine too busy for the operator's 30 s timeouts (or a process stopped for a while) does."""

    def __init__(self, executor, client, recorder, after: int = 5) -> None:
        super().__init__(executor, client)
        self.recorder, self.after, self.fired = recorder, after, False

    def until(self, condition, what, timeout=30.0):
        if not self.fired and self.recorder.writer is not None:
            self.after -= 1
            if self.after < 0:
                self.fired = True
                raise TimeoutError(f'timed out (injected) waiting for {what}')
        super().until(condition, what, timeout)


@pytest.fixture
def worker(tmp_path):
    ctx = Context()
    rclpy.init(context=ctx)
    sim = Parameter('use_sim_time', value=True)
    nodes = [SimBridgeNode(context=ctx, parameter_overrides=[
                 Parameter('real_time_factor', value=0.0), Parameter('camera_width', value=64),
                 Parameter('camera_height', value=64), Parameter('wrist_camera', value=False)]),
             TeleopNode(context=ctx, parameter_overrides=[sim] + [Parameter(k, value=v) for k, v in VR_DEVICE.items()]),
             RecorderNode(context=ctx, parameter_overrides=[sim, Parameter('out_dir', value=str(tmp_path)),
                                                           Parameter('storage', value='sqlite3')]),
             DemoClient(context=ctx, parameter_overrides=[sim])]
    executor = SingleThreadedExecutor(context=ctx)
    for node in nodes:
        executor.add_node(node)
    yield executor, nodes[3], nodes[2], tmp_path
    executor.shutdown()
    for node in nodes:
        node.destroy_node()
    rclpy.shutdown(context=ctx)


def test_an_episode_that_times_out_stops_its_recording_and_the_next_one_records(worker):
    executor, client, recorder, out = worker
    with pytest.raises(TimeoutError, match='injected'):
        run_episode(StallingDriver(executor, client, recorder), 'turn_on_led', 3, 'steady')
    assert recorder.writer is None  # the failed episode's recording was stopped and discarded
    assert not [p for p in out.iterdir() if p.is_dir()]
    record = run_episode(Driver(executor, client), 'turn_on_led', 4, 'steady')
    assert 'reason' not in record or 'recorder refused' not in str(record['reason'])
    assert record['success'] and (out / record['bag'].split('/')[-1]).exists()
    assert record['start'] == 'near'


def test_a_far_start_episode_says_so_in_its_metadata(worker):
    executor, client, _, out = worker
    record = run_episode(Driver(executor, client), 'turn_on_led', 6, 'steady', 'far')
    assert record['success'] and record['start'] == 'far'
    assert (out / record['bag'].split('/')[-1]).exists()
