"""Closed-loop evaluation through the real graph: bridge and policy as processes, this test as the
experimenter's client process; results are written, counted and resumed."""
import json
import subprocess
from pathlib import Path

from taksie_bringup.validity import flags

ROOT = Path(__file__).resolve().parents[1]


def run(out, *extra):
    return subprocess.run([str(ROOT / 'tools' / 'ros2run'), 'taksie_bringup', 'evaluate', '--demos',
                           str(ROOT / 'bags' / 'sample'), '--methods', 'gt_final', '--tasks', 'open_drawer',
                           '--steps', '30', '--out', str(out), '--domain', '57', *extra],
                          capture_output=True, text=True, timeout=420, cwd=ROOT)


def test_a_rollout_over_the_graph_is_recorded_counted_and_rerun_only_when_flagged(tmp_path):
    first = run(tmp_path, '--record')
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    rows = [json.loads(line) for line in (tmp_path / 'gt_final' / 'results.jsonl').read_text().splitlines()]
    assert len(rows) == 1 and rows[0]['task'] == 'open_drawer' and rows[0]['method'] == 'gt_final'
    assert 28 <= rows[0]['steps'] <= 40 and rows[0]['success'] in (True, False)
    # how it ran, in sim time (how fast depends on the machine; flagged below 90 % of 15 Hz)
    assert 0 < rows[0]['command_hz'] <= 17.0 and 0 < rows[0]['command_gap_s'] < 2.0, rows[0]
    assert 0 < rows[0]['real_time_factor'] <= 1.2 and rows[0]['invalid'] == flags(rows[0])
    invalid = bool(rows[0]['invalid'])
    report = (tmp_path / 'report.md').read_text()
    assert '| open_drawer | ' in report and ('1/1' in report) == rows[0]['success']
    assert f'| gt_final | 1 | 0 | {int(invalid)} |' in report  # one rollout, not rerun yet
    bag = tmp_path / 'gt_final' / 'rollouts' / f'open_drawer_{rows[0]["seed"]}'
    assert (bag / 'metadata.yaml').exists()
    assert Path(rows[0]['filmstrip']).stat().st_size > 1000
    log = (tmp_path / 'gt_final' / 'graph.log').read_text()
    assert '[policy]' in log and '[sim_bridge]' in log
    again = run(tmp_path)
    assert again.returncode == 0 and ('gt_final 1/' in again.stdout) == invalid  # only a flagged one runs again
    assert len((tmp_path / 'gt_final' / 'results.jsonl').read_text().splitlines()) == 1 + invalid


def test_chains_run_on_two_workers_without_a_reset_and_are_reported(tmp_path):
    """Two graphs on their own domains share the chains; each chain is 5 tasks whose first failure
    ends it; the parent writes the chain table and plot."""
    done = subprocess.run([str(ROOT / 'tools' / 'ros2run'), 'taksie_bringup', 'evaluate', '--methods', 'lcbc',
                           '--no-single', '--chains', '2', '--workers', '2', '--steps', '15', '--domain', '58',
                           '--out', str(tmp_path)], capture_output=True, text=True, timeout=420, cwd=ROOT)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    rows = [json.loads(line) for line in (tmp_path / 'lcbc' / 'chains.jsonl').read_text().splitlines()]
    assert len(rows) == 2 and {r['seed'] for r in rows} == {r['chain'] for r in rows}
    for r in rows:
        assert len(r['tasks']) == 5 and len({t for t in r['tasks']}) == 5
        tried = r['subtasks']
        assert r['completed'] == sum(t['success'] for t in tried)
        assert all(t['success'] for t in tried[:-1]) and tried[-1]['success'] == (len(tried) == 5)
        assert [t['task'] for t in tried] == r['tasks'][:len(tried)]
    assert (tmp_path / 'lcbc' / 'graph0.log').exists() and (tmp_path / 'lcbc' / 'graph1.log').exists()
    report = (tmp_path / 'report.md').read_text()
    assert '| lcbc | 2 |' in report and 'Single tasks' not in report
    assert (tmp_path / 'chains.png').stat().st_size > 1000
