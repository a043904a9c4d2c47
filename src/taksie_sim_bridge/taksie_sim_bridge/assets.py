"""The sim's models, written as URDF into a cache folder at start-up.

- The FR3 stand-in: pybullet_data's Panda URDF (Apache-2.0, same kinematics as the FR3) with
  FR3 names (`fr3_joint1..7`, `fr3_finger_joint1/2`, `fr3_link*`, `fr3_hand`, `fr3_hand_tcp`),
  FR3 joint ranges and velocities, and its visuals pointed at its collision meshes (PyBullet's tiny
  renderer spends ~17 ms a frame on the 9 MB visual meshes; the collision meshes cost ~2 ms).
- The CALVIN-like desk, built here from boxes: a desk top, a drawer under it that pulls out toward
  the robot, a sliding door in front of a cabinet tray, a push button with its LED, a slide switch
  with its light bulb.
"""

import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

import pybullet_data

from taksie_common import fr3
from taksie_common.scene_state import DRAWER_RANGE, SLIDER_RANGE, SWITCH_RANGE

CACHE = Path.home() / '.cache' / 'taksie'

GREY = (0.75, 0.75, 0.78, 1)
DARK = (0.25, 0.25, 0.28, 1)
WOOD = (0.72, 0.55, 0.38, 1)
WOOD_DARK = (0.55, 0.40, 0.27, 1)
PANEL = (0.86, 0.84, 0.80, 1)
HANDLE = (0.15, 0.15, 0.15, 1)
BLOCK_COLOURS = {'red': (0.85, 0.12, 0.10, 1), 'blue': (0.12, 0.30, 0.85, 1),
                 'pink': (0.95, 0.45, 0.70, 1)}
LED_COLOURS = ((0.10, 0.25, 0.10, 1), (0.10, 1.00, 0.15, 1))  # off, on
BULB_COLOURS = ((0.55, 0.55, 0.50, 1), (1.00, 0.92, 0.25, 1))

BLOCK_SIZE = 0.045  # m, cube edge


# --- FR3 from the Panda URDF --------------------------------------------------------------------

def fr3_urdf() -> Path:
    """Writes (once) and returns the FR3 stand-in URDF."""
    src = Path(pybullet_data.getDataPath()) / 'franka_panda' / 'panda.urdf'
    text = src.read_text()
    meshes = src.parent / 'meshes'

    def low_poly(match: re.Match) -> str:
        return match.group(0).replace('meshes/visual/', 'meshes/collision/')

    text = re.sub(r'<visual>.*?</visual>', low_poly, text, flags=re.S)
    text = text.replace('package://meshes/', f'{meshes}/')
    for i in range(7):
        lo, hi, vel = fr3.JOINT_LOWER[i], fr3.JOINT_UPPER[i], fr3.JOINT_VELOCITY[i]
        text = re.sub(rf'(<joint name="panda_joint{i + 1}".*?<limit effort="[^"]+") lower="[^"]+" '
                      rf'upper="[^"]+" velocity="[^"]+"',
                      rf'\g<1> lower="{lo}" upper="{hi}" velocity="{vel}"', text, flags=re.S)
    text = text.replace('panda_grasptarget_hand', 'fr3_hand_tcp_joint')
    text = text.replace('panda_grasptarget', 'fr3_hand_tcp')
    text = re.sub(r'(<joint name="fr3_hand_tcp_joint".*?xyz=")0 0 0.105(")',
                  rf'\g<1>0 0 {fr3.HAND_TCP_OFFSET}\g<2>', text, flags=re.S)
    text = text.replace('panda_', 'fr3_').replace('name="panda"', 'name="fr3"')
    return _write('fr3', text)


# --- the desk -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Box:
    size: tuple
    xyz: tuple
    rgba: tuple


def _geometry(shape: str, xyz: tuple) -> str:
    return f'<origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}"/><geometry>{shape}</geometry>'


def _link(name: str, boxes: list, mass: float = 0.0, spheres: tuple = ()) -> str:
    parts = [f'<link name="{name}">',
             f'<inertial><mass value="{mass}"/><inertia ixx="0.001" iyy="0.001" izz="0.001" '
             'ixy="0" ixz="0" iyz="0"/></inertial>']
    for i, b in enumerate(boxes):
        shape = f'<box size="{b.size[0]} {b.size[1]} {b.size[2]}"/>'
        parts.append(f'<visual>{_geometry(shape, b.xyz)}<material name="{name}_{i}">'
                     f'<color rgba="{" ".join(map(str, b.rgba))}"/></material></visual>')
        parts.append(f'<collision>{_geometry(shape, b.xyz)}</collision>')
    for i, (radius, xyz, rgba) in enumerate(spheres):
        shape = f'<sphere radius="{radius}"/>'
        parts.append(f'<visual>{_geometry(shape, xyz)}<material name="{name}_s{i}">'
                     f'<color rgba="{" ".join(map(str, rgba))}"/></material></visual>')
        parts.append(f'<collision>{_geometry(shape, xyz)}</collision>')
    parts.append('</link>')
    return '\n'.join(parts)


