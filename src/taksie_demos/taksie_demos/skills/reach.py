"""The arm's kinematics the planners and the scene arrangement need: the start pose of a scene's arm,
the blocks nearest the hand.
"""

import numpy as np

from taksie_common import fr3
from taksie_common.scene_state import SceneState
from taksie_sim_bridge import assets

from .desk import tcp_quat, tcp_yaw


class _Kinematics:
    """A private, physics-free PyBullet copy of the FR3 stand-in for inverse kinematics."""

    def __init__(self):
        import pybullet as pb
        self.pb = pb
        self.client = pb.connect(pb.DIRECT)
        self.robot = pb.loadURDF(str(assets.fr3_urdf()), useFixedBase=True,
                                 physicsClientId=self.client)
        links, joints = {}, {}
        for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client)):
            info = pb.getJointInfo(self.robot, j, physicsClientId=self.client)
            joints[info[1].decode()] = j
            links[info[12].decode()] = j
        self.arm = [joints[n] for n in fr3.ARM_JOINTS]
        self.tcp_link = links['fr3_hand_tcp']
        n = sum(pb.getJointInfo(self.robot, j, physicsClientId=self.client)[2] != pb.JOINT_FIXED
                for j in range(pb.getNumJoints(self.robot, physicsClientId=self.client)))
        self.lower = np.concatenate([fr3.JOINT_LOWER, np.zeros(n - 7)])
        self.upper = np.concatenate([fr3.JOINT_UPPER, np.full(n - 7, 0.04)])
        self.rest = np.concatenate([fr3.HOME, np.full(n - 7, 0.04)])

    def tcp_pose(self, q) -> tuple:
        """The TCP position (3,) and quaternion (4,) at arm joints `q`."""
        pb, c = self.pb, self.client
        for j, v in zip(self.arm, q):
            pb.resetJointState(self.robot, j, v, physicsClientId=c)
        s = pb.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True,
                            physicsClientId=c)
        return np.array(s[4]), np.array(s[5])

    def solve(self, pos: np.ndarray, yaw: float) -> np.ndarray | None:
        pb, c = self.pb, self.client
        quat = tcp_quat(yaw)
        for j, v in zip(self.arm, fr3.HOME):
            pb.resetJointState(self.robot, j, v, physicsClientId=c)
        q = None
        for _ in range(4):
            q = np.array(pb.calculateInverseKinematics(
                self.robot, self.tcp_link, pos.tolist(), quat.tolist(), lowerLimits=self.lower.tolist(),
                upperLimits=self.upper.tolist(), jointRanges=(self.upper - self.lower).tolist(),
                restPoses=self.rest.tolist(), maxNumIterations=100, residualThreshold=1e-6,
                physicsClientId=c)[:7])
            for j, v in zip(self.arm, q):
                pb.resetJointState(self.robot, j, v, physicsClientId=c)
        s = pb.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True, physicsClientId=c)
        margin = 0.15
        if (np.linalg.norm(np.array(s[4]) - pos) > 0.01
                or np.any(q < fr3.JOINT_LOWER + margin) or np.any(q > fr3.JOINT_UPPER - margin)):
            return None
        return q


_KIN = None


def start_pose(state: SceneState) -> tuple:
    """(TCP position, yaw) of the hand in a scene (the arm's home pose if the scene does not say)."""
    pos, quat = kinematics().tcp_pose(fr3.HOME if state.arm is None else state.arm)
    return pos, tcp_yaw(quat)


def start_tcp(state: SceneState) -> np.ndarray:
    """Where the hand is in a scene (the arm's home pose if the scene does not say)."""
    return start_pose(state)[0]


def nearest(state: SceneState, names: list) -> list:
    """`names` sorted by distance from the hand: a person takes the block nearest to hand."""
    tcp = start_tcp(state)
    return sorted(names, key=lambda n: float(np.linalg.norm(state.blocks[n].pos[:2] - tcp[:2])))


def kinematics() -> _Kinematics:
    global _KIN
    if _KIN is None:
        _KIN = _Kinematics()
    return _KIN
