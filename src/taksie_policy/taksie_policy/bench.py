"""`ros2 run taksie_policy bench`: the policy's step latency and its command stream's jitter.

    bench --checkpoint checkpoints/policy --generator checkpoints/generator --out out/bench/policy

1. Step latency: `PolicyRunner.predict` (encode, DDIM chunk: what a step that samples a chunk
   costs) on camera-sized frames, in this process, median and p99 over --steps steps.
2. Jitter: the policy node runs as its own process at 15 Hz on synthetic camera / joint / pose
   streams; this process times the arrival of its /target_pose commands, first with nothing else
   running, then while the generator node (its own process) makes subgoals back to back.

Writes policy.json and policy.md under --out.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool, String

from taksie_common import contract as c
from taksie_common import fr3
from taksie_common.report import table
from taksie_ros import convert
from taksie_ros.qos import profile
from taksie_ros.launch import start, stop

from .core import PolicyRunner
from .data import MOTION_STATE_DIM, robot_state
from .model import load_policy

POS, QUAT = np.array([0.45, 0.0, 0.1]), np.array([1.0, 0.0, 0.0, 0.0])


def step_latency(checkpoint: Path, steps: int, size: int) -> dict:
    """The model's part of a control step, timed on every step: what a step that samples a new
    chunk costs (with open-loop execution the steps between only pop the next action)."""
    runner = PolicyRunner(load_policy(checkpoint))
    rng = np.random.default_rng(0)
    frame, goal, wrist = (rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(3))
    dim = runner.model.config.state_dim
    state = robot_state(fr3.HOME, 0.08, np.zeros(6) if dim == MOTION_STATE_DIM else None) if dim else None
    wrist = wrist if runner.model.config.wrist_size else None
    times = []
    for _ in range(steps + 5):
        t = time.perf_counter()
        runner.predict(frame, goal, state=state, wrist=wrist)
        times.append(time.perf_counter() - t)
    ms = np.array(times[5:]) * 1e3
    return {'median_ms': float(np.median(ms)), 'p99_ms': float(np.percentile(ms, 99)),
            'max_ms': float(ms.max()), 'steps': steps, 'frame_px': size,
            'chunk': runner.model.config.chunk, 'wrist_px': runner.model.config.wrist_size}


class Feeder(Node):
    """Synthetic robot: camera, joint states and pose at 30 Hz; counts the policy's commands."""

    def __init__(self, size: int):
        super().__init__('policy_bench')
        self.frame = np.random.default_rng(1).integers(0, 256, (size, size, 3), dtype=np.uint8)
        self.cam = self.create_publisher(Image, c.CAMERA_IMAGE.topic,
                                         profile(c.CAMERA_IMAGE, latest=True))
        self.wrist = self.create_publisher(Image, c.WRIST_IMAGE.topic,
                                           profile(c.WRIST_IMAGE, latest=True))
        self.joints = self.create_publisher(JointState, c.JOINT_STATES.topic, profile(c.JOINT_STATES))
        self.gripper = self.create_publisher(JointState, c.GRIPPER_JOINT_STATES.topic, profile(c.GRIPPER_JOINT_STATES))
        self.pose = self.create_publisher(PoseStamped, c.CURRENT_POSE.topic, profile(c.CURRENT_POSE))
        self.subgoal = self.create_publisher(Image, c.SUBGOAL.topic, profile(c.SUBGOAL))
        self.estop = self.create_publisher(Bool, c.ESTOP.topic, profile(c.ESTOP))
        self.command = self.create_publisher(String, c.COMMAND.topic, profile(c.COMMAND))
        self.request = self.create_publisher(String, c.SUBGOAL_REQUEST.topic, profile(c.SUBGOAL_REQUEST))
        self.arrivals = []
        self.generated = 0
        self.create_subscription(PoseStamped, c.TARGET_POSE.topic, lambda m: self.arrivals.append(time.monotonic()),
                                 profile(c.TARGET_POSE))
        self.create_subscription(String, c.SUBGOAL_INFO.topic, self._on_info, profile(c.SUBGOAL_INFO))
        self.create_timer(1 / 30, self._feed)

    def _feed(self):
        t = time.time()
        self.cam.publish(convert.rgb_to_image(self.frame, t, 'camera'))
        self.wrist.publish(convert.rgb_to_image(self.frame, t, 'wrist_camera'))
        self.joints.publish(convert.joint_state(list(fr3.ARM_JOINTS), fr3.HOME, np.zeros(7), np.zeros(7), t))
        self.gripper.publish(convert.joint_state(list(fr3.FINGER_JOINTS), [0.04, 0.04], [0.0, 0.0], [0.0, 0.0], t))
        self.pose.publish(convert.pose_stamped(POS, QUAT, t, 'base'))

    def _on_info(self, msg):
        self.generated += 1
        self.request.publish(String(data=json.dumps({'reason': 'timeout'})))  # keep the generator busy


