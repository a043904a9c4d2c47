"""The state of the CALVIN-like tabletop, as the sim publishes it and the success detectors read it.

Frame: the robot base (`base`), x forward, y to the robot's left, z up; metres and radians.
"Left" in every task name means +y, which is also left in the over-the-shoulder camera.
Serialised as JSON (the sim's `/sim/scene_state` topic and `/sim/reset` requests).
"""

import json
import math
from dataclasses import dataclass, field

import numpy as np

BLOCKS = ('red', 'blue', 'pink')
SURFACES = ('table', 'drawer', 'slider', 'robot', 'cabinet') + BLOCKS

DRAWER_RANGE = (0.0, 0.24)  # m, 0 = closed; opening pulls it toward the robot
SLIDER_RANGE = (0.0, 0.30)  # m, 0 = door at the right; + moves it left
SWITCH_RANGE = (0.0, 0.08)  # m, along +y; the lightbulb is on past SWITCH_ON
SWITCH_ON = 0.04


class SceneStateError(ValueError):
    """A scene state (JSON or dict) that cannot describe this scene."""


@dataclass
class BlockState:
    pos: np.ndarray  # (3,)
    quat: np.ndarray  # (4,) x, y, z, w
    contacts: frozenset = frozenset()  # names from SURFACES this block touches

    @property
    def yaw(self) -> float:
        x, y, z, w = self.quat
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@dataclass
class SceneState:
    drawer: float
    slider: float
    switch: float
    led: int
    lightbulb: int
    blocks: dict = field(default_factory=dict)  # name -> BlockState
    arm: list | None = None  # fr3_joint1..7 (rad); None keeps the arm where it is on reset
    gripper: float | None = None  # width (m)
    stamp: float = 0.0  # sim seconds

    def to_dict(self) -> dict:
        return {
            'stamp': self.stamp,
            'drawer': self.drawer, 'slider': self.slider, 'switch': self.switch,
            'led': self.led, 'lightbulb': self.lightbulb,
            'blocks': {name: {'pos': [float(v) for v in b.pos],
                              'quat': [float(v) for v in b.quat],
                              'contacts': sorted(b.contacts)}
                       for name, b in self.blocks.items()},
            'arm': None if self.arm is None else [float(v) for v in self.arm],
            'gripper': self.gripper,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, d: dict) -> 'SceneState':
        try:
            blocks = {}
            raw_blocks = d.get('blocks', {})
            if not isinstance(raw_blocks, dict):
                raise SceneStateError('blocks must map block names to {"pos": [...], "quat": [...]}')
            for name, b in raw_blocks.items():
                if name not in BLOCKS:
                    raise SceneStateError(f'unknown block {name!r}; blocks are {BLOCKS}')
                pos = np.asarray(b['pos'], dtype=float)
                quat = np.asarray(b.get('quat', [0, 0, 0, 1]), dtype=float)
                if pos.shape != (3,) or quat.shape != (4,):
                    raise SceneStateError(f'block {name!r}: pos needs 3 values and quat 4')
                norm = np.linalg.norm(quat)
                if not np.isfinite(norm) or norm < 1e-6:
                    raise SceneStateError(f'block {name!r}: quaternion {quat.tolist()} is not a rotation')
                contacts = b.get('contacts', [])
                if not isinstance(contacts, (list, tuple)) or not set(contacts) <= set(SURFACES):
                    raise SceneStateError(f'block {name!r}: contacts {contacts!r} must be a list of '
                                          f'{SURFACES}')
                blocks[name] = BlockState(pos, quat / norm, frozenset(contacts))
            lights = {}
            for key in ('led', 'lightbulb'):
                if d[key] not in (0, 1) or isinstance(d[key], float) and not d[key].is_integer():
                    raise SceneStateError(f'{key} must be 0 or 1, got {d[key]!r}')
                lights[key] = int(d[key])
            state = cls(drawer=float(d['drawer']), slider=float(d['slider']),
                        switch=float(d['switch']), blocks=blocks, **lights,
                        arm=None if d.get('arm') is None else [float(v) for v in d['arm']],
                        gripper=None if d.get('gripper') is None else float(d['gripper']),
                        stamp=float(d.get('stamp', 0.0)))
        except KeyError as err:
            raise SceneStateError(f'scene state lacks the field {err.args[0]!r}') from err
        except (TypeError, ValueError) as err:
            if isinstance(err, SceneStateError):
                raise
            raise SceneStateError(f'scene state has a malformed value: {err}') from err
        state.validate()
        return state

    @classmethod
    def from_json(cls, text: str) -> 'SceneState':
        try:
            d = json.loads(text)
        except json.JSONDecodeError as err:
            raise SceneStateError(f'scene state is not JSON: {err}') from err
        if not isinstance(d, dict):
            raise SceneStateError('scene state must be a JSON object')
        return cls.from_dict(d)

    def validate(self) -> None:
        for name, value, (lo, hi) in (('drawer', self.drawer, DRAWER_RANGE),
                                      ('slider', self.slider, SLIDER_RANGE),
                                      ('switch', self.switch, SWITCH_RANGE)):
            if not (lo - 1e-3 <= value <= hi + 1e-3):
                raise SceneStateError(f'{name} = {value} is outside [{lo}, {hi}]')
        for name, value in (('led', self.led), ('lightbulb', self.lightbulb)):
            if value not in (0, 1):
                raise SceneStateError(f'{name} must be 0 or 1, got {value}')
        if self.lightbulb != int(self.switch > SWITCH_ON):
            raise SceneStateError(f'lightbulb = {self.lightbulb} contradicts switch = {self.switch:.3f} '
                                  f'(the bulb is on exactly when the switch is past {SWITCH_ON})')
        if self.arm is not None and len(self.arm) != 7:
            raise SceneStateError(f'arm needs 7 joint positions, got {len(self.arm)}')
        for b in self.blocks.values():
            if not np.all(np.isfinite(b.pos)):
                raise SceneStateError(f'block position {b.pos.tolist()} is not finite')
