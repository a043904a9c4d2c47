"""Image helpers every model shares."""
import numpy as np
import torch
from torch.nn import functional as F


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 ``(N, H, W, 3)`` -> uint8 ``(N, size, size, 3)`` by area averaging (training and run
    time resize the same way)."""
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f'frames must be uint8 (N, H, W, 3), got {frames.dtype} {frames.shape}')
    if frames.shape[1:3] == (size, size):
        return frames
    x = torch.as_tensor(frames).permute(0, 3, 1, 2).float()
    small = F.interpolate(x, size=(size, size), mode='area').round().clamp(0, 255)
    return small.to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()
