"""The report of `evaluate`: the paper's tables (single tasks per method, per task category and per
task; chains as success of 1..5 tasks in a row and the average length) with 95 % intervals and the
paper's numbers beside, each method paired with TaKSIE on the same starts, the chain plot, and the
machine-readable comparison (`comparison.json`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from taksie_common import tasks
from taksie_common.report import mcnemar, rate_cell, table, wilson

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


# The paper's numbers (WACV 2025) for the methods ours stand in for, to print beside ours: chains on
# CALVIN D -> D (1000 chains; % completing 1..5 tasks, average length) and single tasks by goal type
# (CALVIN validation set; SuSIE and D-LCBC from the paper's data-scale table at 100 % of the data).
# They are another scene, policy and data scale: a reference, not a target.
PAPER_CHAINS = {
    'taksie': ('TaKSIE (R3M)', (90.4, 73.9, 61.7, 51.2, 40.8), 3.18),
    'fixed20': ('SuSIE (fixed interval)', (87.7, 67.4, 49.8, 41.9, 33.7), 2.80),
    'no_evaluator': ('w/o progress evaluator', (87.6, 72.1, 58.8, 47.5, 38.2), 3.04),
    'no_progress': ('w/o progress encoder', (87.6, 72.9, 61.0, 49.0, 40.1), 3.11),
    'no_negative': ('w/o negative prompt', (87.9, 72.8, 59.5, 48.3, 38.1), 3.07),
}
PAPER_SINGLE = {'gt_final': 50.57, 'gt_subgoals': 86.15, 'taksie': 86.84, 'fixed20': 79.7, 'lcbc': 70.2}


def _single_tables(shown: dict, args) -> list:
    """Per method (with the paper's figure where it has one), then per task category and per task."""
    method_rows = []
    for name, rows in shown.items():
        k, n = sum(r['success'] for r in rows), len(rows)
        lo, hi = wilson(k, n)
        paper = f'{PAPER_SINGLE[name]:.1f} %' if name in PAPER_SINGLE else '-'
        method_rows.append([f'{name} ({METHODS[name].description})', f'{100 * k / max(n, 1):.1f} %',
                            f'{100 * lo:.1f}-{100 * hi:.1f} %', n, sum(bool(r.get('reflex')) for r in rows), paper])
    category_rows = []
    for cat in sorted({tasks.get(r['task']).category for rows in shown.values() for r in rows}):
        mine = [[r for r in rows if tasks.get(r['task']).category == cat] for rows in shown.values()]
        category_rows.append([cat] + [rate_cell(sum(r['success'] for r in m), len(m)) if m else '-' for m in mine])
    task_rows = []
    for t in sorted({r['task'] for rows in shown.values() for r in rows}):
        mine = [[r for r in rows if r['task'] == t] for rows in shown.values()]
        task_rows.append([t] + [f'{sum(r["success"] for r in m)}/{len(m)}' for m in mine])
    return [f'Single tasks: {args.steps} steps max, demos from {args.demos}.', '',
            table(['method', 'success', '95 % CI', 'rollouts', 'ended by a reflex', 'paper (CALVIN)'], method_rows),
            table(['category'] + list(shown), category_rows),
            table(['task'] + list(shown), task_rows).rstrip('\n')]


def chain_tables(chain_results: dict, args) -> list:
    """Chains as the paper reports them, then the paper's own rows for the methods shown."""
    chain_rows = []
    for name, rows in chain_results.items():
        n = len(rows)
        cells = []
        for k in chain_success(rows):
            lo, hi = wilson(k, n)
            cells.append(f'{100 * k / n:.0f} % [{100 * lo:.0f}-{100 * hi:.0f}]')
        chain_rows.append([name, n] + cells + [f'{sum(r["completed"] for r in rows) / n:.2f}'])
    positions = [str(i) for i in range(1, CHAIN_LENGTH + 1)]
    lines = [f'Chains of {CHAIN_LENGTH} tasks (LH-MTLC: no reset between tasks, the first failure ends '
             f'the chain), {args.steps} steps max per task; % of chains completing 1..{CHAIN_LENGTH} '
             'tasks in a row [95 % CI].', '',
             table(['method', 'chains'] + positions + ['avg. len.'], chain_rows).rstrip('\n')]
    paper = [[name, label] + [f'{v:.1f} %' for v in values] + [f'{avg:.2f}']
             for name in chain_results if name in PAPER_CHAINS for label, values, avg in [PAPER_CHAINS[name]]]
    if paper:
        lines += ['', 'The paper\'s chains for reference (CALVIN D -> D, 1000 chains; another scene and policy):', '',
                  table(['method', 'paper\'s row'] + positions + ['avg. len.'], paper).rstrip('\n')]
    return lines


def paired_table(results: dict, chain_results: dict, reference: str = 'taksie') -> str:
    """Every other method against ``reference`` on the starts both ran: single tasks by task and
    seed, chains by seed on their first task; how many both or only one of them completed, and the
    exact McNemar p-value ('' when no method shares starts with the reference)."""
    rows = []
    for kind, runs, key, won in (('single tasks', results, lambda r: (r['task'], r['seed']), lambda r: r['success']),
                                 ('chains, first task', chain_results, lambda r: r['chain'],
                                  lambda r: r['completed'] >= 1)):
        ours = {key(r): bool(won(r)) for r in runs.get(reference, [])}
        for name, other in runs.items():
            theirs = {key(r): bool(won(r)) for r in other if key(r) in ours}
            if name == reference or not theirs:
                continue
            pairs = [(ours[k], v) for k, v in theirs.items()]
            only_ref, only_other = sum(a and not b for a, b in pairs), sum(b and not a for a, b in pairs)
            rows.append([name, kind, len(pairs), sum(a and b for a, b in pairs), only_ref, only_other,
                         f'{mcnemar(only_ref, only_other):.3f}'])
    return table(['method', 'paired on', 'starts', 'both', f'only {reference}', 'only the method',
                  'exact McNemar p'], rows) if rows else ''


def report(results: dict, args, chain_results: dict | None = None, reruns: dict | None = None) -> str:
    """The markdown report: single tasks per method, per task category and per task, then chains
    (the paper's layout: success of 1..5 tasks in a row and the average length), each with 95 %
    Wilson intervals and the paper's numbers beside, each method paired with TaKSIE
    (:func:`paired_table`), then how the rollouts ran (:func:`validity_table`)."""
    lines = []
    shown = {name: rows for name, rows in results.items() if rows}
    if shown:
        lines += _single_tables(shown, args)
    chain_results = {k: v for k, v in (chain_results or {}).items() if v}
    if chain_results:
        if lines:
            lines.append('')
        lines += chain_tables(chain_results, args)
    paired = paired_table(shown, chain_results)
    if paired:
        lines += ['', 'Each method against TaKSIE on the same starts:', '', paired.rstrip('\n')]
    if lines:
        lines += ['', 'How the rollouts ran (each rollout\'s last try; a rollout whose policy commands fell below '
                  '90 % of 15 Hz is rerun, up to 3 tries):', '',
                  validity_table(results, chain_results, reruns or {}).rstrip('\n')]
    return '\n'.join(lines) + '\n'


def chain_success(rows: list) -> list[int]:
    """How many of the chains ``rows`` completed at least 1, 2, .. CHAIN_LENGTH tasks in a row."""
    return [sum(r['completed'] >= i for r in rows) for i in range(1, CHAIN_LENGTH + 1)]


def comparison(results: dict, chain_results: dict, command: str) -> dict:
    """The machine-readable summary: per method ``{successes, rollouts, command}`` over its single
    tasks, with ``chains`` and ``chain_success`` (chains completing 1..5 in a row) where it ran chains."""
    out = {}
    for name in dict.fromkeys([*results, *chain_results]):
        single, chains = results.get(name, []), chain_results.get(name, [])
        if not single and not chains:
            continue
        entry = {'successes': sum(bool(r['success']) for r in single), 'rollouts': len(single)}
        if chains:
            entry.update(chains=len(chains), chain_success=chain_success(chains))
        out[name] = {**entry, 'command': command}
    return out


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
        ks = chain_success(rows)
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
