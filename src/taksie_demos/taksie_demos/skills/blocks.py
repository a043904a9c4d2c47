"""Planners for the blocks: lift, rotate, push sideways, push off the desk's edge into the drawer,
place a held block, stack, unstack.
"""

import math
from dataclasses import replace

import numpy as np

from taksie_common.scene_state import BlockState, SceneState
from taksie_sim_bridge import assets

from .desk import (CABINET_Z, CLOSED, DRAWER_X, DRAWER_Y, DROP, HALF, OPEN, PROBE_ACROSS, PROBE_ALONG,
                   TABLE_REGION, TABLE_Z, TIP, TRAY_SPOT, clear_yaw, grasp_yaws, hand_hits, path_clear,
                   uniform, vec, Waypoint)
from .moves import grasp_block, place_held, push_line
from .reach import nearest, start_pose
from .scene import drawer_push_candidate, free_spot, graspable_on_table, stack_in


DRAWER_GRASP_DZ = (0.008, 0.012)  # grasp blocks in the drawer high: the palm clears its walls


def lift(rng, state: SceneState, name: str, surface: str) -> list:
    """Grasp the block from the desk top, the cabinet tray or the open drawer and lift it."""
    block = state.blocks[name]
    if surface == 'table':
        wps, _, _ = grasp_block(rng, state, block, uniform(rng, -0.6, 0.6), lift=(0.065, 0.11))
        return wps
    if surface == 'slider':  # down between the cabinet walls, over the door
        wps, yaw, _ = grasp_block(rng, state, block, 0.0, lift=(0.08, 0.12),
                                  hover_height=(0.07, 0.11))
        start, start_yaw = start_pose(state)
        if not path_clear(state, start, start_yaw, wps[0].pos, yaw, OPEN):  # up and over, then
            via = vec(0.56, block.pos[1] + uniform(rng, -0.04, 0.04), CABINET_Z + uniform(rng, 0.0, 0.03))
            wps = [Waypoint(via, yaw, OPEN, tol=0.03, yaw_tol=0.3, free=True,
                            label='in front of the cabinet'),
                   replace(wps[0], pos=vec(*wps[0].pos[:2], max(wps[0].pos[2], CABINET_Z - 0.02)))
                   ] + wps[1:]
        return wps
    # In the open drawer, in front of the desk's edge, near the base: from just above it, down.
    wps, _, _ = grasp_block(rng, state, block, 0.0, lift=(0.07, 0.10), hover_height=(0.08, 0.11),
                            dz=DRAWER_GRASP_DZ)
    wps[0] = replace(wps[0], pos=vec(block.pos[0] + uniform(rng, -0.01, 0.005),
                                    block.pos[1] + uniform(rng, -0.02, 0.02), wps[0].pos[2]))
    return wps


def turn_sweep(turn: float) -> tuple:
    return tuple(turn * f for f in (0.25, 0.5, 0.75, 1.0))


def rotate(rng, state: SceneState, name: str, sign: int) -> list:
    """Grasp the block, lift it a little, turn it by about a quarter turn (`sign` + is left,
    counter-clockwise seen from above), set it down and let go."""
    block = state.blocks[name]
    turn = sign * uniform(rng, math.radians(75), math.radians(100))
    wps, yaw, dz = grasp_block(rng, state, block, -turn / 2 + uniform(rng, -0.3, 0.3), lift=(0.008, 0.02),
                               hover_height=(0.035, 0.07), sweep=turn_sweep(turn), drift=0.012)
    up = wps[-1].pos
    turned = yaw + turn
    down = vec(up[0], up[1], block.pos[2] - DROP + dz + uniform(rng, 0.002, 0.006))
    wps[-1] = replace(wps[-1], dwell=0.0, label='lift a little')
    wps += [Waypoint(up, turned, CLOSED, tol=0.01, yaw_tol=0.06, cap=0.1, label='turn'),
            Waypoint(down, turned, CLOSED, tol=0.005, yaw_tol=0.08, cap=0.06, label='set down'),
            Waypoint(down, turned, OPEN, tol=0.012, yaw_tol=0.2, wait_gripper=True,
                     dwell=uniform(rng, 0.05, 0.25), label='release'),
            Waypoint(down + vec(0, 0, uniform(rng, 0.025, 0.06)), turned, OPEN, tol=0.015, yaw_tol=0.2,
                     label='retreat')]
    return wps


