"""The quality report's pieces: its table and its grid of subgoals."""
import numpy as np

from taksie_generator.quality import by_category, category, grid, report_lines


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


def test_the_distances_split_by_the_task_tables_category():
    assert category('rotate_red_block_left') == 'rotate' and category('wave at the camera') == 'other'
    distances = {'copy': np.array([0.1, 0.3, 0.5]), 'TaKSIE': np.array([0.0, 0.2, 0.2])}
    cats = by_category(distances, ['rotate', 'slider', 'rotate'])
    assert list(cats) == ['rotate', 'slider']
    assert cats['rotate']['copy']['mean'] == 0.3 and cats['rotate']['TaKSIE']['n'] == 2
    assert cats['slider']['TaKSIE']['mean'] == 0.2
    ci = {'mean': 0.25, 'ci95': 0.05}
    result = {'held_out_demos': 3, 'pairs': 3, 'steps': 10, 'text_scale': 1.5, 'image_scale': 1.5,
              'methods': {'copy': {'m_distance': ci, 'psnr_db': ci}, 'TaKSIE': {'m_distance': ci, 'psnr_db': ci}},
              'by_category': cats, 'latency': {'median_s': 0.5, 'max_s': 0.7, 'runs': 5, 'threads': 2},
              'left_right': {'pairs': 4, 'left_vs_right': ci, 'same_command_other_seed': ci}}
    assert '| rotate | 2 | 0.300 ± 0.392 | 0.100 ± 0.196 |' in '\n'.join(report_lines(result))
