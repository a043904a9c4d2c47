"""The moves the planners are built from: hover, a top-down grasp and lift, placing a held block,
a closed-gripper push along a line.
"""

import math
from dataclasses import replace

import numpy as np

from taksie_common.scene_state import BlockState, SceneState

from .desk import CLOSED, HALF, OPEN, grasp_yaws, hand_hits, uniform, vec, Waypoint


def hover(rng, target: np.ndarray, yaw: float, gripper: float, height=(0.05, 0.11),
          spread: float = 0.03, **kw) -> Waypoint:
    """A point above `target` from which to go down: the approach direction varies with it."""
    a = uniform(rng, -math.pi, math.pi)
    r = uniform(rng, 0.0, spread)
    return Waypoint(target + vec(r * math.cos(a), r * math.sin(a), uniform(rng, *height)), yaw, gripper,
                    tol=0.02, yaw_tol=0.15, free=True, label='hover', **kw)


def grasp_block(rng, state: SceneState, block: BlockState, preferred_yaw: float, lift=(0.08, 0.13),
                hover_height=(0.035, 0.08), approach: Waypoint | None = None, prelude: bool = False,
                sweep=(), dz=(-0.003, 0.006), drift: float = 0.01) -> tuple:
    """Top-down grasp of a block and a lift. Returns (waypoints, hand yaw, the TCP's height above
    the block's centre). The hand yaw is the one nearest `preferred_yaw` at which the hand fits
    on the way down, at the grasp and lifted (and, with `sweep`, turning by those angles)."""
    jitter = uniform(rng, -0.08, 0.08)
    dz = uniform(rng, *dz)
    up = uniform(rng, *lift)
    h = uniform(rng, *hover_height)
    off_along, off_across = uniform(rng, -0.004, 0.004), uniform(rng, -0.005, 0.005)
    a, r = uniform(rng, -math.pi, math.pi), uniform(rng, 0.0, 0.03)
    hover_off = vec(r * math.cos(a), r * math.sin(a), h)
    lift_off = vec(uniform(rng, -drift, drift), uniform(rng, -drift, drift), up)
    centre = block.pos + vec(0, 0, dz)

    def grasp_point(yaw: float) -> np.ndarray:
        return centre + off_along * vec(-math.sin(yaw), math.cos(yaw), 0) \
            + off_across * vec(math.cos(yaw), math.sin(yaw), 0)

    def fits(yaw: float, hover_at: np.ndarray) -> bool:
        p = grasp_point(yaw)
        checks = [(p, OPEN, 0.0), (p + vec(0, 0, 0.02), OPEN, 0.0), (p + hover_at, OPEN, 0.0),
                  (p + lift_off, CLOSED, 0.0)] + [(p + lift_off, CLOSED, d) for d in sweep]
        return not any(hand_hits(state, q, yaw + d, w, 0.008) for q, w, d in checks)

    cands = [g + jitter for g in grasp_yaws(block.yaw, preferred_yaw)]
    yaw = next((g for g in cands if fits(g, hover_off)), None)
    if yaw is None:  # straight down from above, then
        hover_off = vec(0, 0, h)
        yaw = next((g for g in cands if fits(g, hover_off)), cands[0])
    p = grasp_point(yaw)
    wps = [] if approach is None else [approach]
    wps += [Waypoint(p + hover_off, yaw, OPEN, tol=0.02, yaw_tol=0.15, free=True, label='hover'),
            Waypoint(p + vec(0, 0, uniform(rng, 0.012, 0.025)), yaw, OPEN, tol=0.01, label='pre-grasp'),
            Waypoint(p, yaw, OPEN, tol=0.004, yaw_tol=0.05, cap=0.07, label='grasp'),
            Waypoint(p, yaw, CLOSED, tol=0.01, yaw_tol=0.2, wait_gripper=True,
                     dwell=uniform(rng, 0.0, 0.15), label='close'),
            Waypoint(p + lift_off, yaw, CLOSED, tol=0.012, yaw_tol=0.15, dwell=uniform(rng, 0.0, 0.2),
                     cap=0.18, label='lift')]
    if prelude:
        wps = [replace(w, prelude=True) for w in wps]
    return wps, yaw, dz


def place_held(rng, spot: np.ndarray, yaw: float, surface_z: float, dz: float,
               carry_z: float, via: list = (), gap=(0.004, 0.015), retreat=(0.025, 0.06),
               width: float = OPEN) -> list:
    """Carry the held block (grasped with the TCP `dz` above its centre) at `carry_z` over
    `spot`, set it down on the surface at height `surface_z` and let go."""
    above = vec(spot[0], spot[1], carry_z)
    release_z = surface_z + HALF + uniform(rng, *gap) + dz
    wps = [Waypoint(p, yaw, CLOSED, tol=0.02, yaw_tol=0.15, cap=0.18, label='carry') for p in via]
    wps += [Waypoint(above, yaw, CLOSED, tol=0.01, yaw_tol=0.06, cap=0.18, label='over'),
            Waypoint(vec(spot[0], spot[1], release_z), yaw, CLOSED, tol=0.005, cap=0.10,
                     label='set down'),
            Waypoint(vec(spot[0], spot[1], release_z), yaw, width, tol=0.012, yaw_tol=0.2,
                     wait_gripper=True, dwell=uniform(rng, 0.05, 0.3), label='release'),
            Waypoint(vec(spot[0], spot[1], release_z + uniform(rng, *retreat)), yaw, width, tol=0.015,
                     yaw_tol=0.2, label='retreat')]
    return wps


def push_line(rng, start: np.ndarray, end: np.ndarray, yaw: float, hover_height=(0.04, 0.09),
              retreat=(0.02, 0.05), speed: float = 1.0, cap: float = 0.12) -> list:
    """Closed-gripper push: above `start`, down to it, along to `end`, back off a little and up."""
    d = end - start
    back = -d / max(np.linalg.norm(d), 1e-9) * uniform(rng, 0.005, 0.02)
    return [hover(rng, start, yaw, CLOSED, hover_height, spread=0.015, wait_gripper=True),
            Waypoint(start, yaw, CLOSED, tol=0.005, yaw_tol=0.06, cap=0.08, label='at contact'),
            Waypoint(end, yaw, CLOSED, speed=speed, tol=0.006, yaw_tol=0.1, cap=cap, label='push'),
            Waypoint(end + back + vec(0, 0, uniform(rng, *retreat)), yaw, CLOSED, tol=0.015,
                     yaw_tol=0.2, label='retreat')]