def intervals(arrivals: list, rate: float) -> dict:
    d = np.diff(arrivals) * 1e3
    period = 1e3 / rate
    dev = np.abs(d - period)
    return {'commands': len(arrivals), 'period_ms_mean': float(d.mean()), 'period_ms_std': float(d.std()),
            'deviation_ms_p50': float(np.median(dev)), 'deviation_ms_p99': float(np.percentile(dev, 99)),
            'deviation_ms_max': float(dev.max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--checkpoint', type=Path, default=Path('checkpoints/policy'))
    ap.add_argument('--generator', type=Path, default=Path('checkpoints/generator'))
    ap.add_argument('--encoder', type=Path, default=Path('checkpoints/representation'))
    ap.add_argument('--steps', type=int, default=300)
    ap.add_argument('--size', type=int, default=96, help='camera frame size (px)')
    ap.add_argument('--seconds', type=float, default=20.0, help='stream time per jitter phase')
    ap.add_argument('--out', type=Path, default=Path('out/bench/policy'))
    args = ap.parse_args(argv)
    latency = step_latency(args.checkpoint, args.steps, args.size)
    print(f'step latency: median {latency["median_ms"]:.1f} ms, p99 {latency["p99_ms"]:.1f} ms', flush=True)

    rclpy.init()
    feeder = Feeder(args.size)
    ex = SingleThreadedExecutor()
    ex.add_node(feeder)
    policy = start('taksie_policy', 'node', {'checkpoint': str(args.checkpoint), 'control_rate': c.CONTROL_RATE})
    generator = None
    phases = {}
    try:
        def spin(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.002)

        feeder.estop.publish(Bool(data=False))
        feeder.subgoal.publish(convert.rgb_to_image(feeder.frame, time.time(), 'camera'))
        end = time.monotonic() + 120
        while len(feeder.arrivals) < 5:
            if time.monotonic() > end or policy.poll() is not None:
                raise RuntimeError('the policy node never streamed')
            spin(0.1)
        feeder.arrivals.clear()
        spin(args.seconds)
        phases['idle'] = intervals(feeder.arrivals, c.CONTROL_RATE)
        generator = start('taksie_generator', 'node', {'checkpoint': str(args.generator),
                                                       'encoder': str(args.encoder)})
        feeder.command.publish(String(data='open the drawer'))
        end = time.monotonic() + 180
        while feeder.generated < 1:
            if time.monotonic() > end or generator.poll() is not None:
                raise RuntimeError('the generator node never made a subgoal')
            spin(0.1)
        feeder.arrivals.clear()
        made = feeder.generated
        spin(args.seconds)
        phases['generator busy'] = dict(intervals(feeder.arrivals, 15.0), subgoals=feeder.generated - made)
    finally:
        for proc in (policy, generator):
            if proc is not None:
                stop(proc)
        ex.shutdown()
        feeder.destroy_node()
        rclpy.try_shutdown()
    result = {'latency': latency, 'stream': phases}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'policy.json').write_text(json.dumps(result, indent=1) + '\n')
    lines = [f'Step latency ({latency["frame_px"]} px frames, {latency["steps"]} steps): median '
             f'{latency["median_ms"]:.1f} ms, p99 {latency["p99_ms"]:.1f} ms, max {latency["max_ms"]:.1f} ms.', '',
             table(['15 Hz stream', 'commands', 'mean period (ms)', 'std (ms)', '|dev| p50 (ms)', '|dev| p99 (ms)',
                    'max (ms)'],
                   [[name + (f' ({p["subgoals"]} subgoals made)' if 'subgoals' in p else ''), p['commands']]
                    + [f'{p[k]:.1f}' for k in ('period_ms_mean', 'period_ms_std', 'deviation_ms_p50',
                                               'deviation_ms_p99', 'deviation_ms_max')]
                    for name, p in phases.items()]).rstrip('\n')]
    (args.out / 'policy.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
