"""What `sim_check` writes: each rollout's row as it comes (results.jsonl, kept across a resumed
run), the summary (summary.json, summary.md) and the rates per category (summary.png)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from taksie_common import tasks
from taksie_common.report import rate_cell, read_rows, table, wilson
from taksie_demos.skills.desk import tcp_yaw

RUN_FILE = 'run.json'  # the options a run's rows were made with


def earlier_rows(out: Path, rows_file: str, options: dict, key: str) -> dict:
    """The rows an interrupted run of the same ``options`` left in ``out/rows_file``, by their
    ``key``; records ``options`` for the next run. ValueError when ``out`` holds another run's rows
    (a last line cut by the interruption is dropped: that rollout runs again)."""
    out.mkdir(parents=True, exist_ok=True)
    run, rows = out / RUN_FILE, out / rows_file
    if run.exists():
        before = json.loads(run.read_text())
        if before != options:
            changed = sorted(k for k in set(before) | set(options) if before.get(k) != options.get(k))
            raise ValueError(f'{out} holds a run with other options ({", ".join(changed)}); use another --out')
    elif rows.exists():
        raise ValueError(f'{rows} exists without {RUN_FILE}: a run of another version; use another --out')
    run.write_text(json.dumps(options, indent=1) + '\n')
    return {row[key]: row for row in read_rows(rows)}


def counts(rows: list) -> dict:
    k, n = sum(r['success'] for r in rows), len(rows)
    lo, hi = wilson(k, n)
    return {'successes': k, 'rollouts': n, 'rate': round(k / max(n, 1), 4), 'ci95': [round(lo, 4), round(hi, 4)]}


def hand_error(pose: tuple, demo_pose: np.ndarray) -> dict:
    """How far the hand ``pose`` (position, quaternion) stands from the demo's TCP ``demo_pose``
    (7: position, quaternion): apart in the table's plane (m) and in yaw (rad, modulo a half turn:
    the parallel gripper's fingers look and grasp the same turned by pi)."""
    turn = tcp_yaw(pose[1]) - tcp_yaw(demo_pose[3:])
    return {'first_left_xy_m': round(float(np.linalg.norm(pose[0][:2] - demo_pose[:2])), 4),
            'first_left_yaw_rad': round(abs((turn + np.pi / 2) % np.pi - np.pi / 2), 3)}


def first_left(rows: list) -> dict:
    """Medians of where the hand stood when the first subgoal was left, against the demo's first
    keyframe (the rows that measured it; empty when none did)."""
    left = [r for r in rows if 'first_left_xy_m' in r]
    if not left:
        return {}
    return {'first_left': {'rollouts': len(left),
                           'median_xy_m': round(float(np.median([r['first_left_xy_m'] for r in left])), 4),
                           'median_yaw_rad': round(float(np.median([r['first_left_yaw_rad'] for r in left])), 3)}}


