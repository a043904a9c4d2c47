"""Benchmark: control steps per second with camera frames rendered every control step.

    ros2 run taksie_sim_bridge bench [--out out/bench] [--sizes 64 96 200] [--wrist-size 96]
                                     [--seconds 8]

Two loops per static camera size, each against real time at 15 Hz (a real-time factor of 1 is
15 control steps per wall second), the wrist camera at --wrist-size (0: without it):
- core: the ROS-free `Bridge` driving the scripted drawer opening (a pose target per control
  step, 16 physics ticks, one render of each camera, each timed);
- node: the `sim_bridge` node in fast mode (`real_time_factor: 0`, both cameras at 15 Hz), every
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

from taksie_common.contract import CONTROL_RATE
from taksie_common.report import table

from . import scripted
from .core import Bridge, BridgeConfig
from .node import SimBridgeNode
from .world import CameraSpec, WristCameraSpec



def bench_core(size: int, wrist_size: int, seconds: float) -> dict:
    wrist = (dict(wrist_camera=WristCameraSpec(width=wrist_size, height=wrist_size)) if wrist_size
             else dict(wrist_camera_enabled=False))
    bridge = Bridge(BridgeConfig(camera=CameraSpec(width=size, height=size), **wrist), seed=3)
    ticks = round(bridge.config.physics_rate / CONTROL_RATE)
    render_s, wrist_s = [], []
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
            if wrist_size:
                t = time.perf_counter()
                bridge.world.render_wrist()
                wrist_s.append(time.perf_counter() - t)
            steps += 1
    wall = time.perf_counter() - start
    bridge.close()
    row = {'control_steps_per_s': steps / wall, 'real_time_factor': steps / wall / CONTROL_RATE,
           'render_ms_median': 1e3 * float(np.median(render_s)), 'control_steps': steps}
    if wrist_s:
        row['wrist_render_ms_median'] = 1e3 * float(np.median(wrist_s))
    return row


def bench_node(size: int, wrist_size: int, seconds: float) -> dict:
    ctx = Context()
    rclpy.init(context=ctx)
    wrist = [Parameter('wrist_camera_rate', value=CONTROL_RATE),
             Parameter('wrist_camera_width', value=wrist_size),
             Parameter('wrist_camera_height', value=wrist_size)] if wrist_size else []
    node = SimBridgeNode(context=ctx, parameter_overrides=[
        Parameter('real_time_factor', value=0.0), Parameter('camera_rate', value=CONTROL_RATE),
        Parameter('camera_width', value=size), Parameter('camera_height', value=size),
        Parameter('wrist_camera', value=wrist_size > 0), *wrist, Parameter('seed', value=3)])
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
    cells = []
    for r in rows:
        render, wrist = (f'{r[k]:.1f}' if k in r else '-'
                         for k in ('render_ms_median', 'wrist_render_ms_median'))
        wrist_size = f"{r['wrist_size']}x{r['wrist_size']}" if r['wrist_size'] else 'off'
        cells.append([f"{r['size']}x{r['size']}", wrist_size, r['loop'], f"{r['control_steps_per_s']:.1f}",
                      f"{r['real_time_factor']:.2f}", render, wrist])
    return table(['image', 'wrist', 'loop', 'control steps/s', 'x real time (15 Hz)', 'render (ms, median)',
                  'wrist render (ms, median)'], cells)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('out/bench'))
    parser.add_argument('--sizes', type=int, nargs='+', default=[64, 96, 200],
                        help='static camera sizes (px, square)')
    parser.add_argument('--wrist-size', type=int, default=WristCameraSpec().width,
                        help='wrist camera size (px, square; 0: without the wrist camera)')
    parser.add_argument('--seconds', type=float, default=8.0, help='wall seconds per measurement')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv or sys.argv)[1:])
    if args.wrist_size and not 16 <= args.wrist_size <= 2048:
        parser.error(f'--wrist-size {args.wrist_size} must be 0 or in [16, 2048]')
    rows = []
    for size in args.sizes:
        for loop, fn in (('core', bench_core), ('node', bench_node)):
            row = {'size': size, 'wrist_size': args.wrist_size, 'loop': loop,
                   **fn(size, args.wrist_size, args.seconds)}
            rows.append(row)
            renders = ''.join(f', {name} {row[k]:.1f} ms a frame' for name, k in (
                ('render', 'render_ms_median'), ('wrist', 'wrist_render_ms_median')) if k in row)
            print(f"{size:4d} px {loop}: {row['control_steps_per_s']:6.1f} control steps/s, "
                  f"{row['real_time_factor']:.2f}x real time{renders}", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {'machine': platform.processor() or platform.machine(), 'python': platform.python_version(),
            'seconds_per_measurement': args.seconds, 'physics_rate': 240.0, 'control_rate': CONTROL_RATE}
    (args.out / 'sim_bridge.json').write_text(json.dumps({'meta': meta, 'rows': rows}, indent=2) + '\n')
    (args.out / 'sim_bridge.md').write_text(markdown(rows))
    print(markdown(rows))
    print(f'wrote {args.out}/sim_bridge.json and sim_bridge.md')
