"""rclpy QoS profiles for the contract's `QosSpec`s."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from taksie_common.contract import Durability, QosSpec, Reliability, Stream

_RELIABILITY = {Reliability.RELIABLE: ReliabilityPolicy.RELIABLE,
                Reliability.BEST_EFFORT: ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {Durability.VOLATILE: DurabilityPolicy.VOLATILE,
               Durability.TRANSIENT_LOCAL: DurabilityPolicy.TRANSIENT_LOCAL}


def profile(spec: QosSpec | Stream, *, latest: bool = False) -> QoSProfile:
    """The stream's profile; ``latest``: a subscriber's queue of one, for a control loop that acts
    on the newest state only (a deeper queue drained one message per executor cycle hands it
    states from the past when the node falls behind)."""
    if isinstance(spec, Stream):
        spec = spec.qos
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if latest else spec.depth,
                      reliability=_RELIABILITY[spec.reliability],
                      durability=_DURABILITY[spec.durability])
