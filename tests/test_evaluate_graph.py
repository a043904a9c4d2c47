"""Closed-loop evaluation through the real graph: bridge and policy as processes, this test as the
experimenter's client process; results are written, counted and resumed."""
import json
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(out, *extra):
    return subprocess.run([str(ROOT / 'tools' / 'ros2run'), 'taksie_bringup', 'evaluate', '--demos',
                           str(ROOT / 'bags' / 'sample'), '--methods', 'gt_final', '--tasks', 'open_drawer',
                           '--steps', '30', '--out', str(out), '--domain', '57', *extra],
                          capture_output=True, text=True, timeout=420, cwd=ROOT)


def test_a_rollout_over_the_graph_is_recorded_counted_and_not_rerun(tmp_path):
    first = run(tmp_path, '--record')
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    rows = [json.loads(line) for line in (tmp_path / 'gt_final' / 'results.jsonl').read_text().splitlines()]
    assert len(rows) == 1 and rows[0]['task'] == 'open_drawer' and rows[0]['method'] == 'gt_final'
    assert 28 <= rows[0]['steps'] <= 40 and rows[0]['success'] in (True, False)
    report = (tmp_path / 'report.md').read_text()
    assert '| open_drawer | ' in report and ('1/1' in report) == rows[0]['success']
    bag = tmp_path / 'gt_final' / 'rollouts' / f'open_drawer_{rows[0]["seed"]}'
    assert (bag / 'metadata.yaml').exists()
    assert Path(rows[0]['filmstrip']).stat().st_size > 1000
    log = (tmp_path / 'gt_final' / 'graph.log').read_text()
    assert '[policy]' in log and '[sim_bridge]' in log
    again = run(tmp_path)
    assert again.returncode == 0 and 'gt_final 1/' not in again.stdout  # nothing left to run
    assert len((tmp_path / 'gt_final' / 'results.jsonl').read_text().splitlines()) == 1
