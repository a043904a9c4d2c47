"""Noise schedule, training loss and DDIM sampling with three-way (text + image) guidance.

Three-way guidance (docs/algorithm.md, InstructPix2Pix):

    eps = e(n, 0) + s_img * (e(n, I) - e(n, 0)) + s_txt * (e(c, I) - e(n, I))

``c`` the command's tokens, ``n`` the negative prompt's (the empty prompt when there is none),
``I`` the current image and ``0`` the zero image. The three predictions come from one batched call
of the network (batch ``3 B``). With ``s_img = s_txt = 1`` it is exactly ``e(c, I)``.
"""
from __future__ import annotations

from collections.abc import Callable

import torch
from diffusers import DDIMScheduler
from torch.nn import functional as F

from taksie_common import tasks
from taksie_generator.model import GeneratorConfig, images_to_tensor, tensor_to_images

# eps_fn(noisy (N,3,H,W), t (N,), current (N,3,H,W), tokens (N,L,D), mask (N,L),
#        history (N,K,F), history_len (N,)) -> eps (N,3,H,W); a SubgoalGenerator is one.
EpsFn = Callable[..., torch.Tensor]

ANTONYMS = {'open': 'close', 'close': 'open', 'left': 'right', 'right': 'left', 'on': 'off',
            'off': 'on', 'stack': 'unstack', 'unstack': 'stack'}
NO_NEGATIVE = ('lift', 'place', 'into')  # irreversible tasks: empty negative prompt


def negative_prompt(command: str) -> str:
    """The negative prompt of a command: its task's antonym instruction when the command is a
    task's instruction (`taksie_common.tasks`), else the command with its reversible-task words
    swapped (open <-> close, left <-> right, on <-> off, stack <-> unstack); empty for lift /
    place / push-into tasks and for commands without such a word."""
    for task in tasks.TASKS.values():
        if task.instruction == command.strip():
            return task.negative_prompt
    words = command.split()
    if any(w.lower() in NO_NEGATIVE for w in words):
        return ''
    swapped = [ANTONYMS.get(w.lower(), w) for w in words]
    return ' '.join(swapped) if swapped != words else ''


def make_scheduler(config: GeneratorConfig) -> DDIMScheduler:
    """The DDIM scheduler of ``config``'s training schedule (used both to add noise in training
    and to sample). Pixel space in [-1, 1], so samples are clipped to [-1, 1] at every step."""
    return DDIMScheduler(num_train_timesteps=config.num_train_timesteps,
                         beta_schedule=config.beta_schedule, clip_sample=True, clip_sample_range=1.0,
                         set_alpha_to_one=True, steps_offset=0, prediction_type=config.prediction_type,
                         timestep_spacing='trailing')


CHANGE_THRESHOLD = 0.1  # in [-1, 1] units (13 of 255): a pixel the subgoal changes


def change_weights(target: torch.Tensor, current: torch.Tensor, weight: float, size: int) -> torch.Tensor:
    """Per-pixel loss weights ``(B, 1, size, size)``: ``1 + weight`` where the subgoal image
    ``target`` differs from the ``current`` one (both ``(B, 3, H, W)`` in [-1, 1]) by more than
    :data:`CHANGE_THRESHOLD` in any channel (the arm, the hand and what they move), 1 elsewhere;
    area-averaged to the diffusion space's ``size``."""
    changed = ((target - current).abs().amax(dim=1, keepdim=True) > CHANGE_THRESHOLD).to(target.dtype)
    w = 1.0 + weight * changed
    return w if w.shape[-1] == size else F.interpolate(w, size=(size, size), mode='area')


def diffusion_loss(eps_fn: EpsFn, scheduler: DDIMScheduler, target: torch.Tensor, current: torch.Tensor,
                   text_tokens: torch.Tensor, text_mask: torch.Tensor, history: torch.Tensor,
                   history_len: torch.Tensor, *, generator: torch.Generator | None = None,
                   weights: torch.Tensor | None = None) -> torch.Tensor:
    """MSE of the network's prediction (noise, velocity or image, as the scheduler's
    ``prediction_type``) on ``target (B, C, H, W)`` at uniformly drawn timesteps; with ``weights``
    (broadcastable to it, e.g. :func:`change_weights`) the weighted mean, so the loss keeps its
    scale.

    Apply :func:`taksie_generator.model.condition_dropout` to the conditioning first.
    """
    b = target.shape[0]
    noise = torch.randn(target.shape, generator=generator).to(target)
    t = torch.randint(0, scheduler.config.num_train_timesteps, (b,), generator=generator).to(target.device)
    noisy = scheduler.add_noise(target, noise, t)
    kind = scheduler.config.prediction_type
    if kind == 'epsilon':
        goal = noise
    elif kind == 'v_prediction':
        goal = scheduler.get_velocity(target, noise, t)
    else:
        goal = target
    error = (eps_fn(noisy, t, current, text_tokens, text_mask, history, history_len) - goal) ** 2
    if weights is None:
        return error.mean()
    weights = weights.expand_as(error)
    return (weights * error).sum() / weights.sum()


