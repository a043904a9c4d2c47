"""The shared report helpers: Wilson intervals, the exact McNemar test and markdown tables."""
import math

import pytest

from taksie_common.report import mcnemar, mean_ci, rate_cell, read_rows, table, wilson


def test_wilson_interval():
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.490, abs=1e-3) and hi == pytest.approx(0.943, abs=1e-3)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0 and wilson(0, 0) == (0.0, 1.0)


def test_rate_cell_and_table():
    assert rate_cell(8, 10) == '8 / 10 (80.0 %, 49.0-94.3 %)'
    text = table(['a', 'b'], [[1, 'x'], [2, 'y']])
    assert text.splitlines() == ['| a | b |', '|---|---|', '| 1 | x |', '| 2 | y |']


def test_mean_interval():
    ci = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert ci['mean'] == 2.5 and ci['n'] == 4
    assert ci['ci95'] == pytest.approx(1.96 * 1.2910 / 2, abs=1e-3)
    assert math.isnan(mean_ci([1.0])['ci95'])


def test_exact_mcnemar_counts_only_the_pairs_that_disagree():
    assert mcnemar(10, 0) == pytest.approx(2 / 2**10)  # ten of ten discordant pairs one way
    assert mcnemar(0, 10) == mcnemar(10, 0)
    assert mcnemar(8, 1) == pytest.approx(2 * (1 + 9) / 2**9)
    assert mcnemar(3, 3) == 1.0 and mcnemar(0, 0) == 1.0


def test_rows_survive_a_cut_last_line_and_a_bad_line_before_it_is_named(tmp_path):
    path = tmp_path / 'results.jsonl'
    assert read_rows(path) == []
    path.write_text('{"a": 1}\n\n{"a": 2}\n{"a": ')
    assert read_rows(path) == [{'a': 1}, {'a': 2}]
    path.write_text('{"a": 1}\n{"a": \n{"a": 3}\n')
    with pytest.raises(ValueError, match='line 2'):
        read_rows(path)
