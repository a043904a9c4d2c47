"""Cartesian impedance control: the torque law behind CRISP's `/target_pose` on the real FR3.

ROS-free and PyBullet-free: it maps the arm's state and kinematics to joint torques,

    tau = J^T (K e + D (v_d - v)) + N (K_n (q_n - q) - D_n dq) + tau_limits + tau_bias

- e: the commanded pose's offset from the TCP (position, rotation vector; base frame), v the TCP's
  twist J dq and v_d the commanded pose's own twist (the damping acts on the tracking error);
- K: `stiffness` (N/m) and `rot_stiffness` (Nm/rad); D critically damps the task-space inertia
  Lambda = (J M^-1 J^T)^-1 along every direction: D = K^1/2 Lambda^1/2 + Lambda^1/2 K^1/2;
- N = I - J^T Jbar^T, with Jbar the dynamically consistent inverse: a posture spring toward
  q_n that never pushes the TCP;
- tau_limits: a spring that pushes a joint back inside its range once it comes within
  LIMIT_MARGIN of an end;
- tau_bias: gravity and Coriolis (inverse dynamics at zero acceleration);
clamped to the FR3 torque limits. In contact the TCP presses with K times how far the commanded
pose lies inside the surface, which is the point: a target a millimetre inside a block costs
`stiffness` / 1000 N, not a reflex.
"""

import math
from dataclasses import dataclass

import numpy as np

from taksie_common import fr3

LIMIT_MARGIN = 0.1  # rad from a joint's end where its limit spring starts
LIMIT_STIFFNESS = 50.0  # Nm/rad


@dataclass(frozen=True)
class ImpedanceGains:
    stiffness: float = 600.0  # N/m, each axis; Franka's example runs 150-400, FZI's 1000
    rot_stiffness: float = 50.0  # Nm/rad
    nullspace_stiffness: float = 10.0  # Nm/rad toward the posture the arm started from

    def __post_init__(self):
        for name, hi in (('stiffness', 5000.0), ('rot_stiffness', 500.0),
                         ('nullspace_stiffness', 200.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= hi):
                raise ValueError(f'{name} = {value!r} must lie in (0, {hi}]')


def sqrt_spd(a: np.ndarray) -> np.ndarray:
    """The symmetric square root of a symmetric positive semi-definite matrix."""
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def torque(gains: ImpedanceGains, *, jacobian: np.ndarray, mass: np.ndarray, bias: np.ndarray,
           q: np.ndarray, dq: np.ndarray, error: np.ndarray, twist_desired: np.ndarray,
           posture: np.ndarray) -> np.ndarray:
    """Joint torques (7,) for a 6x7 TCP `jacobian` (linear rows first), 7x7 `mass` matrix,
    gravity + Coriolis `bias` (7,), joint state `q`, `dq`, pose `error` (6,: position, rotation
    vector), the commanded pose's twist `twist_desired` (6,) and the nullspace `posture` (7,)."""
    k = np.array([gains.stiffness] * 3 + [gains.rot_stiffness] * 3)
    m_inv = np.linalg.inv(mass)
    lam = np.linalg.inv(jacobian @ m_inv @ jacobian.T + 1e-6 * np.eye(6))
    k_half, lam_half = np.diag(np.sqrt(k)), sqrt_spd(lam)
    damping = k_half @ lam_half + lam_half @ k_half
    wrench = k * error + damping @ (twist_desired - jacobian @ dq)

    j_bar = m_inv @ jacobian.T @ lam  # dynamically consistent inverse (7x6)
    null = np.eye(7) - jacobian.T @ j_bar.T
    kn = gains.nullspace_stiffness
    tau_null = null @ (kn * (posture - q) - 2.0 * math.sqrt(kn) * dq)

    inside_lo, inside_hi = fr3.JOINT_LOWER + LIMIT_MARGIN, fr3.JOINT_UPPER - LIMIT_MARGIN
    tau_limits = LIMIT_STIFFNESS * (np.clip(q, inside_lo, inside_hi) - q)
    tau = jacobian.T @ wrench + tau_null + tau_limits + bias
    return np.clip(tau, -fr3.JOINT_TORQUE, fr3.JOINT_TORQUE)
