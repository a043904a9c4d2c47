"""The README's learning commands on the committed sample bags and checkpoint, as a user runs them."""

import json
import subprocess
from pathlib import Path

import numpy as np

from taksie_common.chains import chain_seeds
from taksie_learning import closed_loop, episodes

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / 'bags' / 'sample'
ENCODER = ROOT / 'checkpoints' / 'representation'


def ros2run(*args, timeout=600):
    return subprocess.run([str(ROOT / 'tools' / 'ros2run'), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


def test_sample_set_is_small_and_listed():
    manifest = json.loads((SAMPLE / 'manifest.json').read_text())
    bags = [SAMPLE / d['bag'] for d in manifest['demos']]
    assert len(bags) >= 6 and all((b / 'metadata.yaml').exists() for b in bags)
    size = sum(f.stat().st_size for f in SAMPLE.rglob('*') if f.is_file())
    assert size <= 20 * 2**20
    assert {d['storage'] for d in manifest['demos']} == {'sqlite3', 'mcap'}


def test_subgoals_from_the_sample_bags_with_the_committed_encoder(tmp_path):
    run = ros2run('taksie_learning', 'select_subgoals', '--bags', SAMPLE, '--encoder', ENCODER,
                  '--out', tmp_path, '--no-cache')
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads((tmp_path / 'subgoals.json').read_text())
    assert len(result['episodes']) >= 6 and result['stats']['mean_subgoals'] >= 1.0
    assert len(list(tmp_path.glob('*.png'))) == len(result['episodes'])


def test_training_the_encoder_on_the_sample_bags_runs_and_resumes(tmp_path):
    args = ['taksie_learning', 'train_representation', '--bags', SAMPLE, '--out', tmp_path / 'enc',
            '--batch', '8', '--no-progress', '--no-cache']
    first = ros2run(*args, '--steps', '2')
    assert first.returncode == 0, first.stderr[-2000:]
    second = ros2run(*args, '--steps', '4')
    assert second.returncode == 0, second.stderr[-2000:]
    assert json.loads(second.stdout.strip().splitlines()[-1])['step'] == 4


def test_generator_trains_in_two_stages_on_the_sample_bags_and_resumes(tmp_path):
    common = ['--bags', SAMPLE, '--encoder', ENCODER, '--batch', '4', '--no-progress', '--no-cache']
    stage1 = ros2run('taksie_generator', 'train', *common, '--out', tmp_path / 's1', '--stage', '1',
                     '--steps', '2')
    assert stage1.returncode == 0, stage1.stderr[-2000:]
    stage2 = ros2run('taksie_generator', 'train', *common, '--out', tmp_path / 's2', '--stage', '2',
                     '--init', tmp_path / 's1', '--steps', '2', '--sample-every', '2')
    assert stage2.returncode == 0, stage2.stderr[-2000:]
    assert (tmp_path / 's2' / 'samples' / 'step_000002.png').stat().st_size > 1000
    resumed = ros2run('taksie_generator', 'train', *common, '--out', tmp_path / 's2', '--stage', '2',
                      '--steps', '3', '--sample-every', '100')
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert json.loads(resumed.stdout.strip().splitlines()[-1])['step'] == 3
    wrong = ros2run('taksie_generator', 'train', *common, '--out', tmp_path / 's2', '--stage', '1',
                    '--steps', '4')
    assert wrong.returncode == 1 and 'stage was 2 when the run started' in wrong.stderr
    other_rule = ros2run('taksie_generator', 'train', *common, '--out', tmp_path / 's2', '--stage', '2',
                         '--steps', '4', '--keyframe-rule', 'fixed')
    assert other_rule.returncode == 1 and "keyframes field 'rule' was 'waypoints'" in other_rule.stderr


def test_policy_trains_on_the_sample_bags_and_resumes(tmp_path):
    common = ['--bags', SAMPLE, '--batch', '8', '--no-progress', '--no-cache', '--val-every', '2',
              '--checkpoint-every', '2', '--out', tmp_path / 'p']
    first = ros2run('taksie_policy', 'train', *common, '--steps', '2')
    assert first.returncode == 0, first.stderr[-2000:]
    metrics = json.loads(first.stdout.strip().splitlines()[-1])
    assert metrics['step'] == 2 and metrics['val'] is not None and metrics['held_out'] >= 1
    assert (tmp_path / 'p' / 'model.safetensors').exists() and (tmp_path / 'p' / 'train' / 'loss.png').exists()
    resumed = ros2run('taksie_policy', 'train', *common, '--steps', '4')
    assert resumed.returncode == 0 and json.loads(resumed.stdout.strip().splitlines()[-1])['step'] == 4


def test_the_action_labels_replayed_as_the_policy_executes_them_redo_the_demos(tmp_path):
    """The action interface: each sample demo's own labels (the commanded motion), sent through the
    policy's safety filter as pose targets that move the previous target (the node's way), complete
    every demo's task without a reflex; moving the measured pose instead pushes too hard or too
    little."""
    def replay(*extra):
        out = tmp_path / ('measured' if extra else 'integrated')
        run = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--goals', 'replay', '--per-task', '0',
                      '--out', out, *extra)
        assert run.returncode == 0, run.stderr[-2000:]
        rows = [json.loads(line) for line in (out / 'results.jsonl').read_text().splitlines()]
        assert len(rows) >= 6 and (out / 'summary.md').exists()
        return rows
    integrated = replay()
    assert all(r['success'] and not r['reflex'] for r in integrated), integrated
    measured = replay('--measured')
    assert sum(r['success'] for r in measured) < len(integrated)


def test_sim_check_rolls_the_committed_policy_out_toward_keyframes(tmp_path):
    """The quick check runs the node's own control step against a demo's keyframes and reports
    the rates with their intervals, per category, and a progress figure per rollout."""
    out = tmp_path / 'keyframes'
    run = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--goals', 'keyframes', '--per-task', '1',
                  '--tasks', 'turn_on_led,open_drawer', '--steps', '20', '--out', out)
    assert run.returncode == 0, run.stderr[-2000:]
    rows = [json.loads(line) for line in (out / 'results.jsonl').read_text().splitlines()]
    assert sorted(r['task'] for r in rows) == ['open_drawer', 'turn_on_led']
    assert all(0.0 <= r['progress'] <= 1.0 and r['steps'] <= 20 for r in rows)
    assert all(r['least_progress'] <= 0.0 for r in rows)  # the least signed progress, 0 at the start
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['rollouts'] == 2 and set(summary['categories']) == {'drawer', 'led'}
    assert (out / 'summary.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 0.0 <= summary['ci95'][0] <= summary['rate'] <= summary['ci95'][1] <= 1.0
    # interrupted after the first rollout, in the middle of writing the second: a rerun resumes
    lines = (out / 'results.jsonl').read_text().splitlines()
    (out / 'results.jsonl').write_text(lines[0] + '\n' + lines[1][:20])
    again = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--goals', 'keyframes', '--per-task', '1',
                    '--tasks', 'turn_on_led,open_drawer', '--steps', '20', '--out', out, '--workers', '2')
    assert again.returncode == 0 and '1 of 2 rollouts already in' in again.stderr, again.stderr[-2000:]
    resumed = (out / 'results.jsonl').read_text().splitlines()
    assert resumed[0] == lines[0] and len(resumed) == 2 and json.loads((out / 'summary.json').read_text())['rollouts'] == 2
    other = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--goals', 'keyframes', '--per-task', '1',
                    '--tasks', 'turn_on_led,open_drawer', '--steps', '21', '--out', out)
    assert other.returncode == 1 and 'other options (steps)' in other.stderr
    bad = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--tasks', 'open_the_pod_bay_doors')
    assert bad.returncode == 2 and 'unknown task' in bad.stderr
    bad = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--delta', '1.5')
    assert bad.returncode == 2 and 'delta = 1.5 must lie in (-1, 1]' in bad.stderr


