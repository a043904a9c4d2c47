"""`ros2 run taksie_bringup label_ceiling`: how predictable are a demo set's action labels?

    label_ceiling --bags bags/sim --out out/labels/human

A policy cannot predict more of its labels than the labels themselves allow. Per task, each demo
predicted from the task's other demos (leave one demo out), this measures:
- the operator's pace across demos (the mean commanded speed of each demo, its spread);
- the share of still labels (under 0.5 mm and 0.005 rad a step) inside the demonstration (pauses,
  dead-man releases, waits for the gripper), not counting the still steps at its start and end;
- the nearest-neighbour R^2 of the translation labels from privileged state: the TCP position,
  the gripper width, the TCP's offset to the end of the current stage (where the demo next
  changes its gripper command, or ends) and the phase, looking only at the other demos of the same
  task. One deterministic operator gives R^2 near 1 (short of it by the few neighbours); the rest
  is the operator's own variety of pace and path, which no observation explains;
- the same with the TCP's measured motion over the last step added (what a second frame, or the
  policy's motion state, shows): how much of that variety is the arm's speed, visible in time.

Writes --out/label_ceiling.json and --out/label_ceiling.md.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from taksie_common.report import table
from taksie_learning import episodes

STILL = (5e-4, 5e-3)  # m, rad per step (7.5 mm/s, 0.075 rad/s): below both, a label stands still


def step_features(ep: episodes.Episode, motion: bool = False) -> np.ndarray:
    """(T-1, 8) per labelled step: TCP position, gripper width, the TCP's offset to where the demo
    next changes its gripper command (or ends: the target of this stage), and the phase (the
    step's share of the demo); with ``motion`` (T-1, 11): and the TCP's position change over the
    step before."""
    pos, n = ep.ee_pose[:-1, :3], len(ep.actions)
    ends = np.append(np.flatnonzero(np.diff(ep.actions[:, 6]) != 0) + 1, n)  # a new gripper command, the end
    target = ep.ee_pose[ends[np.searchsorted(ends, np.arange(n), side='right')], :3]
    parts = [pos, ep.gripper[:-1, None], target - pos, (np.arange(n) / n)[:, None]]
    if motion:
        parts.append(np.diff(ep.ee_pose[:, :3], axis=0, prepend=ep.ee_pose[:1, :3])[:-1])
    return np.concatenate(parts, axis=1)


def still(actions: np.ndarray) -> np.ndarray:
    """(T,) bool: the label moves less than :data:`STILL` in translation and in rotation."""
    return ((np.linalg.norm(actions[:, :3], axis=1) < STILL[0])
            & (np.linalg.norm(actions[:, 3:6], axis=1) < STILL[1]))


def zero_share(actions: np.ndarray) -> float:
    """Share of still labels between the first and the last moving one."""
    moving = np.flatnonzero(~still(actions))
    if len(moving) < 2:
        return 0.0
    return float(np.mean(still(actions[moving[0]:moving[-1] + 1])))


def loo_r2(demos: list, k: int, motion: bool = False) -> float:
    """Leave-one-demo-out k-nearest-neighbour R^2 of the translation labels over a task's demos
    (pooled over their steps), from :func:`step_features`."""
    feats = [step_features(e, motion) for e in demos]
    labels = [e.actions[:, :3] for e in demos]
    preds = []
    for i in range(len(demos)):
        x = np.concatenate(feats[:i] + feats[i + 1:])
        y = np.concatenate(labels[:i] + labels[i + 1:])
        mean, std = x.mean(0), x.std(0) + 1e-9
        a, b = (x - mean) / std, (feats[i] - mean) / std
        d = (b ** 2).sum(1)[:, None] - 2 * b @ a.T + (a ** 2).sum(1)[None]
        preds.append(y[np.argsort(d, axis=1)[:, :k]].mean(1))
    y, pred = np.concatenate(labels), np.concatenate(preds)
    return float(1 - ((y - pred) ** 2).sum() / max(((y - y.mean(0)) ** 2).sum(), 1e-12))


def measure(eps: list) -> list:
    rows = []
    for task in sorted({e.metadata['task'] for e in eps if 'task' in e.metadata}):
        demos = [e for e in eps if e.metadata.get('task') == task]
        if not demos:
            continue
        speeds = [float(np.mean(np.linalg.norm(e.actions[~still(e.actions), :3], axis=1))) * 15.0
                  for e in demos]
        row = {'task': task, 'demos': len(demos), 'speed_min': min(speeds), 'speed_max': max(speeds),
               'speed_cv': float(np.std(speeds) / np.mean(speeds)),
               'zero_share': float(np.mean([zero_share(e.actions) for e in demos]))}
        if len(demos) > 1:
            row['nn_r2'] = loo_r2(demos, 1)
            row['knn5_r2'] = loo_r2(demos, 5)
            row['knn5_motion_r2'] = loo_r2(demos, 5, motion=True)
        rows.append(row)
    return rows


def summary_table(rows: list, title: str) -> str:
    def mean(key):
        vals = [r[key] for r in rows if key in r]
        return float(np.mean(vals)) if vals else float('nan')
    nan = float('nan')
    cells = [[r['task'], r['demos'], f'{r["speed_min"]:.3f}..{r["speed_max"]:.3f}', f'{r["speed_cv"]:.2f}',
              f'{100 * r["zero_share"]:.1f} %', f'{r.get("nn_r2", nan):.2f}', f'{r.get("knn5_r2", nan):.2f}',
              f'{r.get("knn5_motion_r2", nan):.2f}'] for r in rows]
    cells.append(['**mean**', sum(r['demos'] for r in rows), '', f'{mean("speed_cv"):.2f}',
                  f'{100 * mean("zero_share"):.1f} %', f'{mean("nn_r2"):.2f}', f'{mean("knn5_r2"):.2f}',
                  f'{mean("knn5_motion_r2"):.2f}'])
    return f'{title}\n\n' + table(['task', 'demos', 'pace min..max (m/s)', 'pace CV', 'zero labels inside',
                                   '1-NN R^2', '5-NN R^2', '5-NN R^2 with the last motion'], cells)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    episodes.add_arguments(ap, split=False)
    ap.add_argument('--out', type=Path, default=Path('out/labels'))
    args = ap.parse_args(argv)
    try:
        eps = episodes.load_all(args.bags, episodes.EpisodeTopics.parse(args.topic), rate=args.rate,
                                log=lambda m: print(m, file=sys.stderr))
    except (episodes.EpisodeError, ValueError, OSError) as err:
        ap.exit(1, f'label_ceiling: error: {err}\n')
    if not eps:
        ap.exit(1, f'label_ceiling: error: no readable demonstration bags under {args.bags}\n')
    rows = measure(eps)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'label_ceiling.json').write_text(json.dumps({'bags': str(args.bags), 'tasks': rows}, indent=1) + '\n')
    text = summary_table(rows, f'label_ceiling --bags {args.bags} ({len(eps)} demos, each predicted from the others of its task)')
    (args.out / 'label_ceiling.md').write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