def combine_guidance(e_uncond: torch.Tensor, e_image: torch.Tensor, e_full: torch.Tensor, *,
                     text_scale: float, image_scale: float) -> torch.Tensor:
    """``e(n,0) + s_img (e(n,I) - e(n,0)) + s_txt (e(c,I) - e(n,I))`` with ``e_uncond = e(n,0)``,
    ``e_image = e(n,I)``, ``e_full = e(c,I)``."""
    return e_uncond + image_scale * (e_image - e_uncond) + text_scale * (e_full - e_image)


class Interrupted(Exception):
    """Sampling was stopped by its ``interrupt`` callback."""


def _generator(seed: int | torch.Generator | None) -> torch.Generator:
    if isinstance(seed, torch.Generator):
        return seed
    g = torch.Generator()
    g.manual_seed(0 if seed is None else int(seed))
    return g


# Guidance scales s_txt / s_img (paper: 2.5 / 2.5). 1.5 / 1.5 here: at 2.5 / 2.5 the small model's
# subgoals carried over-guidance halos (a blue blob ringed in orange where the image-free
# prediction had the desk) and lay farther from the true keyframe in M (0.083 against 0.067 on the
# 231 held-out pairs); the policy completed as many with either (79 of 135 in `sim_check`).
TEXT_SCALE = 1.5
IMAGE_SCALE = 1.5


@torch.no_grad()
def sample(eps_fn: EpsFn, scheduler: DDIMScheduler, current, text_tokens: torch.Tensor,
           text_mask: torch.Tensor, negative_tokens: torch.Tensor, negative_mask: torch.Tensor,
           history: torch.Tensor, history_len: torch.Tensor, *, steps: int = 50,
           text_scale: float = TEXT_SCALE, image_scale: float = IMAGE_SCALE,
           seed: int | torch.Generator | None = 0, eta: float = 0.0,
           interrupt: Callable[[], bool] | None = None) -> torch.Tensor:
    """Generate subgoal images: uint8 ``(B, H, W, 3)`` from current frames uint8 ``(B, H, W, 3)``.

    ``text_tokens``/``text_mask`` ``(B, L, D)``/``(B, L)`` encode the command;
    ``negative_tokens``/``negative_mask`` the negative prompt, same shapes or ``(L, D)``/``(L,)``
    to share one (encode ``['']`` when there is none); ``history (B, K, F)``, ``history_len (B,)``.
    ``seed`` (an int or a CPU ``torch.Generator``) fixes the initial noise and, with ``eta`` > 0, the
    noise every DDIM step adds (eta 0: deterministic DDIM; 1: as DDPM's ancestral steps).
    ``interrupt`` is asked before every denoising step; when it returns True, :class:`Interrupted`
    is raised.
    """
    # 1. check and prepare inputs
    if steps < 1:
        raise ValueError(f'steps: must be >= 1, got {steps}')
    if not 0 <= eta <= 1:
        raise ValueError(f'eta: must lie in [0, 1], got {eta!r}')
    image = images_to_tensor(current)
    encode, decode = getattr(eps_fn, 'encode', None), getattr(eps_fn, 'decode', None)
    if encode is not None:  # a SubgoalGenerator: its diffusion space (pixels or VAE latents)
        image = encode(image)
    b = image.shape[0]
    if negative_tokens.dim() == 2:
        negative_tokens = negative_tokens.unsqueeze(0).expand(b, -1, -1)
    if negative_mask.dim() == 1:
        negative_mask = negative_mask.unsqueeze(0).expand(b, -1)
    if tuple(negative_tokens.shape) != tuple(text_tokens.shape):
        raise ValueError(f'negative_tokens has shape {tuple(negative_tokens.shape)}, '
                         f'text_tokens {tuple(text_tokens.shape)}')
    if tuple(negative_mask.shape) != tuple(text_mask.shape):
        raise ValueError(f'negative_mask has shape {tuple(negative_mask.shape)}, '
                         f'text_mask {tuple(text_mask.shape)}')
    # 2. the three-way batch: [e(n, 0), e(n, I), e(c, I)]
    image3 = torch.cat([torch.zeros_like(image), image, image])
    tokens3 = torch.cat([negative_tokens, negative_tokens, text_tokens])
    mask3 = torch.cat([negative_mask, negative_mask, text_mask])
    history3, len3 = history.repeat(3, 1, 1), history_len.repeat(3)
    # 3. initial noise and timesteps
    generator = _generator(seed)
    x = torch.randn(image.shape, generator=generator)
    scheduler.set_timesteps(steps)
    # 4. denoise
    for t in scheduler.timesteps:
        if interrupt is not None and interrupt():
            raise Interrupted(f'sampling interrupted before timestep {int(t)}')
        e = eps_fn(x.repeat(3, 1, 1, 1), t.expand(3 * b), image3, tokens3, mask3, history3, len3)
        e_uncond, e_image, e_full = e.chunk(3)
        eps = combine_guidance(e_uncond, e_image, e_full, text_scale=text_scale, image_scale=image_scale)
        x = scheduler.step(eps, t, x, eta=eta, generator=generator, return_dict=False)[0]
    # 5. back to images
    return tensor_to_images(decode(x) if decode is not None else x)
