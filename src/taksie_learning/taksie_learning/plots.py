"""The paper's Figure 4 for one demo: distance curve, its LOWESS, the selected frames, thumbnails."""
from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)
import numpy as np  # noqa: E402

from taksie_common.contract import CONTROL_RATE  # noqa: E402
from taksie_learning.subgoals import smooth  # noqa: E402

MAX_THUMBS = 10


def plot_selection(frames: np.ndarray, embeddings: np.ndarray, keys: Sequence[int],
                   path: str | os.PathLike[str], *, frac: float = 1 / 6, reference: str = 'final',
                   title: str = '', hz: float = CONTROL_RATE) -> Path:
    """Write a PNG: distance of each frame to the ``reference`` frame ('final' or 'start'), its
    LOWESS (``frac``), vertical marks at ``keys``, and thumbnails of the key frames below
    (at most ``MAX_THUMBS``, evenly chosen). frames: uint8 (T, H, W, 3); embeddings: (T, D)."""
    emb = np.asarray(embeddings, np.float64)
    if len(frames) != len(emb):
        raise ValueError(f'{len(frames)} frames but {len(emb)} embeddings')
    if reference not in ('final', 'start'):
        raise ValueError(f"reference: 'final' or 'start', got {reference!r}")
    bad = [k for k in keys if not 0 <= k < len(emb)]
    if bad:
        raise ValueError(f'keys: {bad} outside a demo of {len(emb)} frames')
    ref = emb[-1] if reference == 'final' else emb[0]
    d = np.linalg.norm(emb - ref, axis=1)
    shown = list(keys)
    if len(shown) > MAX_THUMBS:
        shown = [shown[i] for i in np.linspace(0, len(shown) - 1, MAX_THUMBS).round().astype(int)]

    ncols = max(len(shown), 1)
    fig = plt.figure(figsize=(max(6.0, 1.6 * ncols), 4.8))
    grid = fig.add_gridspec(2, ncols, height_ratios=(2.2, 1.0))
    ax = fig.add_subplot(grid[0, :])
    t = np.arange(len(d))
    ax.plot(t, d, color='0.6', lw=1.0, label='distance')
    ax.plot(t, smooth(d, frac), color='C0', lw=2.0, label=f'LOWESS (frac={frac:.3f})')
    for k in keys:
        ax.axvline(k, color='C3', lw=1.0, ls='--')
    ax.scatter(list(keys), d[list(keys)], color='C3', zorder=3, label='selected')
    ax.set_xlabel(f'frame ({hz:g} Hz)')
    ax.set_ylabel(f'||M(s_t) - M(s_{"T" if reference == "final" else "0"})||')
    ax.set_title(title or f'{len(keys)} subgoals over {len(d)} frames')
    ax.legend(loc='best', fontsize=8)
    for col, k in enumerate(shown):
        thumb = fig.add_subplot(grid[1, col])
        thumb.imshow(frames[k])
        thumb.set_title(f't={k}', fontsize=8)
        thumb.axis('off')
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format='png', dpi=80)
    plt.close(fig)
    return out
