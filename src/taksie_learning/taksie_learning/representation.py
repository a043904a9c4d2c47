"""The progress representation ``M``: frames -> embeddings, and cosine similarity between them.

Shapes: ``N`` frames, ``H x W`` camera pixels, ``S`` the encoder's square input size, ``D`` the
embedding size. Every encoder takes uint8 RGB frames ``(N, H, W, 3)`` and returns float32
``(N, D)``; it resizes the shorter side to ``S`` and centre-crops (square camera frames are just
resized), scales to [0, 1] and normalises inside its network.

Kinds (``EncoderConfig.kind``):

- ``tcn``: a small in-domain CNN trained with R3M's time-contrastive objective
  (:mod:`taksie_learning.train_representation`); ``D = dim``.
- ``r3m``: torchvision ResNet-18/34/50 with ``fc = Identity`` loaded from a published R3M
  checkpoint (``torch.load(p)["r3m"]``, keys ``module.convnet.*``); ImageNet mean/std; 512/512/2048-d,
  not normalised.
- ``liv``: CLIP's RN50 image tower ("modified ResNet": 3-conv stem, anti-aliased strided convs,
  attention pooling) loaded from a published LIV checkpoint (``torch.load(p)["liv"]``, keys
  ``module.model.visual.*``); CLIP mean/std, 224 px; 1024-d.
- ``pixels``: the raw-pixels baseline: ``S x S`` RGB flattened and standardised per frame
  (zero mean, unit variance over its ``3 S^2`` values); ``D = 3 S^2``.

Published ``.pt`` files are read with ``torch.load(..., weights_only=True)`` only (tensors and
plain containers, never arbitrary pickled objects).
"""
from __future__ import annotations

import abc
import dataclasses
import os
import pickle
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
import torch.nn.functional as F
import torchvision
from torch import nn

from taksie_learning import checkpoint
from taksie_learning.checkpoint import CheckpointError

KINDS = ('tcn', 'r3m', 'liv', 'pixels')
R3M_DIMS = {'resnet18': 512, 'resnet34': 512, 'resnet50': 2048}
LIV_DIM = 1024
LIV_INPUT = 224
DEFAULT_INPUT = {'tcn': 64, 'r3m': 224, 'liv': LIV_INPUT, 'pixels': 32}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
R3M_KEY, R3M_PREFIX = 'r3m', 'module.convnet.'
LIV_KEY, LIV_PREFIX = 'liv', 'module.model.visual.'


@dataclass(frozen=True)
class EncoderConfig:
    """Which encoder, at which size. ``0`` for ``input_size`` / ``dim`` means "the kind's value".

    ``input_size``: S (tcn 64, r3m 224, liv 224 only, pixels 32). ``dim``: D, free only for tcn.
    ``width``: tcn channels of the first conv (multiple of 8). ``arch``: r3m ResNet depth.
    ``weights``: path of a published R3M / LIV ``.pt`` file (r3m, liv only).
    """

    KIND: ClassVar[str] = 'taksie_learning.encoder'
    VERSION: ClassVar[int] = 1

    kind: str = 'tcn'
    input_size: int = 0
    dim: int = 0
    width: int = 32
    arch: str = 'resnet18'
    weights: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f'kind: {self.kind!r} is not one of {KINDS}')
        size = self.input_size or DEFAULT_INPUT[self.kind]
        if size < (32 if self.kind in ('tcn', 'r3m') else 8):
            raise ValueError(f'input_size: {size} is too small for {self.kind}')
        if self.kind == 'liv' and size != LIV_INPUT:
            raise ValueError(f'input_size: liv (CLIP RN50) takes {LIV_INPUT} px, got {size}')
        if self.kind == 'r3m' and self.arch not in R3M_DIMS:
            raise ValueError(f'arch: {self.arch!r} is not one of {tuple(R3M_DIMS)}')
        if self.kind == 'tcn' and (self.width < 8 or self.width % 8):
            raise ValueError(f'width: {self.width} must be a positive multiple of 8')
        fixed = {'tcn': 0, 'r3m': R3M_DIMS.get(self.arch, 0), 'liv': LIV_DIM,
                 'pixels': 3 * size * size}[self.kind]
        dim = self.dim or fixed or 128
        if fixed and dim != fixed:
            raise ValueError(f'dim: {self.kind} gives {fixed}-d embeddings, got dim={self.dim}')
        if dim < 1:
            raise ValueError(f'dim: must be positive, got {dim}')
        if self.weights is not None and self.kind not in ('r3m', 'liv'):
            raise ValueError(f'weights: only r3m and liv load published files, kind is {self.kind!r}')
        object.__setattr__(self, 'input_size', size)
        object.__setattr__(self, 'dim', dim)


