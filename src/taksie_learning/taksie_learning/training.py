"""The resumable training loop the project's trainings share (the policy, the generator's two
stages, the TCN encoder).

A :class:`Run` is the run's state in one JSON file (``step``, a ``history`` of logged entries and
whatever the trainer adds), the random generators every draw comes from (numpy for batches,
torch for noise), a checkpoint every ``every`` steps and at the end, and a tqdm bar::

    run = Run(out / 'train_state.json', {'config': ...}, seed=0)
    for step in run.steps(total, save=lambda: write_weights(out), every=500, desc='policy'):
        loss = ...                                  # one optimiser step, drawing from run.rng / run.gen
        run.log({'step': step + 1, 'loss': loss})   # kept in the state, written at the next checkpoint

At a checkpoint the trainer's ``save`` writes its weights and optimizer first, then the state
(with the generators' positions) is replaced atomically, so a run killed at any moment resumes
from the last complete state, and a resumed run draws what the uninterrupted run would have.
"""
from __future__ import annotations

import base64
import json
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from . import checkpoint
from .checkpoint import CheckpointError

STATE_FILE = 'train_state.json'


class Run:
    """The state of one training run at ``path``: resumed when the file exists, else ``fresh``."""

    def __init__(self, path: str | Path, fresh: Mapping[str, Any], *, seed: int):
        self.path = Path(path)
        self.resumed = self.path.exists()
        if self.resumed:
            try:
                self.state = json.loads(self.path.read_text())
            except (OSError, json.JSONDecodeError) as err:
                raise CheckpointError(f'cannot read the run state {self.path}: {err}') from err
            if not isinstance(self.state, dict) or not isinstance(self.state.get('step'), int):
                raise CheckpointError(f'{self.path} is not a run state (no integer "step")')
        else:
            self.state = {'step': 0, 'history': [], **fresh}
        self.rng = np.random.default_rng(seed)
        self.gen = torch.Generator().manual_seed(seed * 1_000_003)
        if 'rng' in self.state:
            self.rng.bit_generator.state = self.state['rng']['numpy']
            self.gen.set_state(torch.tensor(list(base64.b64decode(self.state['rng']['torch'])), dtype=torch.uint8))
        self.steps_per_s = 0.0
        self.bar: tqdm | None = None

    @property
    def step(self) -> int:
        return self.state['step']

    @property
    def history(self) -> list:
        return self.state['history']

    def require(self, key: str, value: Any) -> None:
        """A resumed run must have been started with ``value`` (as JSON) for ``key``; a fresh one
        records it."""
        value, started = json.loads(json.dumps(value)), self.state.get(key)
        if self.resumed and started != value:
            what = key
            if isinstance(started, dict) and isinstance(value, dict):
                field = next(k for k in sorted(set(started) | set(value)) if started.get(k) != value.get(k))
                what, started, value = f"{key} field '{field}'", started.get(field), value.get(field)
            raise CheckpointError(f'{self.path}: {what} was {started!r} when the run started, this one '
                                  f'asks for {value!r} (use another --out, or the same settings)')
        self.state[key] = value

    def log(self, entry: Mapping[str, Any], **postfix: str) -> None:
        """Adds ``entry`` to the history (written with the next checkpoint) and shows ``postfix``."""
        self.state['history'].append(dict(entry))
        if postfix:
            self.show(**postfix)

    def show(self, **postfix: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix(**postfix)

    def steps(self, total: int, save: Callable[[], None], *, every: int, desc: str,
              progress: bool = True) -> Iterator[int]:
        """The 0-based steps from where the run stands up to ``total``; after step ``n - 1`` with
        ``n`` a multiple of ``every`` or ``total``: ``save()``, then the state."""
        first, start = self.step, time.monotonic()
        self.bar = tqdm(range(first, total), initial=first, total=total, desc=desc, disable=not progress)
        for step in self.bar:
            yield step
            self.state['step'] = done = step + 1
            if done % every == 0 or done == total:
                save()
                self.state['rng'] = {'numpy': self.rng.bit_generator.state,
                                     'torch': base64.b64encode(bytes(self.gen.get_state().tolist())).decode()}
                checkpoint.save_run_state(self.path, self.state)
        self.bar.close()
        self.steps_per_s = (self.step - first) / max(time.monotonic() - start, 1e-9)


def ema_update(ema: torch.nn.Module, model: torch.nn.Module, step: int, decay: float) -> None:
    """Moves ``ema``'s parameters toward ``model``'s after optimiser step ``step`` (0-based), at
    ``min(decay, (1 + step) / (10 + step))``: a short warm-up, so the first weights do not linger."""
    d = min(decay, (1 + step) / (10 + step))
    with torch.no_grad():
        for pe, pm in zip(ema.parameters(), model.parameters()):
            pe.lerp_(pm, 1 - d)


def finish(ap, training: Callable[[], Mapping[str, Any]]) -> int:
    """A training command's end: runs ``training``, prints its metrics as one JSON line, and
    exits 1 naming the problem when the run in --out cannot be resumed."""
    try:
        metrics = training()
    except CheckpointError as err:
        ap.exit(1, f'train: error: {err}\n')
    print(json.dumps(metrics))
    return 0