def test_sim_check_follows_the_committed_generators_subgoals(tmp_path):
    """TaKSIE in one process: the generator's planner makes the first subgoal from the start frame
    and a new one whenever the evaluator asks (here: stale after 5 steps)."""
    out = tmp_path / 'generated'
    run = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--goals', 'generated', '--per-task', '1',
                  '--tasks', 'turn_on_led', '--steps', '12', '--lambda', '5', '--generator-steps', '2',
                  '--record-requests', '--out', out)
    assert run.returncode == 0, run.stderr[-2000:]
    [row] = [json.loads(line) for line in (out / 'results.jsonl').read_text().splitlines()]
    assert row['task'] == 'turn_on_led' and row['steps'] <= 12
    assert row['subgoals'] >= 2  # the first, and at least one the stale evaluator asked for
    # where the hand stood when the first was left, against the demo's TCP at its first keyframe
    assert row['first_left_xy_m'] >= 0 and 0 <= row['first_left_yaw_rad'] <= np.pi / 2
    assert json.loads((out / 'summary.json').read_text())['first_left']['rollouts'] == 1
    # every request recorded, labelled with one of the demo's frames
    [(name, requests)] = closed_loop.load_dir(out / 'requests')
    assert name == row['demo']
    [demo] = [e for e in episodes.load_all(SAMPLE) if e.name == row['demo']]
    assert len(requests.frames) == row['subgoals'] and requests.instruction == demo.instruction
    assert all(any(np.array_equal(t, f) for f in demo.frames) for t in requests.targets)
    # and the generator trains on them beside the demos' pairs
    tuned = ros2run('taksie_generator', 'train', '--bags', SAMPLE, '--encoder', ENCODER, '--batch', '4',
                    '--no-progress', '--no-cache', '--out', tmp_path / 'tuned', '--stage', '2',
                    '--init', ROOT / 'checkpoints' / 'generator', '--steps', '1', '--closed-loop', out / 'requests')
    assert tuned.returncode == 0, tuned.stderr[-2000:]
    assert json.loads(tuned.stdout.strip().splitlines()[-1])['closed_loop_pairs'] == min(row['subgoals'], 16)
    bad = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--goals', 'keyframes', '--record-requests')
    assert bad.returncode == 2 and '--record-requests needs --goals generated' in bad.stderr
    missing = ros2run('taksie_bringup', 'sim_check', '--demos', SAMPLE, '--goals', 'generated',
                      '--generator', tmp_path / 'nowhere')
    assert missing.returncode == 1 and 'nowhere' in missing.stderr


