"""Report helpers every benchmark and evaluation shares, ROS-free: 95 % intervals (Wilson for
rates, normal for means), the exact McNemar test for paired outcomes, markdown tables and the
JSON-lines files of results."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

Z95 = 1.96


def wilson(k: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval of k successes in n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + Z95 * Z95 / (2 * n)) / (1 + Z95 * Z95 / n)
    half = Z95 * np.sqrt(p * (1 - p) / n + Z95 * Z95 / (4 * n * n)) / (1 + Z95 * Z95 / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def mcnemar(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value of paired binary outcomes: ``only_a`` pairs where only the
    first succeeded, ``only_b`` where only the second did (pairs that agree carry no evidence)."""
    n = only_a + only_b
    return 1.0 if n == 0 else float(binomtest(min(only_a, only_b), n, 0.5).pvalue)


def read_rows(path: Path) -> list[dict]:
    """The rows of the JSON-lines file ``path`` ([] when there is none). A last line cut by an
    interrupted run is dropped (its rollout runs again); ValueError names any other bad line."""
    lines = [line for line in Path(path).read_text().splitlines() if line.strip()] if Path(path).exists() else []
    rows = []
    for i, line in enumerate(lines):
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as err:
            if i < len(lines) - 1:
                raise ValueError(f'{path}: line {i + 1} is not a JSON row ({err})') from err
    return rows


def rate_cell(k: int, n: int) -> str:
    """'k / n (p %, 95 % CI lo-hi %)'."""
    lo, hi = wilson(k, n)
    return f'{k} / {n} ({100 * k / max(n, 1):.1f} %, {100 * lo:.1f}-{100 * hi:.1f} %)'


def table(headers: list, rows: list) -> str:
    """A markdown table of ``rows`` (lists of cells, str() applied) under ``headers``."""
    lines = ['| ' + ' | '.join(headers) + ' |', '|' + '---|' * len(headers)]
    lines += ['| ' + ' | '.join(str(c) for c in row) + ' |' for row in rows]
    return '\n'.join(lines) + '\n'


def mean_ci(values) -> dict:
    """Mean and the half-width of its 95 % normal interval."""
    v = np.asarray(values, np.float64)
    half = Z95 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else float('nan')
    return {'mean': float(v.mean()), 'ci95': float(half), 'n': int(len(v))}
