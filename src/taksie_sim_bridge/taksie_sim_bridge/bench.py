"""Benchmark: control steps per second with a camera frame rendered every control step.

    ros2 run taksie_sim_bridge bench [--out out/bench] [--sizes 64 96 200] [--seconds 8]

Two loops per image size, each against real time at 15 Hz (a real-time factor of 1 is 15
control steps per wall second):
- core: the ROS-free `Bridge` driving the scripted drawer opening (a pose target per control
  step, 16 physics ticks, one render);
- node: the `sim_bridge` node in fast mode (`real_time_factor: 0`, `camera_rate: 15`), every
  topic published through rclpy and Fast DDS.
Writes sim_bridge.json and sim_bridge.md to --out.
"""

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from . import scripted
from .core import Bridge, BridgeConfig
from .node import SimBridgeNode
from .world import CameraSpec

CONTROL_RATE = 15.0


def bench_core(size: int, seconds: float) -> dict:
    bridge = Bridge(BridgeConfig(camera=CameraSpec(width=size, height=size)), seed=3)
    ticks = round(bridge.config.physics_rate / CONTROL_RATE)
    render_s = []
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        bridge.reset(seed=3)
        follower = scripted.Follower(scripted.open_drawer(bridge.scene_state()))
        while not follower.done and time.perf_counter() - start < seconds:
            pos, quat, width = follower.update(bridge.tcp_pose()[0], bridge.time)
            bridge.command_pose(pos, quat, 'base')
            bridge.command_gripper(width)
            for _ in range(ticks):
                bridge.step()
            t = time.perf_counter()
            bridge.world.render()
            render_s.append(time.perf_counter() - t)
            steps += 1
    wall = time.perf_counter() - start
    bridge.close()
    return {'control_steps_per_s': steps / wall, 'real_time_factor': steps / wall / CONTROL_RATE,
            'render_ms_median': 1e3 * float(np.median(render_s)), 'control_steps': steps}


def bench_node(size: int, seconds: float) -> dict:
    ctx = Context()
    rclpy.init(context=ctx)
    node = SimBridgeNode(context=ctx, parameter_overrides=[
        Parameter('real_time_factor', value=0.0), Parameter('camera_rate', value=CONTROL_RATE),
        Parameter('camera_width', value=size), Parameter('camera_height', value=size),
        Parameter('seed', value=3)])
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    sim0 = node.bridge.time
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        executor.spin_once(timeout_sec=0.1)
    wall = time.perf_counter() - start
    sim = node.bridge.time - sim0
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=ctx)
    return {'control_steps_per_s': sim * CONTROL_RATE / wall, 'real_time_factor': sim / wall,
            'sim_seconds': sim}


def markdown(rows: list) -> str:
    lines = ['| image | loop | control steps/s | x real time (15 Hz) | render (ms, median) |',
             '|---|---|---|---|---|']
    for r in rows:
        render = f"{r['render_ms_median']:.1f}" if 'render_ms_median' in r else '-'
        lines.append(f"| {r['size']}x{r['size']} | {r['loop']} | {r['control_steps_per_s']:.1f} | "
                     f"{r['real_time_factor']:.2f} | {render} |")
    return '\n'.join(lines) + '\n'


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('out/bench'))
    parser.add_argument('--sizes', type=int, nargs='+', default=[64, 96, 200])
    parser.add_argument('--seconds', type=float, default=8.0, help='wall seconds per measurement')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv or sys.argv)[1:])
    rows = []
    for size in args.sizes:
        for loop, fn in (('core', bench_core), ('node', bench_node)):
            row = {'size': size, 'loop': loop, **fn(size, args.seconds)}
            rows.append(row)
            print(f"{size:4d} px {loop}: {row['control_steps_per_s']:6.1f} control steps/s, "
                  f"{row['real_time_factor']:.2f}x real time", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {'machine': platform.processor() or platform.machine(), 'python': platform.python_version(),
            'seconds_per_measurement': args.seconds, 'physics_rate': 240.0, 'control_rate': CONTROL_RATE}
    (args.out / 'sim_bridge.json').write_text(json.dumps({'meta': meta, 'rows': rows}, indent=2) + '\n')
    (args.out / 'sim_bridge.md').write_text(markdown(rows))
    print(markdown(rows))
    print(f'wrote {args.out}/sim_bridge.json and sim_bridge.md')
