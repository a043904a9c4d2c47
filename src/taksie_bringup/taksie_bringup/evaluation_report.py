"""The report of `evaluate`: the paper's tables (single tasks per method and per task, chains as
success of 1..5 tasks in a row and the average length) with 95 % intervals, and the chain plot."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from taksie_common.report import table, wilson

from .methods import CHAIN_LENGTH, METHODS


def _spread(values: list, fmt: str) -> str:
    """'median (min-max)' of ``values``; '-' for none."""
    if not values:
        return '-'
    return f'{np.median(values):{fmt}} ({np.min(values):{fmt}}-{np.max(values):{fmt}})'


def validity_table(results: dict, chain_results: dict, reruns: dict) -> str:
    """Per method: how the rollouts ran (real-time factor, the policy's command rate and longest
    gap, subgoal latency, all in sim time) and how many were rerun or are still invalid."""
    rows = []
    for name in dict.fromkeys([*results, *chain_results]):
        units = results.get(name, []) + chain_results.get(name, [])
        attempts = [a for u in units for a in u.get('subtasks', [u]) if 'command_hz' in a]
        if not units:
            continue
        latency = [a['subgoal_latency_s']['median'] for a in attempts if 'subgoal_latency_s' in a]
        rows.append([name, len(units), reruns.get(name, 0), sum(bool(u.get('invalid')) for u in units),
                     _spread([a['real_time_factor'] for a in attempts], '.2f'),
                     _spread([a['command_hz'] for a in attempts], '.1f'),
                     f'{max(a["command_gap_s"] for a in attempts):.2f}' if attempts else '-',
                     _spread(latency, '.2f')])
    return table(['method', 'rollouts / chains', 'rerun', 'still invalid', 'real-time factor, median (range)',
                  'commands (Hz), median (range)', 'longest command gap (s)', 'subgoal latency (sim s), median (range)'],
                 rows)


def report(results: dict, args, chain_results: dict | None = None, reruns: dict | None = None) -> str:
    """The markdown report: single tasks per method and per task, then chains (the paper's layout:
    success of 1..5 tasks in a row and the average length), each with 95 % Wilson intervals, then
    how the rollouts ran (:func:`validity_table`)."""
    lines = []
    if any(results.values()):
        shown = {name: rows for name, rows in results.items() if rows}
        method_rows = []
        for name, rows in shown.items():
            k, n = sum(r['success'] for r in rows), len(rows)
            lo, hi = wilson(k, n)
            method_rows.append([f'{name} ({METHODS[name].description})', f'{100 * k / max(n, 1):.1f} %',
                                f'{100 * lo:.1f}-{100 * hi:.1f} %', n, sum(bool(r.get('reflex')) for r in rows)])
        task_rows = []
        for t in sorted({r['task'] for rows in shown.values() for r in rows}):
            mine = [[r for r in rows if r['task'] == t] for rows in shown.values()]
            task_rows.append([t] + [f'{sum(r["success"] for r in m)}/{len(m)}' for m in mine])
        lines += [f'Single tasks: {args.steps} steps max, demos from {args.demos}.', '',
                  table(['method', 'success', '95 % CI', 'rollouts', 'ended by a reflex'], method_rows),
                  table(['task'] + list(shown), task_rows).rstrip('\n')]
    chain_results = {k: v for k, v in (chain_results or {}).items() if v}
    if chain_results:
        if lines:
            lines.append('')
        chain_rows = []
        for name, rows in chain_results.items():
            n = len(rows)
            cells = []
            for i in range(1, CHAIN_LENGTH + 1):
                k = sum(r['completed'] >= i for r in rows)
                lo, hi = wilson(k, n)
                cells.append(f'{100 * k / n:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]')
            chain_rows.append([name, n] + cells + [f'{sum(r["completed"] for r in rows) / n:.2f}'])
        lines += [f'Chains of {CHAIN_LENGTH} tasks (LH-MTLC: no reset between tasks, the first failure ends '
                  f'the chain), {args.steps} steps max per task; % of chains completing 1..{CHAIN_LENGTH} '
                  'tasks in a row [95 % CI].', '',
                  table(['method', 'chains'] + [str(i) for i in range(1, CHAIN_LENGTH + 1)] + ['avg. len.'],
                        chain_rows).rstrip('\n')]
    if lines:
        lines += ['', 'How the rollouts ran (each rollout\'s last try; a rollout whose policy commands fell below '
                  '90 % of 15 Hz is rerun, up to 3 tries):', '',
                  validity_table(results, chain_results, reruns or {}).rstrip('\n')]
    return '\n'.join(lines) + '\n'


def plot_chains(chain_results: dict, path: Path) -> Path | None:
    """Success against chain position per method (with 95 % intervals) as a PNG."""
    chain_results = {k: v for k, v in chain_results.items() if v}
    if not chain_results:
        return None
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    xs = np.arange(1, CHAIN_LENGTH + 1)
    for name, rows in chain_results.items():
        n = len(rows)
        ks = [sum(r['completed'] >= i for r in rows) for i in xs]
        ci = np.array([wilson(k, n) for k in ks]).T * 100
        ys = np.array(ks) / n * 100
        ax.errorbar(xs, ys, yerr=[ys - ci[0], ci[1] - ys], marker='o', capsize=3, label=f'{name} (n={n})')
    ax.set_xlabel('tasks completed in a row')
    ax.set_ylabel('chains (%)')
    ax.set_xticks(xs)
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
