"""Benchmark: how hard the pose controller presses when its target lies inside the desk.

    ros2 run taksie_sim_bridge contact [--out out/contact] [--depths 0 1 2 5 10 20 30]
                                       [--pose-control impedance position]

For each way of tracking pose targets, the ROS-free `Bridge` lowers the TCP onto the desk at 15 mm/s until the net contact
force passes 2 N, then holds pose targets each depth (mm) below that contact height for one
second. Per depth: the mean contact force over the last quarter second, the peak, and how far the
TCP actually went down (and the reflex, if one stopped it: the bridge recovers before the next
depth). The force per mm of target penetration is the controller's contact
stiffness: the Cartesian impedance controller (what `/target_pose` stands for) gives its
configured stiffness, the stiff joint position loop far more. The contact reflex's threshold
is lifted to 1000 N for the measurement. Writes contact.json and contact.md to --out.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from taksie_common.report import table

from .core import POSE_CONTROLS, Bridge, BridgeConfig, Mode

TOUCH_N = 2.0  # N: the lowering stops at the first contact above this
SPOT = (0.45, -0.25)  # m, base frame: a free patch of the desk in every scene
LOWER_STEP = 0.0005  # m the target goes down per LOWER_PERIOD
LOWER_PERIOD = 1 / 30  # s: 15 mm/s


def press(depths_mm: list, seed: int = 0, pose_control: str = 'impedance') -> dict:
    config = BridgeConfig(max_contact_force=1000.0, pose_control=pose_control)
    bridge = Bridge(config, seed=seed)  # the scene of seed
    rate = round(bridge.config.physics_rate)
    pos, quat = bridge.tcp_pose()
    target = np.array([SPOT[0], SPOT[1], pos[2]])
    for _ in range(3 * rate):  # over the spot, well above the desk
        bridge.command_pose(target, quat, 'base')
        bridge.step()
    contact_z = None
    while target[2] > pos[2] - 0.8:
        target[2] -= LOWER_STEP
        bridge.command_pose(target, quat, 'base')
        for _ in range(round(rate * LOWER_PERIOD)):
            bridge.step()
        if bridge.world.external_force() > TOUCH_N:
            contact_z = float(bridge.tcp_pose()[0][2])
            break
    if contact_z is None:
        raise RuntimeError('the TCP never touched the desk')
    rows = []
    for depth in depths_mm:
        target[2] = contact_z - depth / 1000
        forces = []
        for _ in range(rate):
            bridge.command_pose(target, quat, 'base')
            bridge.step()
            forces.append(bridge.world.external_force())
            if bridge.mode is Mode.REFLEX:
                break
        rows.append({'depth_mm': depth, 'force_mean_n': float(np.mean(forces[-rate // 4:])),
                     'force_max_n': float(np.max(forces)),
                     'tcp_below_contact_mm': 1000 * (contact_z - float(bridge.tcp_pose()[0][2])),
                     'reflex': ', '.join(bridge.errors) or None})
        bridge.recover()
    bridge.close()
    return {'pose_control': pose_control, 'contact_z_m': contact_z, 'rows': rows}


def markdown(results: list) -> str:
    return table(['pose control', 'target below contact (mm)', 'force, last 0.25 s (N)', 'peak (N)',
                  'TCP below contact (mm)', 'reflex'],
                 [[result['pose_control'], f"{r['depth_mm']:g}", f"{r['force_mean_n']:.1f}", f"{r['force_max_n']:.1f}",
                   f"{r['tcp_below_contact_mm']:.1f}", r['reflex'] or ''] for result in results for r in result['rows']])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('out/contact'))
    parser.add_argument('--depths', type=float, nargs='+', default=[0, 1, 2, 5, 10, 20, 30],
                        help='target depths below the contact height (mm)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--pose-control', nargs='+', choices=POSE_CONTROLS, default=list(POSE_CONTROLS))
    args = parser.parse_args(argv)
    results = [press(args.depths, args.seed, mode) for mode in args.pose_control]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'contact.json').write_text(json.dumps(results, indent=2) + '\n')
    (args.out / 'contact.md').write_text(markdown(results))
    print(markdown(results))
    print(f'wrote {args.out}/contact.json and contact.md')
    return 0


if __name__ == '__main__':
    sys.exit(main())