def summary(rows: list, command: str) -> tuple[dict, str]:
    categories = sorted({r.get('category') or tasks.get(r['task']).category for r in rows})
    per_cat = {c: [r for r in rows if (r.get('category') or tasks.get(r['task']).category) == c] for c in categories}
    failed = [r for r in rows if not r['success']]
    data = dict(counts(rows), command=command,
                reflexes=sum(bool(r.get('reflex')) for r in rows),
                median_progress_of_failures=round(float(np.median([r.get('progress', 0.0) for r in failed])), 3)
                if failed else None,
                categories={c: {**counts(v), **first_left(v)} for c, v in per_cat.items()}, **first_left(rows))
    if rows and all('reached_at_once' in r for r in rows):  # goals judged by the evaluator
        data.update(subgoals=sum(r['subgoals'] for r in rows),
                    reached_at_once=sum(r['reached_at_once'] for r in rows))
    closest = [r['closest_m'] for r in rows if 'closest_m' in r]
    text = [f'`{command}`', '',
            table(['rollouts', 'success (95 % CI)', 'ended by a reflex', 'median progress of the failures',
                   'median closest TCP distance to the demo\'s final TCP'],
                  [[len(rows), rate_cell(data['successes'], len(rows)), data['reflexes'],
                    data['median_progress_of_failures'], f'{100 * np.median(closest):.1f} cm' if closest else '']]),
            f'Subgoals: {data["subgoals"]}, of them reached on their first frame: {data["reached_at_once"]}.\n'
            if 'subgoals' in data else '',
            f'The hand when the first subgoal was left, from the demo\'s TCP at its first keyframe (median of '
            f'{data["first_left"]["rollouts"]}): {100 * data["first_left"]["median_xy_m"]:.1f} cm in the plane, '
            f'{data["first_left"]["median_yaw_rad"]:.2f} rad in yaw.\n' if 'first_left' in data else '',
            table(['category', 'success (95 % CI)'], [[c, rate_cell(sum(r['success'] for r in v), len(v))]
                                                      for c, v in per_cat.items()]),
            table(['task', 'seed', 'success', 'steps', 'progress', 'reflex', 'closest (cm)', 'subgoals (at once)'],
                  [[r['task'], r['seed'], 'yes' if r['success'] else 'no', r.get('steps', ''),
                    f'{r.get("progress", 0.0):.2f}', r.get('reflex') or '',
                    f'{100 * r.get("closest_m", float("nan")):.1f}',
                    f'{r["subgoals"]} ({r["reached_at_once"]})' if 'reached_at_once' in r else ''] for r in rows])]
    return data, '\n'.join(text)


def plot_categories(data: dict, path: Path) -> Path:
    """The success rate per task category and overall, with 95 % intervals, as a PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    rows = [(f'{c} ({v["rollouts"]})', v) for c, v in data['categories'].items()]
    rows.append((f'all ({data["rollouts"]})', data))
    labels, rates = [r[0] for r in rows], np.array([100 * r[1]['rate'] for r in rows])
    ci = np.array([r[1]['ci95'] for r in rows]).T * 100
    fig, ax = plt.subplots(figsize=(6, 0.35 * len(rows) + 1.2))
    ys = np.arange(len(rows))[::-1]
    ax.barh(ys, rates, color=['tab:blue'] * (len(rows) - 1) + ['tab:gray'])
    ax.errorbar(rates, ys, xerr=[rates - ci[0], ci[1] - rates], fmt='none', ecolor='black', capsize=3)
    ax.set_yticks(ys, labels, fontsize=8)
    ax.set_xlim(0, 100)
    ax.set_xlabel('rollouts completed (%, 95 % interval)')
    ax.set_title(data['command'], fontsize=7, wrap=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_rows(rows, total: int, path: Path, line, before=()) -> list:
    """The rows ``before`` (an earlier run's), then each of ``rows`` appended to the JSON-lines
    file ``path`` and printed (``line(row)``) as it comes; all of them."""
    done = list(before)
    with path.open('w') as f:
        for row in done:
            f.write(json.dumps(row) + '\n')
        f.flush()
        for row in rows:
            done.append(row)
            f.write(json.dumps(row) + '\n')
            f.flush()
            print(f'{len(done)}/{total} {line(row)}', flush=True)
    return done


def record(rows, total: int, out: Path, command: str, before=()) -> list:
    """Each rollout's row written (results.jsonl, after the rows ``before``) and printed as it
    comes, then the summary (summary.json, summary.md, summary.png: the rates per category); the
    rows."""
    done = write_rows(rows, total, out / 'results.jsonl', lambda row: (
        f'{row["task"]}: {"success" if row["success"] else "failure"} '
        f'in {row.get("steps")} steps{" (" + row["reflex"] + ")" if row.get("reflex") else ""}, '
        f'progress {row.get("progress", 0.0):.2f}, closest {row.get("closest_m", float("nan")):.3f} m'), before)
    data, text = summary(done, command)
    (out / 'summary.json').write_text(json.dumps(data, indent=1) + '\n')
    (out / 'summary.md').write_text(text)
    if done:
        plot_categories(data, out / 'summary.png')
    print(text)
    return done
