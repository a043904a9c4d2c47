"""The shared training loop: checkpoints, atomic run state, exact resume after a kill."""
import json
import os

import pytest
import torch

from taksie_learning import checkpoint
from taksie_learning.checkpoint import CheckpointError
from taksie_learning.training import Run


class Killed(Exception):
    pass


def run_to(path, total, *, kill_at=None, every=3):
    """A toy run: each step logs one numpy and one torch draw; ``save`` records what it saw."""
    run = Run(path, {'purpose': 'test'}, seed=7)
    saved = []
    for step in run.steps(total, lambda: saved.append(run.step), every=every, desc='toy', progress=False):
        if step == kill_at:
            raise Killed
        run.log({'step': step + 1, 'np': float(run.rng.random()),
                 'torch': float(torch.rand(1, generator=run.gen))})
    return run, saved


def test_checkpoints_every_n_steps_and_at_the_end(tmp_path):
    run, saved = run_to(tmp_path / 'state.json', 10)
    assert saved == [3, 6, 9, 10]
    state = json.loads((tmp_path / 'state.json').read_text())
    assert state['step'] == 10 and state['purpose'] == 'test' and len(state['history']) == 10


def test_a_run_killed_between_state_writes_resumes_as_the_uninterrupted_run(tmp_path, monkeypatch):
    whole, _ = run_to(tmp_path / 'whole.json', 10)
    path = tmp_path / 'killed.json'
    with pytest.raises(Killed):
        run_to(path, 10, kill_at=7)  # killed after the state of step 6, before that of step 9
    assert json.loads(path.read_text())['step'] == 6
    # killed again, this time inside the state write of step 9: the state of step 6 stays whole
    real_replace = os.replace

    def dies_on_the_state(src, dst):
        if str(dst) == str(path):
            raise Killed
        real_replace(src, dst)
    monkeypatch.setattr(os, 'replace', dies_on_the_state)
    with pytest.raises(Killed):
        run_to(path, 10)
    monkeypatch.setattr(os, 'replace', real_replace)
    assert json.loads(path.read_text())['step'] == 6
    resumed, saved = run_to(path, 10)
    assert resumed.resumed and saved == [9, 10]
    assert resumed.history == whole.history  # same steps once each, same draws


def test_a_resumed_run_refuses_other_settings_and_a_broken_state(tmp_path):
    path = tmp_path / 'state.json'
    run = Run(path, {}, seed=0)
    run.require('batch', 32)
    checkpoint.save_run_state(path, run.state)
    again = Run(path, {}, seed=0)
    again.require('batch', 32)
    with pytest.raises(CheckpointError, match='batch was 32 when the run started, this one asks for 64'):
        Run(path, {}, seed=0).require('batch', 64)
    path.write_text('{"step": 3, "hist')
    with pytest.raises(CheckpointError, match='cannot read the run state'):
        Run(path, {}, seed=0)
