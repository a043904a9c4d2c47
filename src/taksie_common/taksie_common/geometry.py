"""Quaternion and pose arithmetic on numpy arrays. Quaternions are (x, y, z, w), as in ROS."""

import numpy as np


def normalize(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q)


def mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b, then a)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def conj(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def from_rotvec(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = v / angle
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def to_rotvec(q: np.ndarray) -> np.ndarray:
    q = normalize(q)
    if q[3] < 0:
        q = -q
    s = float(np.linalg.norm(q[:3]))
    if s < 1e-12:
        return np.zeros(3)
    return q[:3] / s * 2 * np.arctan2(s, q[3])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation vector (world frame) that turns orientation a into orientation b."""
    return to_rotvec(mul(b, conj(a)))


def step_towards(pos: np.ndarray, quat: np.ndarray, goal_pos: np.ndarray, goal_quat: np.ndarray,
                 max_dist: float, max_angle: float) -> tuple:
    """Moves a pose toward a goal by at most max_dist (m) and max_angle (rad)."""
    d = goal_pos - pos
    n = float(np.linalg.norm(d))
    if n > max_dist:
        d = d * (max_dist / n)
    r = rotation_between(quat, goal_quat)
    a = float(np.linalg.norm(r))
    if a > max_angle:
        r = r * (max_angle / a)
    return pos + d, normalize(mul(from_rotvec(r), quat))