# --- networks: (B, 3, S, S) float in [0, 1] -> (B, D) -------------------------------------------

class EncoderNet(nn.Module):
    """Normalise by ``mean``/``std`` (non-persistent buffers), then run ``backbone``."""

    def __init__(self, backbone: nn.Module, mean: Sequence[float], std: Sequence[float]) -> None:
        super().__init__()
        self.backbone = backbone
        self.register_buffer('mean', torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer('std', torch.tensor(std).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, S, S) in [0, 1] -> (B, D)."""
        return self.backbone((x - self.mean) / self.std)


def _conv_gn(cin: int, cout: int, kernel: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, kernel, stride, kernel // 2, bias=False),
                         nn.GroupNorm(8, cout), nn.ReLU(inplace=True))


class TCNBackbone(nn.Module):
    """Five conv + GroupNorm + ReLU layers (strides 2, 2, 2, 1, 2; channels w, 2w, 4w, 4w, 8w),
    average-pooled to a 4 x 4 map (keeps where things are), flattened, linear to D."""

    def __init__(self, width: int, dim: int) -> None:
        super().__init__()
        w = width
        self.features = nn.Sequential(_conv_gn(3, w, 5, 2), _conv_gn(w, 2 * w, 3, 2),
                                      _conv_gn(2 * w, 4 * w, 3, 2), _conv_gn(4 * w, 4 * w, 3, 1),
                                      _conv_gn(4 * w, 8 * w, 3, 2))
        self.pool = nn.AdaptiveAvgPool2d(4)
        self.head = nn.Linear(8 * w * 16, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, S, S) normalised -> (B, D)."""
        return self.head(self.pool(self.features(x)).flatten(1))


class PixelsBackbone(nn.Module):
    """Flatten (B, 3, S, S) and standardise each row to zero mean, unit variance."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        flat = x.flatten(1)
        mean = flat.mean(1, keepdim=True)
        std = flat.std(1, keepdim=True, unbiased=False)
        return (flat - mean) / (std + 1e-6)


class CLIPBottleneck(nn.Module):
    """CLIP's bottleneck: strided blocks downsample with an average pool before conv3 (and before
    the 1x1 projection of the shortcut) instead of a strided conv."""

    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        out = planes * self.expansion
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.avgpool = nn.AvgPool2d(stride) if stride > 1 else nn.Identity()
        self.conv3 = nn.Conv2d(planes, out, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out)
        self.downsample: nn.Module | None = None
        if stride > 1 or inplanes != out:
            self.downsample = nn.Sequential(OrderedDict([
                ('-1', nn.AvgPool2d(stride)),
                ('0', nn.Conv2d(inplanes, out, 1, bias=False)),
                ('1', nn.BatchNorm2d(out))]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = F.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(self.avgpool(y)))
        shortcut = x if self.downsample is None else self.downsample(x)
        return F.relu(y + shortcut)


class CLIPAttentionPool(nn.Module):
    """One query (the mean of the map) attends over [mean, map] with learned positions."""

    def __init__(self, spatial: int, embed_dim: int, heads: int, output_dim: int) -> None:
        super().__init__()
        self.heads = heads
        self.positional_embedding = nn.Parameter(torch.randn(spatial ** 2 + 1, embed_dim) / embed_dim ** 0.5)
        self.k_proj = nn.Linear(embed_dim, embed_dim)
        self.q_proj = nn.Linear(embed_dim, embed_dim)
        self.v_proj = nn.Linear(embed_dim, embed_dim)
        self.c_proj = nn.Linear(embed_dim, output_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, C, h, w) with h * w = spatial^2 -> (B, output_dim)."""
        b, c = x.shape[:2]
        tokens = x.flatten(2).transpose(1, 2)                       # (B, L, C)
        tokens = torch.cat([tokens.mean(1, keepdim=True), tokens], 1) + self.positional_embedding
        split = lambda t: t.view(b, t.shape[1], self.heads, c // self.heads).transpose(1, 2)
        q = split(self.q_proj(tokens[:, :1]))                       # (B, heads, 1, C/heads)
        k, v = split(self.k_proj(tokens)), split(self.v_proj(tokens))
        pooled = F.scaled_dot_product_attention(q, k, v)            # scale (C/heads)^-0.5
        return self.c_proj(pooled.transpose(1, 2).reshape(b, c))


class CLIPModifiedResNet(nn.Module):
    """CLIP's image tower for the ResNet models, parameter names as OpenAI CLIP's ``visual.*``.

    RN50: ``layers=(3, 4, 6, 3)``, ``width=64``, 32 heads, 1024-d output at 224 px.
    """

    def __init__(self, layers: Sequence[int] = (3, 4, 6, 3), output_dim: int = LIV_DIM,
                 heads: int = 32, input_resolution: int = LIV_INPUT, width: int = 64) -> None:
        super().__init__()
        half = width // 2
        self.conv1 = nn.Conv2d(3, half, 3, stride=2, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(half)
        self.conv2 = nn.Conv2d(half, half, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(half)
        self.conv3 = nn.Conv2d(half, width, 3, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(width)
        self.avgpool = nn.AvgPool2d(2)
        self._inplanes = width
        self.layer1 = self._make_layer(width, layers[0])
        self.layer2 = self._make_layer(width * 2, layers[1], stride=2)
        self.layer3 = self._make_layer(width * 4, layers[2], stride=2)
        self.layer4 = self._make_layer(width * 8, layers[3], stride=2)
        self.attnpool = CLIPAttentionPool(input_resolution // 32, width * 32, heads, output_dim)

    def _make_layer(self, planes: int, blocks: int, stride: int = 1) -> nn.Sequential:
        mods = [CLIPBottleneck(self._inplanes, planes, stride)]
        self._inplanes = planes * CLIPBottleneck.expansion
        mods += [CLIPBottleneck(self._inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 3, 224, 224) CLIP-normalised -> (B, output_dim)."""
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = self.avgpool(F.relu(self.bn3(self.conv3(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.attnpool(x)


def r3m_resnet(arch: str) -> nn.Module:
    """torchvision ResNet-``arch`` (random init, no download) with ``fc = Identity``."""
    net = getattr(torchvision.models, arch)(weights=None)
    net.fc = nn.Identity()
    return net


def build_net(config: EncoderConfig) -> EncoderNet:
    """The randomly initialised network of ``config`` (nothing is loaded)."""
    if config.kind == 'tcn':
        return EncoderNet(TCNBackbone(config.width, config.dim), IMAGENET_MEAN, IMAGENET_STD)
    if config.kind == 'r3m':
        return EncoderNet(r3m_resnet(config.arch), IMAGENET_MEAN, IMAGENET_STD)
    if config.kind == 'liv':
        return EncoderNet(CLIPModifiedResNet(), CLIP_MEAN, CLIP_STD)
    return EncoderNet(PixelsBackbone(), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


# --- published checkpoints ------------------------------------------------------------------------

def read_published(path: str | os.PathLike[str], top_key: str, prefix: str) -> dict[str, torch.Tensor]:
    """``torch.load(path, weights_only=True)[top_key]``, keys under ``prefix`` with it stripped.

    Keys outside ``prefix`` (language heads, CLIP's text tower) are dropped.
    """
    try:
        blob = torch.load(path, map_location='cpu', weights_only=True)
    except FileNotFoundError as err:
        raise CheckpointError(f'{path}: no such file') from err
    except (pickle.UnpicklingError, RuntimeError, OSError, EOFError, ValueError) as err:
        raise CheckpointError(f'{path}: not a tensors-only torch checkpoint '
                              f'(read with weights_only=True): {err}') from err
    if not isinstance(blob, Mapping) or top_key not in blob:
        found = sorted(map(str, blob)) if isinstance(blob, Mapping) else type(blob).__name__
        raise CheckpointError(f'{path}: no {top_key!r} entry (found {found})')
    state = blob[top_key]
    if not isinstance(state, Mapping):
        raise CheckpointError(f'{path}: {top_key!r} is a {type(state).__name__}, not a state dict')
    kept = {k[len(prefix):]: v for k, v in state.items() if isinstance(k, str) and k.startswith(prefix)}
    if not kept:
        raise CheckpointError(f'{path}: no keys start with {prefix!r} under {top_key!r}')
    bad = [k for k, v in kept.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f'{path}: key {prefix + bad[0]!r} is not a tensor')
    return kept


def load_published(config: EncoderConfig, net: EncoderNet) -> None:
    """Load ``config.weights`` (an R3M or LIV ``.pt``) into ``net.backbone``, strictly."""
    assert config.weights is not None
    top_key, prefix = (R3M_KEY, R3M_PREFIX) if config.kind == 'r3m' else (LIV_KEY, LIV_PREFIX)
    state = read_published(config.weights, top_key, prefix)
    checkpoint.load_state_dict_checked(net.backbone, state, source=f'{config.weights} [{top_key!r}]',
                                       key_prefix=prefix)


# --- the interface ---------------------------------------------------------------------------------

def cosine_similarity(a: np.ndarray, b: np.ndarray) -> np.ndarray | float:
    """Cosine similarity over the last axis of ``a`` (..., D) and ``b`` (..., D) (broadcast)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    num = (a * b).sum(-1)
    den = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    out = num / np.maximum(den, 1e-12)
    return float(out) if np.ndim(out) == 0 else out


class Encoder(abc.ABC):
    """``M``: uint8 frames (N, H, W, 3) -> float32 embeddings (N, D)."""

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """D."""

    @property
    @abc.abstractmethod
    def input_size(self) -> int:
        """S, the square size frames are resized to."""

    @abc.abstractmethod
    def embed(self, frames: np.ndarray) -> np.ndarray:
        """frames: uint8 (N, H, W, 3) -> float32 (N, D)."""

    def similarity(self, a: np.ndarray, b: np.ndarray) -> np.ndarray | float:
        """Cosine similarity of embeddings a (..., D) and b (..., D)."""
        return cosine_similarity(a, b)


def frames_to_input(frames: np.ndarray, size: int, *, mode: str = 'bilinear') -> torch.Tensor:
    """uint8 (N, H, W, 3) -> float32 (N, 3, S, S) in [0, 1]: shorter side resized to S
    (antialiased), then centre-cropped."""
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f'frames must be uint8 (N, H, W, 3), got {frames.dtype} {frames.shape}')
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    h, w = x.shape[-2:]
    if (h, w) != (size, size):
        scale = size / min(h, w)
        new = (max(size, round(h * scale)), max(size, round(w * scale)))
        x = F.interpolate(x, size=new, mode=mode, antialias=True, align_corners=False)
        top, left = (new[0] - size) // 2, (new[1] - size) // 2
        x = x[:, :, top:top + size, left:left + size].clamp_(0.0, 1.0)
    return x.contiguous()


class TorchEncoder(Encoder):
    """Any :class:`EncoderNet` behind the :class:`Encoder` interface (fp32, CPU unless moved)."""

    def __init__(self, config: EncoderConfig, net: EncoderNet, *, batch_size: int = 64,
                 device: str | torch.device = 'cpu') -> None:
        if batch_size < 1:
            raise ValueError(f'batch_size: must be positive, got {batch_size}')
        self.config = config
        self.net = net.float().to(device).eval()
        self.batch_size = batch_size
        self.device = torch.device(device)
        self._mode = 'bicubic' if config.kind == 'liv' else 'bilinear'

    @property
    def dim(self) -> int:
        return self.config.dim

    @property
    def input_size(self) -> int:
        return self.config.input_size

    def embed(self, frames: np.ndarray) -> np.ndarray:
        """frames: uint8 (N, H, W, 3) -> float32 (N, D), in batches of ``batch_size``."""
        if frames.ndim == 3:
            raise ValueError(f'frames must be (N, H, W, 3); for one frame pass frames[None], '
                             f'got {frames.shape}')
        out = np.empty((len(frames), self.dim), np.float32)
        with torch.no_grad():
            for start in range(0, len(frames), self.batch_size):
                chunk = frames_to_input(frames[start:start + self.batch_size], self.input_size,
                                        mode=self._mode).to(self.device)
                out[start:start + len(chunk)] = self.net(chunk).float().cpu().numpy()
        return out


def build_encoder(config: EncoderConfig, *, random_init: bool = False) -> TorchEncoder:
    """The encoder ``config`` describes, ready to embed.

    r3m / liv load ``config.weights``; tcn has no weights here (train it, then
    :func:`load_encoder`). Without weights, ``random_init=True`` must be said explicitly.
    """
    net = build_net(config)
    if config.kind in ('r3m', 'liv') and config.weights is not None:
        load_published(config, net)
    elif config.kind != 'pixels' and not random_init:
        hint = ('set weights to a published .pt' if config.kind in ('r3m', 'liv')
                else 'load a trained checkpoint with load_encoder')
        raise ValueError(f'weights: a {config.kind} encoder without weights is random; {hint} '
                         f'or pass random_init=True')
    return TorchEncoder(config, net)


def save_encoder(directory: str | os.PathLike[str], encoder: TorchEncoder) -> Path:
    """Write ``encoder`` as a checkpoint directory (config.json + model.safetensors)."""
    config = dataclasses.replace(encoder.config, weights=None)  # the weights now travel with it
    return checkpoint.save(directory, config, encoder.net)


def load_encoder(directory: str | os.PathLike[str]) -> TorchEncoder:
    """Read a checkpoint directory written by :func:`save_encoder` or the tcn trainer."""
    config, net = checkpoint.load(directory, EncoderConfig, build_net)
    return TorchEncoder(config, net)


def add_arguments(parser) -> None:
    """--encoder DIR (a trained checkpoint) or --kind with --weights (published R3M / LIV)."""
    parser.add_argument('--encoder', type=Path, default=None,
                        help='a trained encoder checkpoint (config.json + model.safetensors)')
    parser.add_argument('--kind', choices=KINDS, default=None,
                        help='instead of --encoder: pixels, or r3m / liv with --weights')
    parser.add_argument('--weights', type=Path, default=None, help='published R3M or LIV .pt file')
    parser.add_argument('--arch', default='resnet18', help='R3M ResNet (resnet18/34/50)')


def from_arguments(args) -> TorchEncoder:
    if args.encoder is not None:
        return load_encoder(args.encoder)
    if args.kind is None:
        raise ValueError('give --encoder DIR, or --kind pixels, or --kind r3m|liv --weights FILE')
    return build_encoder(EncoderConfig(kind=args.kind, arch=args.arch,
                                       weights=None if args.weights is None else str(args.weights)))
