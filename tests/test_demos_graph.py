"""Graph-level: scripted demos generated through the whole graph, recorded, read back, replayed."""

import json
import math
import subprocess
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from taksie_common import messages
from taksie_common.bags import open_bag
from taksie_learning import episodes

ROOT = Path(__file__).resolve().parents[1]


def test_generate_record_read_and_replay(tmp_path):
    out = tmp_path / 'bags'
    run = subprocess.run([str(ROOT / 'tools' / 'ros2run'), 'taksie_demos', 'generate', '--out', str(out),
                          '--per-task', '1', '--tasks', 'turn_on_led', 'lift_red_block_table', '--workers', '2',
                          '--size', '32'], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    manifest = json.loads((out / 'manifest.json').read_text())
    # Every job is accounted for: kept, or discarded with the reason. Under load a scripted demo
    # can fail (fast mode: commands reach the sim later in sim time); the LED press never has.
    jobs = manifest['demos'] + manifest['discarded']
    assert sorted(d['task'] for d in jobs) == ['lift_red_block_table', 'turn_on_led']
    assert all(d['reason'] for d in manifest['discarded'])
    assert 'turn_on_led' in [d['task'] for d in manifest['demos']]
    assert 'demos kept' in (out / 'manifest.md').read_text()
    demo = next(d for d in manifest['demos'] if d['task'] == 'turn_on_led')
    bag = out / demo['bag']
    ep = episodes.decode(bag)
    assert ep.instruction == 'press the button to turn on the led'
    assert ep.metadata['success'] is True and ep.frames.shape[1:] == (32, 32, 3)
    assert abs(len(ep) - demo['length']) <= 3
    with open_bag(bag) as reader:
        stamps = [reader.deserialize(m.raw, m.msgtype).header.stamp
                  for m in reader.messages(['/camera/color/image_raw'])]
        speeds = [math.hypot(*messages.twist_to_arrays(reader.deserialize(m.raw, m.msgtype))[0])
                  for m in reader.messages(['/servo_node/delta_twist_cmds'])]
    # The operator's stream never went stale between its first and last move: no stop twist
    # inside the motion (they made every demo stutter before the fixed operator schedule).
    moving = [i for i, v in enumerate(speeds) if v > 1e-6]
    assert moving and min(speeds[moving[0]:moving[-1] + 1]) > 0.0
    stamps = [s.sec * 10**9 + s.nanosec for s in stamps]

    # Replay the camera under another name and count what arrives.
    ctx = Context()
    rclpy.init(context=ctx)
    node = Node('listener', context=ctx)
    got = []
    node.create_subscription(Image, '/replayed/image', got.append,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    proc = subprocess.Popen([str(ROOT / 'tools' / 'ros2run'), 'taksie_demos', 'replay', str(bag),
                             '--topics', '/camera/color/image_raw', '--rate', '2', '--delay', '3',
                             '--remap', '/camera/color/image_raw:=/replayed/image'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        end = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        for _ in range(50):
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert proc.wait(10) == 0, proc.stdout.read()
    received = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
    assert len(received) > len(stamps) // 2
    # In order, and from the first one that arrived (after discovery) on, none missing.
    first = stamps.index(received[0])
    assert received == stamps[first:first + len(received)] and first + len(received) >= len(stamps) - 2
    assert (got[0].width, got[0].height) == (32, 32)


def _processes_naming(text: str) -> list:
    """PIDs of live processes whose command line contains ``text``."""
    pids = []
    for proc in Path('/proc').iterdir():
        try:
            if proc.name.isdigit() and text in (proc / 'cmdline').read_bytes().replace(b'\0', b' ').decode():
                pids.append(int(proc.name))
        except OSError:
            continue
    return pids


def test_a_stopped_generate_leaves_no_worker_behind(tmp_path):
    """SIGTERM to `generate` stops its workers too; its records stay for the rerun."""
    out = tmp_path / 'bags'
    proc = subprocess.Popen([str(ROOT / 'tools' / 'ros2run'), 'taksie_demos', 'generate', '--out', str(out),
                             '--per-task', '3', '--tasks', 'turn_on_led', '--workers', '1', '--size', '32'],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not any(b.is_dir() and not b.name.startswith('.') for b in out.glob('*')) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _processes_naming(str(out / '.work')), 'no worker started'
    proc.terminate()
    output = proc.communicate(timeout=30)[0]
    assert proc.returncode != 0 and 'rerun the command' in output, output[-2000:]
    assert not _processes_naming(str(out / '.work')), 'a worker outlived the stopped run'
    assert (out / '.work').is_dir() and not (out / 'manifest.json').exists()
