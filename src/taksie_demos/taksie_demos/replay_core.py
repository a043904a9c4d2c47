"""ROS-free decisions of bag replay: when each message goes out, what /clock says, which topics
play under which name and QoS.

Times are int nanoseconds. Bag time maps to wall time by one line per loop,

    wall = wall_origin + (bag - bag_origin) / rate,

and loop k starts where loop k-1 ended, so a looping replay never drifts. /clock ticks at a fixed
wall period and carries the bag time of its tick.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Generic, TypeVar

from taksie_common.contract import RELIABLE_10, SENSOR_DATA, QosSpec

T = TypeVar('T')

SENSOR_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage',
                'sensor_msgs/msg/CameraInfo')
MIN_LOOP_NS = 1_000_000  # a bag of one instant still loops at most 1000 times a second


@dataclass(frozen=True)
class Timeline:
    """Bag time <-> wall time for one pass through the bag."""

    bag_origin_ns: int
    wall_origin_ns: int
    rate: float

    def __post_init__(self) -> None:
        if not self.rate > 0:
            raise ValueError(f'rate must be > 0, got {self.rate}')

    def wall_ns(self, bag_ns: int) -> int:
        return self.wall_origin_ns + round((bag_ns - self.bag_origin_ns) / self.rate)

    def bag_ns(self, wall_ns: int) -> int:
        return self.bag_origin_ns + round((wall_ns - self.wall_origin_ns) * self.rate)


@dataclass(frozen=True)
class Event(Generic[T]):
    """Something to do at `wall_ns`: publish `item` (a bag message) or, when item is None, /clock
    with `bag_ns`."""

    wall_ns: int
    bag_ns: int
    item: T | None = None
    loop: int = 0


def play(messages: Callable[[int], Iterable[tuple[int, T]]], *, start_ns: int, end_ns: int,
         wall_start_ns: int, rate: float = 1.0, loop: bool = False,
         clock_period_ns: int | None = None, max_loops: int | None = None) -> Iterator[Event[T]]:
    """The replay as events in wall-time order.

    `messages(start_ns)` gives (timestamp_ns, item) in timestamp order from start_ns on (it is
    called once a loop); messages before start_ns are dropped, `end_ns` is the last message's
    time. With `clock_period_ns`, /clock events interleave every that many wall nanoseconds,
    from wall_start_ns to the end of the last loop.
    """
    if end_ns < start_ns:
        raise ValueError(f'end_ns {end_ns} is before start_ns {start_ns}')
    if max_loops is not None and max_loops < 1:
        raise ValueError(f'max_loops must be >= 1, got {max_loops}')
    if clock_period_ns is not None and clock_period_ns <= 0:
        raise ValueError(f'clock_period_ns must be > 0, got {clock_period_ns}')
    Timeline(start_ns, wall_start_ns, rate)  # validates rate
    span_wall = max(round((end_ns - start_ns) / rate), MIN_LOOP_NS if loop else 0)
    next_tick = wall_start_ns
    k = 0
    while max_loops is None or k < max_loops:
        timeline = Timeline(start_ns, wall_start_ns + k * span_wall, rate)
        for stamp, item in messages(start_ns):
            if stamp < start_ns:
                continue
            due = timeline.wall_ns(stamp)
            while clock_period_ns is not None and next_tick <= due:
                yield Event(next_tick, _clamp(timeline.bag_ns(next_tick), start_ns, end_ns),
                            None, k)
                next_tick += clock_period_ns
            yield Event(due, stamp, item, k)
        loop_end = timeline.wall_origin_ns + span_wall
        while clock_period_ns is not None and next_tick < loop_end:
            yield Event(next_tick, _clamp(timeline.bag_ns(next_tick), start_ns, end_ns), None, k)
            next_tick += clock_period_ns
        k += 1
        if not loop:
            break
    if clock_period_ns is not None and not loop:
        yield Event(max(next_tick, timeline.wall_origin_ns + span_wall), end_ns, None, k - 1)


def _clamp(value: int, lo: int, hi: int) -> int:
    return max(lo, min(value, hi))


def parse_remap(rule: str) -> tuple[str, str]:
    """'FROM:=TO' -> ('FROM', 'TO'), both absolute topic names."""
    src, sep, dst = rule.partition(':=')
    if not sep or not src or not dst:
        raise ValueError(f'remap {rule!r} is not FROM:=TO')
    for name in (src, dst):
        if not name.startswith('/') or ' ' in name:
            raise ValueError(f'remap {rule!r}: {name!r} is not an absolute topic name')
    return src, dst


@dataclass(frozen=True)
class TopicPlan:
    bag_topic: str
    topic: str  # where it is published (after remapping)
    msgtype: str
    qos: QosSpec
    qos_source: str  # 'bag' or 'default', for the log


def playback_qos(msgtype: str, offered: list[QosSpec]) -> tuple[QosSpec, str]:
    """The QoS to publish with: the recorded offer where all offers agree on reliability and
    durability (depth <= 0, i.e. not recorded, becomes the default's), else a default by type:
    sensor data for images and camera info, reliable depth 10 otherwise."""
    default = SENSOR_DATA if msgtype in SENSOR_TYPES else RELIABLE_10
    kinds = {(q.reliability, q.durability) for q in offered}
    if len(kinds) != 1:
        return default, 'default'
    rel, dur = kinds.pop()
    depth = max((q.depth for q in offered), default=0)
    return QosSpec(rel, depth if depth > 0 else default.depth, dur), 'bag'


def plan_topics(bag_topics: dict[str, str], offered: dict[str, list[QosSpec]], *,
                topics: Iterable[str] | None = None,
                remaps: Iterable[str] = ()) -> list[TopicPlan]:
    """Which bag topics play, where and how. `bag_topics`: name -> msgtype.

    Raises ValueError for a requested topic the bag lacks, a bad remap rule, a remap of a topic
    that is not played, or two topics remapped onto one name.
    """
    rules = dict(parse_remap(r) for r in remaps)
    wanted = list(bag_topics) if topics is None else list(dict.fromkeys(topics))
    if missing := [t for t in wanted if t not in bag_topics]:
        raise ValueError(f'the bag has no topic(s) {missing}; it has {sorted(bag_topics)}')
    if stray := [src for src in rules if src not in wanted]:
        raise ValueError(f'remap of {stray}: not among the played topics {sorted(wanted)}')
    plans = []
    for name in wanted:
        qos, source = playback_qos(bag_topics[name], offered.get(name, []))
        plans.append(TopicPlan(name, rules.get(name, name), bag_topics[name], qos, source))
    targets = [p.topic for p in plans]
    if dupes := sorted({t for t in targets if targets.count(t) > 1}):
        raise ValueError(f'several bag topics would publish on {dupes}')
    return plans
