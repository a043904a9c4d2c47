"""Reading a scene as the operator plans from it: where a block is, which blocks can be grasped,
stacked or pushed into the drawer, free spots on a surface.
"""

import math

import numpy as np

from taksie_common.scene_state import BLOCKS, BlockState, SceneState
from taksie_common.tasks import STACK_DZ
from taksie_sim_bridge import assets

from .desk import DRAWER_PUSH_Y, DRAWER_Z, TABLE_REGION, TABLE_Z, TRAY_Z, can_grasp, uniform, vec


def where(block: BlockState) -> str:
    """'table', 'slider', 'drawer' (or 'robot', 'stacked'): what a block rests on."""
    c = block.contacts
    for surface in ('robot', 'drawer', 'slider', 'table'):
        if surface in c:
            return surface
    if c & set(BLOCKS):
        return 'stacked'
    z = block.pos[2]
    if z < -0.05:
        return 'drawer'
    if z > TABLE_Z + assets.BLOCK_SIZE / 2:
        return 'stacked'
    x, y = block.pos[:2]
    tray = assets.TRAY_X[0] <= x <= assets.TRAY_X[1] and assets.TRAY_Y[0] <= y <= assets.TRAY_Y[1]
    return 'slider' if tray else 'table'


def level(surface: str) -> str:
    return {'stacked': 'table'}.get(surface, surface)


def graspable_on_table(state: SceneState) -> list:
    """Blocks resting on the desk top with room for the open fingers, in a reachable spot."""
    (x0, x1), (y0, y1) = TABLE_REGION
    out = []
    for name in BLOCKS:
        b = state.blocks.get(name)
        if b is None or where(b) != 'table' or 'robot' in b.contacts:
            continue
        if not (x0 - 0.01 <= b.pos[0] <= x1 + 0.01 and y0 - 0.01 <= b.pos[1] <= y1 + 0.01):
            continue
        if any(np.linalg.norm(b.pos[:2] - o.pos[:2]) < 0.10 for n, o in state.blocks.items()
               if n != name and abs(o.pos[2] - b.pos[2]) < 0.08):
            continue
        if can_grasp(state, b.pos, b.yaw, margin=0.006):
            out.append(name)
    return out


def stack_in(state: SceneState) -> tuple:
    """(top, bottom) of a stack of two blocks, by their positions."""
    for top in BLOCKS:
        for bottom in BLOCKS:
            if top == bottom or top not in state.blocks or bottom not in state.blocks:
                continue
            t, b = state.blocks[top].pos, state.blocks[bottom].pos
            if t[2] > b[2] + STACK_DZ and np.linalg.norm(t[:2] - b[:2]) < 0.03:
                return top, bottom
    raise ValueError('no stack of two blocks in the scene')


def drawer_push_candidate(state: SceneState) -> str:
    """The block on the desk top nearest its front edge, in line with the open drawer."""
    best = None
    for name in BLOCKS:
        b = state.blocks.get(name)
        if b is None or where(b) != 'table':
            continue
        if DRAWER_PUSH_Y[0] - 0.005 <= b.pos[1] <= DRAWER_PUSH_Y[1] + 0.005 and b.pos[0] < 0.53:
            if best is None or b.pos[0] < state.blocks[best].pos[0]:
                best = name
    if best is None:
        raise ValueError('no block on the desk top in front of the open drawer')
    return best


def free_spot(rng, state: SceneState, region: tuple, surface: str, exclude: str = '',
               near=None, dist=(0.0, 1.0), clearance: float = 0.09) -> np.ndarray:
    """A random (x, y, z) in `region` on `surface`, `clearance` from every other block there."""
    (x0, x1), (y0, y1) = region
    z = {'table': TABLE_Z, 'slider': TRAY_Z, 'drawer': DRAWER_Z}[surface]
    others = [b.pos[:2] for n, b in state.blocks.items()
              if n != exclude and level(where(b)) == surface]
    best, best_gap = None, -1.0
    for _ in range(200):
        if near is not None:
            a, r = uniform(rng, -math.pi, math.pi), uniform(rng, *dist)
            xy = np.asarray(near[:2]) + r * vec(math.cos(a), math.sin(a))
            if not (x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1):
                continue
        else:
            xy = vec(uniform(rng, x0, x1), uniform(rng, y0, y1))
        gap = min((float(np.linalg.norm(xy - o)) for o in others), default=1.0)
        if gap >= clearance:
            return vec(xy[0], xy[1], z)
        if gap > best_gap:
            best, best_gap = xy, gap
    if best is None:
        raise ValueError(f'no free spot on the {surface} in {region}')
    return vec(best[0], best[1], z)


def in_box(xy, box) -> bool:
    (x0, x1), (y0, y1) = box
    return x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1