def push_block_line(block: BlockState, sign: int, yaw: float, dx=0.0, gap=0.015, dist=0.15,
                    z=TIP + 0.012) -> tuple:
    """(start, end) of the TCP to push `block` by `dist` along `sign` * y, hand at `yaw`."""
    reach = abs(math.cos(yaw)) * PROBE_ALONG + abs(math.sin(yaw)) * PROBE_ACROSS
    corner = HALF * (abs(math.cos(block.yaw)) + abs(math.sin(block.yaw)))
    x = block.pos[0] + dx
    start = vec(x, block.pos[1] - sign * (corner + reach + gap), z)
    end = vec(x, block.pos[1] + sign * (dist - HALF - reach), z)
    return start, end


def push_fits(state: SceneState, start, end, yaw: float, margin: float = 0.006) -> bool:
    return not any(hand_hits(state, start + f * (end - start) + vec(0, 0, dz), yaw, CLOSED, margin)
                   for f, dz in ((0, 0.04), (0, 0), (0.5, 0), (1, 0), (1, 0.04)))


def push_block(rng, state: SceneState, name: str, sign: int) -> list:
    """Push the block along `sign` * y with the closed gripper against its side."""
    block = state.blocks[name]
    first = math.pi / 2 if rng.random() < 0.7 else 0.0
    jitter = uniform(rng, -0.2, 0.2)
    dx, gap, dist = uniform(rng, -0.006, 0.006), uniform(rng, 0.01, 0.02), uniform(rng, 0.13, 0.17)
    z = TIP + uniform(rng, 0.009, 0.016)
    other = math.pi / 2 - first
    for yaw in (first + jitter, first, first - jitter, other + jitter, other, other - jitter):
        start, end = push_block_line(block, sign, yaw, dx, gap, dist, z)
        if push_fits(state, start, end, yaw):
            break
    else:
        yaw = first + jitter
        start, end = push_block_line(block, sign, yaw, dx, gap, dist, z)
    end = end + vec(uniform(rng, -0.008, 0.008), 0, 0)
    return push_line(rng, start, end, yaw, cap=0.12)


def drawer_push_line(block: BlockState, yaw: float, dy=0.0, gap=0.015, z=TIP + 0.012,
                     past=0.006) -> tuple:
    """(start, end) of the TCP to push `block` off the desk's front edge, toward the robot."""
    corner = HALF * (abs(math.cos(block.yaw)) + abs(math.sin(block.yaw)))
    start = vec(block.pos[0] + corner + PROBE_ACROSS + gap, block.pos[1] + dy, z)
    end = vec(assets.DESK_X[0] + PROBE_ACROSS - past, block.pos[1] + dy, z)
    return start, end


def push_into_drawer(rng, state: SceneState) -> list:
    """Push the block nearest the desk's front edge off it, into the open drawer below."""
    name = drawer_push_candidate(state)
    block = state.blocks[name]
    jitter = uniform(rng, -0.2, 0.2)
    dy, gap, past = uniform(rng, -0.006, 0.006), uniform(rng, 0.01, 0.02), uniform(rng, 0.0, 0.012)
    z = TIP + uniform(rng, 0.009, 0.016)
    for yaw in (jitter, jitter / 2, 0.0):
        start, end = drawer_push_line(block, yaw, dy, gap, z, past)
        if push_fits(state, start, end, yaw):
            break
    return push_line(rng, start, end + vec(0, uniform(rng, -0.005, 0.005), 0), yaw, cap=0.13,
                     retreat=(0.03, 0.06))


def _set_down_yaw(state: SceneState, spot: np.ndarray, z: float, yaws, width: float):
    """The first of `yaws` at which the open hand fits at `spot` at TCP height `z`, and above."""
    return clear_yaw(state, [(vec(spot[0], spot[1], z), width, 0.0),
                             (vec(spot[0], spot[1], z + 0.06), width, 0.0)], yaws)


