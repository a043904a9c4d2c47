"""Filmstrips of recorded rollouts: camera frames with the subgoal in force beside each one."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from taksie_common import bags, messages
from taksie_common import contract as c
from taksie_learning.images import resize_frames


def frames_with_subgoals(bag: Path, every: float = 1.0) -> list[tuple[float, np.ndarray, np.ndarray | None]]:
    """(seconds since the first frame, camera frame, subgoal in force or None), one per ``every`` s."""
    out, goal, t0, next_t = [], None, None, 0.0
    with bags.open_bag(bag) as reader:
        topics = [t for t in (c.CAMERA_IMAGE.topic, c.SUBGOAL.topic) if t in reader.topics]
        for m in reader.messages(topics):
            msg = reader.deserialize(m.raw, m.msgtype)
            if m.topic == c.SUBGOAL.topic:
                goal = messages.image_to_rgb(msg)
                continue
            t = m.timestamp_ns * 1e-9
            t0 = t if t0 is None else t0
            if t - t0 >= next_t:
                out.append((t - t0, messages.image_to_rgb(msg), goal))
                next_t += every
    return out


def filmstrip(bag: Path, path: Path, *, every: float = 1.0, columns: int = 12, title: str = '') -> Path:
    """A PNG of up to ``columns`` frames (top row) above the subgoal in force (bottom row)."""
    shots = frames_with_subgoals(bag, every)
    if not shots:
        raise ValueError(f'{bag}: no camera frames recorded')
    if len(shots) > columns:
        shots = [shots[i] for i in np.linspace(0, len(shots) - 1, columns).round().astype(int)]
    size = shots[0][1].shape[0]
    cells = []
    for t, frame, goal in shots:
        top = resize_frames(frame[None], size)[0]
        bottom = resize_frames(goal[None], size)[0] if goal is not None else np.zeros_like(top)
        col = Image.fromarray(np.concatenate([top, bottom], axis=0))
        ImageDraw.Draw(col).text((2, 1), f'{t:.0f}s', fill=(255, 255, 0))
        cells.append(np.asarray(col))
    strip = Image.fromarray(np.concatenate(cells, axis=1))
    if title:
        canvas = Image.new('RGB', (strip.width, strip.height + 12), (255, 255, 255))
        canvas.paste(strip, (0, 12))
        ImageDraw.Draw(canvas).text((2, 0), title, fill=(0, 0, 0))
        strip = canvas
    path.parent.mkdir(parents=True, exist_ok=True)
    strip.save(path)
    return path
