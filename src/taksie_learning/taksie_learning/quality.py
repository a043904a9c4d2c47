"""How well an encoder tracks task progress: monotonicity of the distance to the final frame.

For one demo with embeddings ``(T, D)``, ``rho`` is Spearman's rank correlation between the time
index ``t`` and ``||M(s_t) - M(s_T)||_2``. Progress that only ever moves toward the goal gives
``rho = -1``; this module reports ``progress = -rho`` so that **1 is perfectly monotone progress,
0 is none, -1 moves away from the goal**. Demos with fewer than 3 frames or a constant distance
have no defined rank correlation and give NaN (skipped, and counted, by :func:`summarise`).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import spearmanr

from taksie_learning.representation import Encoder


def distance_to_final(embeddings: np.ndarray) -> np.ndarray:
    """embeddings (T, D) -> (T,) L2 distance of each frame to the last one."""
    emb = np.asarray(embeddings, np.float64)
    if emb.ndim != 2 or len(emb) < 1:
        raise ValueError(f'embeddings must be (T, D) with T >= 1, got shape {emb.shape}')
    return np.linalg.norm(emb - emb[-1], axis=1)


def progress_score(embeddings: np.ndarray) -> float:
    """-Spearman rho(t, distance to the final frame) for embeddings (T, D); NaN if undefined."""
    d = distance_to_final(embeddings)
    if len(d) < 3 or np.ptp(d) == 0.0:
        return float('nan')
    return float(-spearmanr(np.arange(len(d)), d).statistic)


@dataclass(frozen=True)
class QualityStats:
    """progress = -rho over demos: mean, std (population), demos scored, demos skipped (NaN)."""

    mean: float
    std: float
    n: int
    skipped: int


def summarise(scores: Sequence[float]) -> QualityStats:
    """Mean/std of the finite ``scores``; NaN mean/std when none is finite."""
    arr = np.asarray(scores, np.float64)
    ok = arr[np.isfinite(arr)]
    if not len(ok):
        return QualityStats(float('nan'), float('nan'), 0, len(arr))
    return QualityStats(float(ok.mean()), float(ok.std()), len(ok), len(arr) - len(ok))


def episode_scores(encoder: Encoder, episodes: Sequence[np.ndarray]) -> list[float]:
    """:func:`progress_score` of each episode, frames uint8 (T, H, W, 3)."""
    return [progress_score(encoder.embed(frames)) for frames in episodes]


def compare_encoders(encoders: Mapping[str, Encoder],
                     episodes: Sequence[np.ndarray]) -> dict[str, QualityStats]:
    """Per encoder name, the progress statistics over the same episodes."""
    return {name: summarise(episode_scores(enc, episodes)) for name, enc in encoders.items()}