def test_sim_check_runs_evaluates_chains_in_one_process(tmp_path):
    """`--chains N`: the chains `evaluate --chains N` runs (same seeds, same sampled tasks), each
    from its random scene, a failure ending the chain; rows, the table and the plot written."""
    out = tmp_path / 'chains'
    run = ros2run('taksie_bringup', 'sim_check', '--goals', 'generated', '--chains', '2', '--steps', '6',
                  '--lambda', '5', '--generator-steps', '2', '--out', out)
    assert run.returncode == 0, run.stderr[-2000:]
    rows = [json.loads(line) for line in (out / 'chains.jsonl').read_text().splitlines()]
    assert [r['seed'] for r in rows] == chain_seeds(2, 0)
    for r in rows:
        assert len(r['tasks']) == 5 and r['completed'] == sum(t['success'] for t in r['subtasks'])
        assert [t['task'] for t in r['subtasks']] == r['tasks'][:len(r['subtasks'])]
        assert all(t['steps'] <= 6 for t in r['subtasks']) and not r['subtasks'][-1]['success']
    assert '| taksie | 2 |' in (out / 'chains.md').read_text()
    assert (out / 'chains.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    bad = ros2run('taksie_bringup', 'sim_check', '--goals', 'keyframes', '--chains', '2')
    assert bad.returncode == 2 and '--chains needs --goals generated or operator' in bad.stderr


def test_sim_check_has_the_scripted_demonstrator_do_the_same_chains(tmp_path):
    """`--goals operator --chains N`: the demonstrator plans each task from the scene as it stands;
    it pushes the pink block left in the first chain's random scene."""
    out = tmp_path / 'operator'
    run = ros2run('taksie_bringup', 'sim_check', '--goals', 'operator', '--chains', '1', '--out', out)
    assert run.returncode == 0, run.stderr[-2000:]
    [row] = [json.loads(line) for line in (out / 'chains.jsonl').read_text().splitlines()]
    assert row['seed'] == chain_seeds(1, 0)[0] and row['tasks'][0] == 'push_pink_block_left'
    assert row['subtasks'][0]['success'] and row['completed'] == sum(t['success'] for t in row['subtasks'])
    assert '| operator | 1 |' in (out / 'chains.md').read_text()
    bad = ros2run('taksie_bringup', 'sim_check', '--goals', 'operator')
    assert bad.returncode == 2 and 'give --chains N' in bad.stderr
