"""The generator's run-time loop, ROS-free: one episode's subgoals from camera frames.

`begin(instruction)` starts an episode: the command and its negative prompt are encoded once and
the progress history is emptied. Each `next(frame)` appends the frame to the history (the frames at
which subgoals were generated, as in training: `data.keyframe_pairs`), embeds it with the
representation M for the GRU, and samples the next subgoal. Subgoal `i` of an episode samples with
a seed drawn from (`seed`, the episode's first frame, `i`): a rerun with the same frames gives the
same images, and episodes from different starts draw independent noise (with `seed + i` alone every
episode's first subgoal began from one noise image, so that one evaluation run measured one draw
for all its starts). With `candidates` K > 1 each
subgoal is the medoid of K samples in M (the one most like the others): the sampler's mode rather
than one draw of it. With `history_merge` m, a frame at least m similar in M to the history's last
point replaces it instead of extending the history: a robot standing still adds no progress.
"""
from __future__ import annotations

import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from taksie_learning.images import resize_frames
from taksie_learning.representation import cosine_similarity
from taksie_learning.text import CLIPText, MiniLMText

from .model import GeneratorConfig, SubgoalGenerator
from .sampling import IMAGE_SCALE, TEXT_SCALE, make_scheduler, negative_prompt, sample


@dataclass(frozen=True)
class SamplingConfig:
    """How subgoals are sampled (paper: 50 steps; the guidance scales and why they are lower than
    the paper's: :data:`~taksie_generator.sampling.TEXT_SCALE`)."""

    steps: int = 10
    text_scale: float = TEXT_SCALE
    image_scale: float = IMAGE_SCALE
    seed: int = 0  # with the episode's key and the subgoal's index: subgoal_seed
    negative_prompts: bool = True  # antonym negative prompts from the task table (ablation: off)
    progress: bool = True  # the GRU reads the history (ablation "w/o progress encoder": empty history)
    candidates: int = 1  # samples per subgoal; above 1 the medoid in M is kept
    history_merge: float | None = None  # similarity in M at which a frame replaces the last history point
    eta: float = 0.0  # noise of each DDIM step: 0 deterministic, 1 ancestral (DDPM-like)

    def __post_init__(self) -> None:
        for name in ('steps', 'candidates'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name}: must be a positive int, got {value!r}')
        if self.history_merge is not None and not (np.isfinite(self.history_merge) and -1 < self.history_merge <= 1):
            raise ValueError(f'history_merge: must lie in (-1, 1] or be None, got {self.history_merge!r}')
        for name in ('text_scale', 'image_scale'):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f'{name}: must be a finite number >= 0, got {value!r}')
        if not (isinstance(self.eta, (int, float)) and 0 <= self.eta <= 1):
            raise ValueError(f'eta: must lie in [0, 1], got {self.eta!r}')


@dataclass(frozen=True)
class Subgoal:
    image: np.ndarray  # uint8 (S, S, 3), S the generator's image size
    index: int  # 0 for the episode's first subgoal
    instruction: str
    negative_prompt: str
    history_len: int  # generation points the GRU read, this frame included
    seconds: float  # wall time of sampling


def text_encoder_for(config: GeneratorConfig, path: str = ''):
    """The text encoder a generator was trained with: the CLIP at ``path`` when given, else the
    pretrained model's own CLIP, else the packaged MiniLM."""
    clip = path or config.pretrained
    return CLIPText(clip) if clip else MiniLMText()


def check_frame(frame: np.ndarray) -> np.ndarray:
    """An RGB camera frame uint8 ``(H, W, 3)``, or ValueError naming what is wrong with it."""
    frame = np.asarray(frame)
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3 or min(frame.shape[:2]) < 1:
        raise ValueError(f'frame must be uint8 (H, W, 3), got {frame.dtype} {frame.shape}')
    return frame


def episode_key(first_frame: np.ndarray) -> int:
    """What tells an episode's noise apart: a CRC-32 of the frame of its first request."""
    return zlib.crc32(np.ascontiguousarray(first_frame).tobytes())


def subgoal_seed(seed: int, key: int, index: int) -> int:
    """The sampling seed of subgoal ``index`` of the episode with :func:`episode_key` ``key``."""
    return int(np.random.SeedSequence([seed, key, index]).generate_state(1)[0])


