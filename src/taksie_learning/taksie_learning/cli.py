"""Argument types the training commands share."""
from __future__ import annotations

import argparse


def int_tuple(text: str) -> tuple[int, ...]:
    """``'48,64,64'`` -> ``(48, 64, 64)``: an argparse type for channel lists."""
    try:
        return tuple(int(v) for v in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a comma-separated list of ints') from None
