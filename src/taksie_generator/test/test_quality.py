"""The quality report's pieces: its table and its grid of subgoals."""
import numpy as np

from taksie_generator.quality import grid, report_lines


def test_the_grid_has_one_row_per_task_and_a_column_per_method_but_the_copy():
    current = np.zeros((5, 16, 16, 3), np.uint8)
    made = {'copy current frame': current, 'TaKSIE (progress keyframes)': current + 1, 'fixed interval 20': current + 2}
    image = grid(current, made, current + 3, ['a', 'a', 'b', 'c', 'b'])
    cell = 3 * 16  # each image shown 3x, labelled at its top
    assert image.shape == (3 * cell, 4 * cell, 3)  # tasks a, b, c; current | TaKSIE | fixed | truth
    assert [image[cell + 40, x].tolist() for x in (20, cell + 20, 2 * cell + 20, 3 * cell + 20)] == \
        [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]]


def test_the_report_names_every_method_with_its_interval():
    ci = {'mean': 0.25, 'ci95': 0.05}
    result = {'held_out_demos': 3, 'pairs': 9, 'steps': 10, 'text_scale': 1.5, 'image_scale': 2.5,
              'methods': {'copy current frame': {'m_distance': ci, 'psnr_db': ci}},
              'latency': {'median_s': 0.5, 'max_s': 0.7, 'runs': 5, 'threads': 2},
              'left_right': {'pairs': 4, 'left_vs_right': ci, 'same_command_other_seed': ci}}
    text = '\n'.join(report_lines(result))
    assert 'keyframe pairs: 9' in text and 'guidance text 1.5 / image 2.5' in text and '| copy current frame | 0.250 ± 0.050 |' in text
    assert 'median 0.50 s' in text
