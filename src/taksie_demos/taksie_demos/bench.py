"""Benchmark: the recorder's overhead on a live session.

    ros2 run taksie_demos bench [--out out/bench] [--seconds 10] [--size 200] [--storage sqlite3]

Runs the sim bridge in real time with the camera at --size and 30 Hz, the recorder recording the
session topics, and measures the time the recorder spends per message (receive + write, in its
callbacks) and as a share of one core. Demos generated per minute come from `generate`, which
prints it and writes it into the manifest. Writes recorder.json and recorder.md to --out.
"""

import argparse
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool, Trigger

from taksie_common.bags import open_bag
from taksie_common.report import table
from taksie_sim_bridge.node import SimBridgeNode

from .recorder import RecorderNode


def measure(seconds: float, size: int, storage: str, out_dir: Path) -> dict:
    ctx = Context()
    rclpy.init(context=ctx)
    bridge = SimBridgeNode(context=ctx, parameter_overrides=[
        Parameter('real_time_factor', value=1.0), Parameter('camera_width', value=size),
        Parameter('camera_height', value=size)])
    recorder = RecorderNode(context=ctx, parameter_overrides=[
        Parameter('use_sim_time', value=True), Parameter('out_dir', value=str(out_dir)),
        Parameter('storage', value=storage)])
    spent = defaultdict(list)
    inner = recorder._on_message

    def timed(topic, raw):
        t = time.perf_counter()
        inner(topic, raw)
        spent[topic].append(time.perf_counter() - t)
    recorder._on_message = timed
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(bridge)
    executor.add_node(recorder)
    start = recorder.create_client(Trigger, '/recorder/start')
    stop = recorder.create_client(SetBool, '/recorder/stop')

    def call(cli, req):
        while not cli.service_is_ready():
            executor.spin_once(timeout_sec=0.01)
        future = cli.call_async(req)
        while not future.done():
            executor.spin_once(timeout_sec=0.01)
        return future.result()

    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        executor.spin_once(timeout_sec=0.01)
    bag = call(start, Trigger.Request()).message
    spent.clear()
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        executor.spin_once(timeout_sec=0.01)
    wall = time.perf_counter() - t0
    call(stop, SetBool.Request(data=True))
    executor.shutdown()
    recorder.destroy_node()
    bridge.destroy_node()
    rclpy.shutdown(context=ctx)
    with open_bag(bag) as reader:
        size_mb = sum(f.stat().st_size for f in Path(bag).iterdir()) / 1e6
        messages = reader.message_count
    per_topic = {t: {'messages': len(v), 'ms_median': 1e3 * float(np.median(v)),
                     'ms_p99': 1e3 * float(np.percentile(v, 99))} for t, v in spent.items()}
    busy = sum(sum(v) for v in spent.values())
    return {'storage': storage, 'camera': size, 'wall_s': wall, 'messages': messages,
            'bag_mb_per_s': size_mb / wall, 'recorder_core_share': busy / wall, 'topics': per_topic}


def markdown(rows: list) -> str:
    cells = []
    for r in rows:
        image = r['topics'].get('/camera/color/image_raw', {'ms_median': float('nan'), 'ms_p99': float('nan')})
        others = [v['ms_median'] for t, v in r['topics'].items() if t != '/camera/color/image_raw']
        cells.append([r['storage'], f"{r['camera']}x{r['camera']}", f"{r['bag_mb_per_s']:.2f}",
                      f"{100 * r['recorder_core_share']:.1f} %", f"{image['ms_median']:.2f} / {image['ms_p99']:.2f}",
                      f'{np.median(others):.3f}'])
    return table(['storage', 'camera', 'bag MB/s', 'recorder share of a core', 'image ms (median / p99)',
                  'other topics ms (median)'], cells)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('out/bench'))
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--size', type=int, default=200)
    parser.add_argument('--storage', nargs='+', default=['sqlite3', 'mcap'])
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv or sys.argv)[1:])
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for storage in args.storage:
            rows.append(measure(args.seconds, args.size, storage, Path(tmp) / storage))
            print(markdown(rows[-1:]).splitlines()[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'recorder.json').write_text(json.dumps(rows, indent=2) + '\n')
    (args.out / 'recorder.md').write_text(markdown(rows))
    print(markdown(rows))
    print(f'wrote {args.out}/recorder.json and recorder.md')