def _joint(name: str, kind: str, child: str, axis=(1, 0, 0), limits=(0.0, 0.0)) -> str:
    limit = (f'<limit lower="{limits[0]}" upper="{limits[1]}" effort="200" velocity="1"/>'
             if kind == 'prismatic' else '')
    return (f'<joint name="{name}" type="{kind}"><parent link="desk"/><child link="{child}"/>'
            f'<origin xyz="0 0 0"/><axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>{limit}</joint>')


def box_between(lo: tuple, hi: tuple, rgba: tuple) -> Box:
    """A box given by two opposite corners."""
    size = tuple(round(h - l, 4) for l, h in zip(lo, hi))
    xyz = tuple(round((h + l) / 2, 4) for l, h in zip(lo, hi))
    return Box(size, xyz, rgba)


# Layout (base frame, metres). The desk top is at z = 0, the robot's mounting plane.
DESK_X = (0.40, 0.85)
DESK_Y = (-0.55, 0.55)
DRAWER_Y = (-0.05, 0.25)
TRAY_X, TRAY_Y = (0.63, 0.77), (-0.42, 0.02)
DOOR_WIDTH = 0.22
BUTTON_XY = (0.50, -0.45)
SWITCH_XY = (0.48, 0.40)
LED_XYZ = (0.80, -0.30, 0.17)
BULB_XYZ = (0.80, -0.10, 0.19)
BLOCK_REGION = ((0.45, 0.58), (-0.30, 0.30))  # x, y where blocks start on the desk top
DRAWER_INSIDE = ((0.42, 0.62), (-0.02, 0.22))  # x, y of the drawer floor when it is closed
DRAWER_FLOOR_Z = -0.155
TRAY_FLOOR_Z = 0.015


def desk_links() -> dict:
    """Link name -> (boxes, spheres): what each part of the desk is made of."""
    x0, x1 = DESK_X
    y0, y1 = DESK_Y
    dy0, dy1 = DRAWER_Y
    tx0, tx1 = TRAY_X
    ty0, ty1 = TRAY_Y
    bx, by = BUTTON_XY
    sx, sy = SWITCH_XY
    desk = [
        box_between((x0, y0, -0.04), (x1, y1, 0.0), WOOD),  # top
        box_between((x0, y0, -0.75), (x1, dy0 - 0.02, -0.04), WOOD_DARK),  # carcass right of drawer
        box_between((x0, dy1 + 0.02, -0.75), (x1, y1, -0.04), WOOD_DARK),  # carcass left of drawer
        box_between((x0 + 0.05, dy0 - 0.02, -0.75), (x1, dy1 + 0.02, -0.19), WOOD_DARK),  # below
        box_between((-0.12, -0.12, -0.75), (0.10, 0.12, 0.0), DARK),  # robot stand
    ]
    tray = [box_between((tx0, ty0, 0.0), (tx1, ty1, TRAY_FLOOR_Z), PANEL)]
    cabinet = [
        box_between((tx1, ty0 - 0.02, 0.0), (tx1 + 0.03, ty1 + 0.02, 0.15), PANEL),  # back wall
        box_between((tx0, ty0 - 0.02, 0.0), (tx1, ty0, 0.13), PANEL),  # right wall
        box_between((tx0, ty1, 0.0), (tx1, ty1 + 0.02, 0.13), PANEL),  # left wall
        box_between((tx0 - 0.035, ty0 - 0.02, 0.0), (tx0 - 0.005, ty0, 0.10), GREY),  # door rail end
        box_between((bx - 0.03, by - 0.03, 0.0), (bx + 0.03, by + 0.03, 0.02), DARK),  # button base
        box_between((sx - 0.03, sy - 0.025, 0.0), (sx + 0.03, sy + 0.105, 0.015), DARK),  # switch rail
        box_between((LED_XYZ[0] - 0.03, LED_XYZ[1] - 0.03, 0.15),
                    (LED_XYZ[0] + 0.02, LED_XYZ[1] + 0.03, LED_XYZ[2] - 0.01), DARK),  # LED mount
        box_between((BULB_XYZ[0] - 0.01, BULB_XYZ[1] - 0.01, 0.15),
                    (BULB_XYZ[0] + 0.01, BULB_XYZ[1] + 0.01, BULB_XYZ[2] - 0.02), DARK),  # bulb stem
    ]
    fx = x0 - 0.02  # drawer front panel, facing the robot
    drawer = [
        box_between((fx, dy0, -0.165), (x0, dy1, -0.045), PANEL),  # front
        box_between((x0, dy0, -0.165), (x0 + 0.26, dy1, DRAWER_FLOOR_Z), PANEL),  # floor
        box_between((x0, dy0, DRAWER_FLOOR_Z), (x0 + 0.26, dy0 + 0.01, -0.09), PANEL),  # right
        box_between((x0, dy1 - 0.01, DRAWER_FLOOR_Z), (x0 + 0.26, dy1, -0.09), PANEL),  # left
        box_between((x0 + 0.25, dy0, DRAWER_FLOOR_Z), (x0 + 0.26, dy1, -0.09), PANEL),  # back
        box_between((fx - 0.045, 0.085, -0.115), (fx - 0.015, 0.115, -0.08), HANDLE),  # knob
        box_between((fx - 0.015, 0.09, -0.11), (fx, 0.11, -0.085), HANDLE),  # knob stem
    ]
    dx = tx0 - 0.03  # door plane, in front of the tray
    door = [
        box_between((dx - 0.01, ty0, 0.0), (dx + 0.01, ty0 + DOOR_WIDTH, 0.10), WOOD_DARK),
        box_between((dx - 0.045, ty0 + 0.095, 0.04), (dx - 0.01, ty0 + 0.125, 0.07), HANDLE),
    ]
    button = [box_between((bx - 0.02, by - 0.02, 0.02), (bx + 0.02, by + 0.02, 0.04),
                          (0.85, 0.85, 0.85, 1))]
    switch = [box_between((sx - 0.015, sy - 0.015, 0.015), (sx + 0.015, sy + 0.015, 0.06),
                          (0.85, 0.85, 0.85, 1))]
    led = [box_between((LED_XYZ[0] - 0.02, LED_XYZ[1] - 0.025, LED_XYZ[2] - 0.01),
                       (LED_XYZ[0] + 0.01, LED_XYZ[1] + 0.025, LED_XYZ[2] + 0.01), LED_COLOURS[0])]
    bulb_sphere = ((0.025, BULB_XYZ, BULB_COLOURS[0]),)
    return {'desk': (desk, ()), 'tray': (tray, ()), 'cabinet': (cabinet, ()),
            'drawer': (drawer, ()), 'door': (door, ()), 'button': (button, ()),
            'switch': (switch, ()), 'led': (led, ()), 'bulb': ([], bulb_sphere)}


