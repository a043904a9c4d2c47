"""Benchmark: the evaluator's time per camera frame (message -> similarity), per encoder.

    ros2 run taksie_evaluator bench [--out out/bench] [--frames 300] [--size 200]

Times what the node does for each frame: decode the sensor_msgs/Image, embed it, compare with
the subgoal, decide. The evaluator must keep up with the camera: median at most 10 ms a frame.
Encoders of the shapes the project uses, with random weights (speed does not depend on them).
Writes evaluator.json and evaluator.md to --out.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from taksie_common import messages
from taksie_common.report import table
from taksie_learning.representation import EncoderConfig, build_encoder
from taksie_ros import convert

from .core import ProgressEvaluator

ENCODERS = {'tcn 64 px (in-domain shape)': EncoderConfig(kind='tcn', input_size=64),
            'pixels 32 px': EncoderConfig(kind='pixels'),
            'r3m resnet18 224 px': EncoderConfig(kind='r3m', arch='resnet18')}


def measure(config: EncoderConfig, frames: int, size: int) -> dict:
    ev = ProgressEvaluator(build_encoder(config, random_init=True))
    rng = np.random.default_rng(0)
    ev.set_subgoal(rng.integers(0, 256, (size, size, 3), dtype=np.uint8))
    msgs = [convert.rgb_to_image(rng.integers(0, 256, (size, size, 3), dtype=np.uint8), k / 30, 'cam')
            for k in range(8)]
    times = []
    for k in range(frames + 10):
        t = time.perf_counter()
        ev.observe(messages.image_to_rgb(msgs[k % len(msgs)]), k / 30)
        if k >= 10:  # warm-up
            times.append(time.perf_counter() - t)
    ms = 1e3 * np.array(times)
    return {'median_ms': float(np.median(ms)), 'p99_ms': float(np.percentile(ms, 99)),
            'frames': frames, 'camera': size}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--out', type=Path, default=Path('out/bench'))
    ap.add_argument('--frames', type=int, default=300)
    ap.add_argument('--size', type=int, default=200)
    args = ap.parse_args(argv)
    rows = {}
    for name, config in ENCODERS.items():
        rows[name] = measure(config, args.frames if 'r3m' not in name else max(20, args.frames // 10),
                             args.size)
        print(f'{name}: median {rows[name]["median_ms"]:.2f} ms, p99 {rows[name]["p99_ms"]:.2f} ms',
              flush=True)
    lines = [table(['encoder', f'ms per {args.size}x{args.size} frame, median', 'p99'],
                   [[n, f'{r["median_ms"]:.2f}', f'{r["p99_ms"]:.2f}'] for n, r in rows.items()]).rstrip('\n')]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'evaluator.json').write_text(json.dumps(rows, indent=2) + '\n')
    (args.out / 'evaluator.md').write_text('\n'.join(lines) + '\n')
    print('\n'.join(lines))


if __name__ == '__main__':
    sys.exit(main())