def place(rng, state: SceneState, surface: str) -> list:
    """Prelude: grasp a free block from the desk top and lift it; then carry and set it down."""
    free = graspable_on_table(state)
    if not free:
        raise ValueError('no graspable block on the desk top to place')
    name = nearest(state, free)[0]
    block = state.blocks[name]
    width = uniform(rng, 0.065, 0.08)
    if surface == 'slider':
        carry = CABINET_Z + uniform(rng, 0.0, 0.03)
        wps, yaw, dz = grasp_block(rng, state, block, uniform(rng, -0.5, 0.5),
                                   lift=(carry - block.pos[2],) * 2, prelude=True)
        floor, region = assets.TRAY_FLOOR_Z, TRAY_SPOT
    else:  # the open drawer: down in front of the desk's edge
        carry = uniform(rng, 0.08, 0.11)
        wps, yaw, dz = grasp_block(rng, state, block, uniform(rng, -0.5, 0.5),
                                   lift=(carry - block.pos[2],) * 2, prelude=True)
        carry = uniform(rng, -0.03, 0.0)  # over the open drawer, about the desk top's height
        floor = assets.DRAWER_FLOOR_Z
        region = ((max(assets.DESK_X[0] - state.drawer + 0.045, DRAWER_X[0]), DRAWER_X[1]), DRAWER_Y)
    gap = (0.004, 0.015) if surface == 'slider' else (0.025, 0.045)
    jitter = uniform(rng, -0.12, 0.12)
    spot, yaw_in = None, None
    for _ in range(30):
        spot = free_spot(rng, state, region, surface, exclude=name)
        yaw_in = _set_down_yaw(state, spot, floor + HALF + gap[0] + dz,
                               (jitter, jitter / 2, 0.0), width)
        if yaw_in is not None:
            break
    yaw_in = 0.0 if yaw_in is None else yaw_in
    via = []
    if surface == 'slider':
        via = [vec(0.56 + uniform(rng, -0.02, 0.01), spot[1] + uniform(rng, -0.03, 0.03), carry)]
    return wps + place_held(rng, spot, yaw_in, floor, dz, carry, via=via, gap=gap,
                            retreat=(0.03, 0.07), width=width)


def stack(rng, state: SceneState) -> list:
    """Take the block nearest the hand and set it on the nearest other one, faces lined up."""
    names = graspable_on_table(state)
    if len(names) < 2:
        raise ValueError('fewer than two graspable blocks on the desk top to stack')
    top = nearest(state, names)[0]
    bottoms = [n for n in names if n != top and _stackable_on(state, n)] or \
        [n for n in names if n != top]
    t = state.blocks[top]
    bottom = min(bottoms, key=lambda n: float(np.linalg.norm(state.blocks[n].pos - t.pos)))
    b = state.blocks[bottom]
    wps, yaw, dz = grasp_block(rng, state, t, uniform(rng, -0.5, 0.5), lift=(0.075, 0.10))
    carry = wps[-1].pos[2]
    width = uniform(rng, 0.06, 0.08)
    surface_z = b.pos[2] - DROP + HALF
    jitter = uniform(rng, -0.08, 0.08)
    yaws = [g + jitter for g in grasp_yaws(b.yaw, yaw)]  # faces lined up with the lower block's
    yaw_on = _set_down_yaw(state, b.pos, surface_z + HALF + dz, yaws, width)
    yaw_on = yaws[0] if yaw_on is None else yaw_on
    spot = b.pos + vec(uniform(rng, -0.004, 0.004), uniform(rng, -0.004, 0.004), 0)
    wps[-1] = replace(wps[-1], dwell=0.0)
    return wps + place_held(rng, spot, yaw_on, surface_z, dz, carry, gap=(0.003, 0.008),
                            width=width)


def _stackable_on(state: SceneState, name: str) -> bool:
    b = state.blocks[name]
    z = b.pos[2] - DROP + assets.BLOCK_SIZE + HALF
    return _set_down_yaw(state, b.pos, z, grasp_yaws(b.yaw, 0.0), OPEN) is not None


def unstack(rng, state: SceneState) -> list:
    """Take the top block off the stack and set it down on the desk top nearby."""
    top, bottom = stack_in(state)
    t = state.blocks[top]
    wps, yaw, dz = grasp_block(rng, state, t, uniform(rng, -0.5, 0.5), lift=(0.04, 0.07),
                               hover_height=(0.04, 0.08))
    carry = wps[-1].pos[2]
    wps[-1] = replace(wps[-1], dwell=0.0)
    width = uniform(rng, 0.06, 0.08)
    jitter = uniform(rng, -0.3, 0.3)
    spot, yaw_down = None, None
    for _ in range(30):
        spot = free_spot(rng, state, TABLE_REGION, 'table', exclude=top, near=t.pos,
                          dist=(0.09, 0.15), clearance=0.085)
        yaw_down = _set_down_yaw(state, spot, TABLE_Z + 0.01 + dz,
                                 (yaw + jitter, yaw, yaw - jitter, yaw + math.pi / 2, yaw - math.pi / 2),
                                 width)
        if yaw_down is not None:
            break
    yaw_down = yaw + jitter if yaw_down is None else yaw_down
    return wps + place_held(rng, spot, yaw_down, 0.0, dz, carry, gap=(0.003, 0.01), width=width)
