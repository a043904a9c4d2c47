"""The progress evaluator's decisions, ROS-free.

Each camera frame is compared with the subgoal in force by the cosine similarity of their
embeddings in M. The next subgoal is requested when the similarity reaches `delta` ("reached"),
or when the subgoal has been held `lam` control steps ("timeout"; the paper's lambda). While a
request waits for its subgoal, it is repeated every `lam` steps. Time is counted from the frames'
own stamps, from the first frame compared with this subgoal. One frame per control step is
judged: the decisions count control steps, and a camera faster than the control rate (30 Hz
against 15) would only add embeddings.
"""

import math
from dataclasses import dataclass

import numpy as np

from taksie_common.contract import CONTROL_RATE
from taksie_learning.representation import Encoder, cosine_similarity

EPS = 1e-6  # steps: stamps in float seconds must not make step 20 read as 19.999999


@dataclass(frozen=True)
class EvaluatorConfig:
    delta: float = 0.96  # similarity at which a subgoal counts as reached
    lam: int = 20  # control steps a subgoal may be held
    control_rate: float = CONTROL_RATE  # Hz: what one control step is

    def __post_init__(self):
        if not (math.isfinite(self.delta) and -1.0 < self.delta <= 1.0):
            raise ValueError(f'delta = {self.delta!r} must lie in (-1, 1]')
        if not (isinstance(self.lam, int) and self.lam >= 1):
            raise ValueError(f'lambda = {self.lam!r} must be a positive whole number of steps')
        if not (math.isfinite(self.control_rate) and self.control_rate > 0):
            raise ValueError(f'control_rate = {self.control_rate!r} must be positive')


@dataclass(frozen=True)
class Verdict:
    similarity: float
    held_steps: float
    request: str | None  # 'reached', 'timeout' or None


class ProgressEvaluator:
    def __init__(self, encoder: Encoder, config: EvaluatorConfig = EvaluatorConfig()):
        self.encoder = encoder
        self.config = config
        self._goal = None  # (D,) embedding of the subgoal in force
        self._since = None  # stamp of the first frame compared with it
        self._requested_at = None  # held steps at the last request for this subgoal
        self._judged_at = None  # stamp of the last frame judged

    @property
    def has_subgoal(self) -> bool:
        return self._goal is not None

    def set_subgoal(self, image: np.ndarray) -> None:
        self._goal = self.encoder.embed(image[None])[0]
        self._since = None
        self._requested_at = None
        self._judged_at = None

    def clear(self) -> None:
        self._goal = None

    def observe(self, frame: np.ndarray, stamp: float) -> Verdict | None:
        """The verdict on one camera frame (None while no subgoal is in force, and for a frame
        less than one control step after the last one judged)."""
        if self._goal is None:
            return None
        if self._judged_at is not None and (stamp - self._judged_at) * self.config.control_rate < 1 - EPS:
            return None
        self._judged_at = stamp
        similarity = float(cosine_similarity(self.encoder.embed(frame[None])[0], self._goal))
        if self._since is None:
            self._since = stamp
        held = (stamp - self._since) * self.config.control_rate
        request = None
        if self._requested_at is None:
            if similarity >= self.config.delta:
                request = 'reached'
            elif held >= self.config.lam - EPS:
                request = 'timeout'
        elif held - self._requested_at >= self.config.lam - EPS:
            request = 'timeout'  # the subgoal asked for has not come: ask again
        if request is not None:
            self._requested_at = held
        return Verdict(similarity, held, request)
