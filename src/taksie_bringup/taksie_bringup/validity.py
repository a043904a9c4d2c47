"""Whether a rollout through the graph ran as it would on the real robot.

The graph runs in real time on two cores only while nothing falls behind: a policy that misses
its 15 Hz ticks, or a sim that runs slower than the clock it publishes, makes a rollout that the
real robot would not have had. Each attempt records the achieved real-time factor (sim seconds
per wall second), the policy's command rate and largest gap between commands (sim time), and
the subgoals' latency (sim seconds from the frame a subgoal was made from to its arrival). A
rollout whose command rate fell below ``MIN_RATE_SHARE`` of the control rate is flagged, and
`evaluate` runs it again, up to ``MAX_TRIES`` times in all; the report uses each rollout's last
try and says how many were rerun.
"""
from __future__ import annotations

import numpy as np

from taksie_common.contract import CONTROL_RATE

MIN_RATE_SHARE = 0.9  # of the control rate
MAX_TRIES = 3


class StreamMeter:
    """Receive times (s) of one message stream, read over a window."""

    def __init__(self) -> None:
        self.times: list[float] = []

    def tick(self, now: float) -> None:
        self.times.append(now)

    def reset(self) -> None:
        self.times = []

    def window(self, start: float, end: float) -> dict:
        """``{'hz', 'gap_s'}`` of the messages received in [start, end]: the rate over the window
        and its largest silence, the window's edges included."""
        inside = [t for t in self.times if start <= t <= end]
        span = max(end - start, 1e-9)
        edges = np.diff([start, *inside, end])
        return {'hz': round(len(inside) / span, 2), 'gap_s': round(float(edges.max()), 3)}


def attempt_stats(commands: StreamMeter, start: float, end: float, wall_s: float,
                  subgoal_latencies: list[float]) -> dict:
    """The validity fields of one attempt (sim times ``start``, ``end``; wall seconds it took)."""
    stream = commands.window(start, end)
    stats = {'real_time_factor': round((end - start) / max(wall_s, 1e-9), 3),
             'command_hz': stream['hz'], 'command_gap_s': stream['gap_s']}
    if subgoal_latencies:
        stats['subgoal_latency_s'] = {'median': round(float(np.median(subgoal_latencies)), 3),
                                      'max': round(float(np.max(subgoal_latencies)), 3)}
    return stats


def flags(row: dict, rate: float = CONTROL_RATE) -> list[str]:
    """Why a rollout (or a chain: any of its attempts) is not valid; empty when it is. Rows
    without the fields (written before they existed, or a scene that could not be set up) pass."""
    attempts = row.get('subtasks', [row])
    out = []
    for a in attempts:
        hz = a.get('command_hz')
        if hz is not None and hz < MIN_RATE_SHARE * rate:
            out.append(f'{a["task"]}: commands at {hz:.1f} Hz, below {MIN_RATE_SHARE:.0%} of {rate:g} Hz')
    return out


def needs_rerun(rows: list[dict]) -> bool:
    """Whether a rollout with these tries (oldest first) is to be run again."""
    return bool(rows) and bool(rows[-1].get('invalid')) and len(rows) < MAX_TRIES


def tries_by_key(rows: list[dict], key) -> dict:
    """Rollout key -> its rows (tries), oldest first, in first-seen order."""
    tries: dict = {}
    for r in rows:
        tries.setdefault(key(r), []).append(r)
    return tries


def last_tries(rows: list[dict], key) -> tuple[list[dict], int]:
    """(each rollout's last try, in first-seen order; how many rollouts were tried more than once)."""
    tries = tries_by_key(rows, key)
    return [t[-1] for t in tries.values()], sum(len(t) > 1 for t in tries.values())