# Moving parts: link -> (joint kind, axis, range).
DESK_JOINTS = {
    'tray': ('fixed', (1, 0, 0), (0, 0)),
    'cabinet': ('fixed', (1, 0, 0), (0, 0)),
    'drawer': ('prismatic', (-1, 0, 0), DRAWER_RANGE),
    'door': ('prismatic', (0, 1, 0), SLIDER_RANGE),
    'button': ('prismatic', (0, 0, -1), (0.0, 0.025)),
    'switch': ('prismatic', (0, 1, 0), SWITCH_RANGE),
    'led': ('fixed', (1, 0, 0), (0, 0)),
    'bulb': ('fixed', (1, 0, 0), (0, 0)),
}
MOVING_MASS = {'drawer': 1.0, 'door': 1.0, 'button': 0.05, 'switch': 0.05}


def desk_urdf() -> Path:
    links = desk_links()
    parts = ['<?xml version="1.0"?><robot name="calvin_like_desk">']
    desk_boxes, _ = links['desk']
    parts.append(_link('desk', desk_boxes))
    for name, (kind, axis, limits) in DESK_JOINTS.items():
        boxes, spheres = links[name]
        parts.append(_link(name, boxes, MOVING_MASS.get(name, 0.0), spheres))
        parts.append(_joint(f'{name}_joint', kind, name, axis, limits))
    parts.append('</robot>')
    return _write('desk', '\n'.join(parts))


def block_urdf(name: str) -> Path:
    s = BLOCK_SIZE
    boxes = [Box((s, s, s), (0, 0, 0), BLOCK_COLOURS[name])]
    text = (f'<?xml version="1.0"?><robot name="{name}_block">'
            + _link('block', boxes, mass=0.08).replace(
                'ixx="0.001" iyy="0.001" izz="0.001"',
                f'ixx="{0.08 * s * s / 6:.3g}" iyy="{0.08 * s * s / 6:.3g}" izz="{0.08 * s * s / 6:.3g}"')
            + '</robot>')
    return _write(f'{name}_block', text)


def _write(name: str, text: str) -> Path:
    """Content-addressed, so that concurrent processes and stale caches never clash."""
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = CACHE / f'{name}-{digest}.urdf'
    if not path.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f'.{os.getpid()}.tmp')
        tmp.write_text(text)
        tmp.replace(path)
    return path


def handle_position(fixture: str, value: float) -> tuple:
    """Where a fixture's grasp point is, with its joint at `value` (base frame, m)."""
    if fixture == 'drawer':
        return (DESK_X[0] - 0.05 - value, 0.10, -0.0975)
    if fixture == 'slider':
        return (TRAY_X[0] - 0.0575, TRAY_Y[0] + 0.11 + value, 0.055)
    if fixture == 'button':
        return (BUTTON_XY[0], BUTTON_XY[1], 0.04)
    if fixture == 'switch':
        return (SWITCH_XY[0], SWITCH_XY[1] + value, 0.0375)
    raise KeyError(f'unknown fixture {fixture!r}')
