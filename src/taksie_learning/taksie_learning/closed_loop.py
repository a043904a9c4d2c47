"""The generator's requests met in closed loop, labelled with the demo's keyframe each should have got.

Trained only on recorded demos, the generator sees the frames at which a demo reached its
keyframes; run with the policy, it is asked from the frames the policy reaches instead, with the
history of those requests. ``sim_check --goals generated --record-requests`` rolls the policy out
from a demo's start with TaKSIE's subgoals and stores every request: the frame it was made from
(its history is the requests before it) and, as the label, the demo's next keyframe that is not
reached yet (:func:`label`). ``taksie_generator train --closed-loop DIR`` adds them to stage 2's
pairs: the generator learns the subgoal from the states its own subgoals lead the policy into
(DAgger's idea, with the demo as the expert).

One ``.safetensors`` file per rollout (nothing pickled): ``frames`` uint8 ``(J, S, S, 3)``, the
camera frames at which subgoals 0..J-1 were requested (the start first), ``targets`` uint8
``(J, S', S', 3)``, their labels (the demo's frames, at the demo's size), and JSON metadata ``made`` with at least the ``instruction``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import array_file
from .representation import cosine_similarity

MAKER = 'taksie_bringup sim_check --goals generated --record-requests'


class RequestsError(Exception):
    """A closed-loop requests file or folder is missing, unreadable or malformed."""


@dataclass(frozen=True)
class Requests:
    frames: np.ndarray  # uint8 (J, S, S, 3): where subgoal j was requested, the start first
    targets: np.ndarray  # uint8 (J, S, S, 3): the demo keyframe each request should have got
    instruction: str

    def __post_init__(self) -> None:
        for name in ('frames', 'targets'):
            a = getattr(self, name)
            if a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3 or not len(a):
                raise ValueError(f'{name}: need uint8 (J, S, S, 3) with J >= 1, got {a.dtype} {a.shape}')
        if len(self.frames) != len(self.targets):
            raise ValueError(f'{len(self.frames)} frames but {len(self.targets)} targets')
        if not self.instruction:
            raise ValueError('no instruction')


def label(frame: np.ndarray, demo: np.ndarray, keys, delta: float) -> int:
    """The demo frame (one of ``keys``, rising, the final frame last) that a request at the frame
    embedded as ``frame`` (F,) should be answered with, the demo's frames embedded as ``demo``
    (T, F): the first keyframe after the demo frame most like it whose similarity to it is below
    ``delta`` (the evaluator's "reached"), else the final frame."""
    sims = cosine_similarity(demo, frame)
    here = int(np.argmax(sims))
    for k in keys:
        if k > here and sims[k] < delta:
            return int(k)
    return int(keys[-1])


def save(path: Path, requests: Requests, made: dict) -> None:
    """Writes one rollout's ``requests`` to ``path`` atomically, ``made`` beside its instruction."""
    array_file.write(path, {'frames': requests.frames, 'targets': requests.targets},
                     {**made, 'instruction': requests.instruction})


def load(path: Path) -> Requests:
    arrays, made = array_file.read(path, 'closed-loop requests file', MAKER, RequestsError)
    try:
        return Requests(arrays['frames'], arrays['targets'], str(made.get('instruction', '')))
    except KeyError as err:
        raise RequestsError(f'{path}: lacks {err.args[0]!r}') from err
    except ValueError as err:
        raise RequestsError(f'{path}: {err}') from err


def load_dir(directory: Path) -> list[tuple[str, Requests]]:
    """``(demo name, requests)`` of every rollout under ``directory`` (``DEMO.safetensors``, in
    name order)."""
    directory = Path(directory)
    files = sorted(directory.glob('*.safetensors')) if directory.is_dir() else []
    if not files:
        raise RequestsError(f'{directory}: no closed-loop requests files (make them with {MAKER})')
    return [(f.stem, load(f)) for f in files]
