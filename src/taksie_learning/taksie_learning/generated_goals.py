"""Generated subgoals of recorded demos, stored for the policy to train on.

``taksie_generator cache_goals`` runs the generator over demos as the graph runs it (a subgoal
from the frame where the previous one was reached, with the progress history of those frames)
and ``taksie_policy train --generated-goals`` swaps a share of its goals for them, so that the
policy learns to follow the generator's subgoals and not only the demos' own frames.

One ``.safetensors`` file (nothing pickled): for each demo ``NAME``, ``NAME/images`` uint8
``(J, S, S, 3)``, subgoal j as generated, and ``NAME/segments`` int64 ``(J, 2)``, the frames
``[start, end)`` over which the demo moves towards it (generated at ``start``, its ground-truth
keyframe ``end``). The file's metadata holds how the subgoals were made (JSON under ``made``).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import array_file


class GoalCacheError(Exception):
    """A generated-goals file is missing, unreadable or malformed."""


@dataclass(frozen=True)
class DemoGoals:
    images: np.ndarray  # uint8 (J, S, S, 3)
    segments: np.ndarray  # int64 (J, 2): [start, end) frames of the demo per subgoal

    def __post_init__(self) -> None:
        j = len(self.images)
        if self.images.dtype != np.uint8 or self.images.ndim != 4 or self.images.shape[-1] != 3 or j == 0:
            raise ValueError(f'images: need uint8 (J, S, S, 3) with J >= 1, got {self.images.dtype} {self.images.shape}')
        s = self.segments
        if s.shape != (j, 2) or not np.issubdtype(s.dtype, np.integer):
            raise ValueError(f'segments: need integer ({j}, 2), got {s.dtype} {s.shape}')
        if np.any(s[:, 0] < 0) or np.any(s[:, 1] <= s[:, 0]):
            raise ValueError(f'segments: each needs 0 <= start < end, got {s.tolist()}')


def save(path: Path, goals: dict[str, DemoGoals], made: dict) -> None:
    """Writes ``goals`` (demo name -> :class:`DemoGoals`) to ``path`` atomically."""
    tensors = {}
    for name, g in goals.items():
        if '/' in name:
            raise ValueError(f'demo name {name!r} contains "/"')
        tensors[f'{name}/images'] = g.images
        tensors[f'{name}/segments'] = np.asarray(g.segments, dtype=np.int64)
    array_file.write(path, tensors, made)


def load(path: Path) -> tuple[dict[str, DemoGoals], dict]:
    """(demo name -> :class:`DemoGoals`, how they were made) from ``path``; GoalCacheError names
    what is wrong with the file."""
    arrays, made = array_file.read(path, 'generated-goals file', 'taksie_generator cache_goals', GoalCacheError)
    names = sorted({k.rsplit('/', 1)[0] for k in arrays})
    goals = {}
    for name in names:
        try:
            goals[name] = DemoGoals(arrays[f'{name}/images'], arrays[f'{name}/segments'])
        except KeyError as err:
            raise GoalCacheError(f'{path}: demo {name!r} lacks {err.args[0]!r}') from err
        except ValueError as err:
            raise GoalCacheError(f'{path}: demo {name!r}: {err}') from err
    return goals, made
