"""Franka Research 3 facts: joint names, limits and poses (franka_description, Franka's datasheet)."""

import math

import numpy as np

ARM_JOINTS = tuple(f'fr3_joint{i}' for i in range(1, 8))
FINGER_JOINTS = ('fr3_finger_joint1', 'fr3_finger_joint2')

# Joint position ranges (rad) from the FR3 URDF.
JOINT_LOWER = np.array([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159])
JOINT_UPPER = np.array([2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159])
JOINT_VELOCITY = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])  # rad/s
JOINT_ACCELERATION = 10.0  # rad/s^2, every joint
JOINT_TORQUE = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # Nm

HOME = np.array([0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4])

# Cartesian hard limits of the real arm; a learned policy runs far below (the bridge's cap).
CARTESIAN_SPEED_HARD = 3.0  # m/s
CARTESIAN_ROT_SPEED_HARD = 2.5  # rad/s

GRIPPER_MAX_WIDTH = 0.08  # m
HAND_TCP_OFFSET = 0.1034  # m, fr3_hand_tcp past fr3_hand along z

BASE_FRAMES = ('base', 'fr3_link0')  # the same frame under its two names