def medoid(encoder, images: np.ndarray) -> int:
    """Index of the image of uint8 ``(K, H, W, 3)`` whose embedding in ``encoder`` is the most
    similar to the others' (summed cosine similarity); 0 for one image."""
    if len(images) == 1:
        return 0
    z = encoder.embed(images)
    return int(np.argmax(encoder.similarity(z[:, None], z[None]).sum(axis=1)))


class SubgoalPlanner:
    """Episode state and sampling around a trained :class:`SubgoalGenerator`.

    ``encoder`` is the representation M the generator was trained with (its ``embed`` feeds the
    GRU); ``text`` a :class:`taksie_generator.text.TextEncoder` of the checkpoint's ``text_dim``.
    """

    def __init__(self, model: SubgoalGenerator, encoder, text, sampling: SamplingConfig | None = None):
        cfg = model.config
        if encoder.dim != cfg.feature_dim:
            raise ValueError(f'encoder: {encoder.dim}-d features, but the generator was trained on '
                             f'{cfg.feature_dim}-d ones (use the representation it was trained with)')
        if text.dim != cfg.text_dim:
            raise ValueError(f'text encoder: {text.dim}-d tokens, but the generator expects {cfg.text_dim}-d')
        self.model = model.eval()
        self.encoder = encoder
        self.text = text
        self.sampling = sampling or SamplingConfig()
        self.scheduler = make_scheduler(cfg)
        self.instruction: str | None = None
        self._features: list[np.ndarray] = []  # M of the history's frames
        self._made = 0  # subgoals made in this episode
        self._key: int | None = None  # episode_key of the episode's first request
        self._tokens = self._negative = None

    @property
    def image_size(self) -> int:
        return self.model.config.image_size

    @property
    def count(self) -> int:
        """Subgoals generated in this episode so far."""
        return self._made

    def begin(self, instruction: str) -> None:
        """Start an episode for ``instruction`` (ValueError when it is empty)."""
        instruction = instruction.strip() if isinstance(instruction, str) else ''
        if not instruction:
            raise ValueError('instruction: empty; say what the robot should do')
        negative = negative_prompt(instruction) if self.sampling.negative_prompts else ''
        tokens, mask = self.text.encode([instruction, negative])
        self._tokens = (tokens[:1], mask[:1])
        self._negative = (tokens[1], mask[1], negative)
        self.instruction = instruction
        self._features, self._made, self._key = [], 0, None

    def next(self, frame: np.ndarray, *, interrupt: Callable[[], bool] | None = None) -> Subgoal:
        """The next subgoal from the current camera ``frame`` (uint8 ``(H, W, 3)``, any size).

        Raises ValueError on a bad frame or before :meth:`begin`, and
        :class:`taksie_generator.sampling.Interrupted` when ``interrupt`` stops sampling; the
        history is only extended by a subgoal that was made.
        """
        if self.instruction is None:
            raise ValueError('no instruction: call begin() first')
        frame = check_frame(frame)
        key = episode_key(frame) if self._key is None else self._key
        start = time.perf_counter()
        cfg, s = self.model.config, self.sampling
        feature = self.encoder.embed(frame[None])[0].astype(np.float32)
        merge = (s.history_merge is not None and bool(self._features)
                 and cosine_similarity(feature, self._features[-1]) >= s.history_merge)
        features = (self._features[:-1] if merge else self._features) + [feature]
        history = np.stack(features[-cfg.max_history:])
        history_len = len(history) if s.progress else 0
        k = s.candidates
        current = np.repeat(resize_frames(frame[None], cfg.image_size), k, axis=0)
        tokens, mask = self._tokens
        neg_tokens, neg_mask, negative = self._negative
        images = sample(self.model, self.scheduler, current, tokens.expand(k, -1, -1), mask.expand(k, -1),
                        neg_tokens, neg_mask, torch.as_tensor(history)[None].expand(k, -1, -1),
                        torch.tensor([history_len] * k), steps=s.steps, text_scale=s.text_scale,
                        image_scale=s.image_scale, seed=subgoal_seed(s.seed, key, self._made), eta=s.eta,
                        interrupt=interrupt).numpy()
        image = images[medoid(self.encoder, images)]
        self._features, self._made, self._key = features, self._made + 1, key
        return Subgoal(image, self._made - 1, self.instruction, negative, history_len,
                       time.perf_counter() - start)
