"""Argument types the training commands share."""
from __future__ import annotations

import argparse


def int_tuple(text: str) -> tuple[int, ...]:
    """``'48,64,64'`` -> ``(48, 64, 64)``: an argparse type for channel lists."""
    try:
        return tuple(int(v) for v in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a comma-separated list of ints') from None


DEVICES = ('auto', 'cpu', 'cuda')


def resolve_device(name: str):
    """``auto`` -> CUDA where torch sees a GPU, else the CPU; ``cuda`` without one is an error."""
    import torch
    if name not in DEVICES:
        raise ValueError(f'device {name!r} is not one of {DEVICES}')
    if name == 'cuda' and not torch.cuda.is_available():
        raise ValueError('device cuda: torch sees no CUDA GPU on this machine')
    return torch.device('cuda' if name == 'cuda' or (name == 'auto' and torch.cuda.is_available()) else 'cpu')
