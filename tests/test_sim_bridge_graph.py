"""Graph-level: the installed executables as separate processes talking over Fast DDS."""

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import rclpy
from ament_index_python.packages import get_package_share_directory
from PIL import Image
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from taksie_ros import launch

ROOT = Path(__file__).resolve().parents[1]


def test_main_job_opens_the_drawer_and_writes_before_and_after(tmp_path):
    out = tmp_path / 'main'
    run = subprocess.run([str(ROOT / 'tools' / 'ros2run'), 'taksie_sim_bridge', 'open_drawer',
                          '--out', str(out), '--size', '96'], capture_output=True, text=True,
                         timeout=180)
    assert run.returncode == 0, run.stdout + run.stderr
    result = json.loads((out / 'result.json').read_text())
    assert result['success'] is True
    assert result['drawer_end'] - result['drawer_start'] > 0.12
    before = np.asarray(Image.open(out / 'before.png'))
    after = np.asarray(Image.open(out / 'after.png'))
    assert before.shape == after.shape == (96, 96, 3)
    assert np.abs(before.astype(int) - after.astype(int)).mean() > 1.0  # the view changed


def test_node_runs_from_its_installed_parameter_file_and_stops_on_sigint(tmp_path):
    params = Path(get_package_share_directory('taksie_sim_bridge')) / 'config' / 'sim_bridge.yaml'
    log = open(tmp_path / 'bridge.log', 'w')
    proc = launch.start('taksie_sim_bridge', 'node', {'camera_width': 64, 'camera_height': 64},
                       params_file=params, log=log)
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node('listener', context=ctx)
    got = []
    node.create_subscription(JointState, '/joint_states', got.append, QoSProfile(depth=10))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        end = time.monotonic() + 60
        while len(got) < 10 and time.monotonic() < end and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        code = launch.stop(proc)
        log.close()
    assert len(got) >= 10, (tmp_path / 'bridge.log').read_text()
    assert got[-1].name[0] == 'fr3_joint1'
    assert code == 0, (tmp_path / 'bridge.log').read_text()
