"""The PyBullet world: the FR3 stand-in on a CALVIN-like desk, its scene state and its cameras.

ROS-free and command-free: `World` owns the physics client, resets and reads the scene, renders
the static camera and the wrist camera and moves joints where it is told. Deciding where to move
(targets, limits, safety) is `core.py`'s job.
"""

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from taksie_common import fr3
from taksie_common.scene_state import (BLOCKS, SWITCH_ON, BlockState, SceneState)

from . import assets

FINGER_FORCE = 35.0  # N per finger; the Franka hand's continuous force is 70 N
FINGER_SPEED = 0.1  # m/s per finger width change
BUTTON_PRESSED = 0.008  # m of travel that counts as a press
SETTLE_SECONDS = 0.4
SOLVER_ITERATIONS = 20  # half the cost of PyBullet's 50 per step; stacks of three stay up


def pinhole_intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """3x3 K of the pinhole the renderer uses: square pixels, `fov_deg` vertical, centred."""
    f = (height / 2) / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


@dataclass(frozen=True)
class CameraSpec:
    width: int = 200
    height: int = 200
    fov_deg: float = 52.0  # vertical
    eye: tuple = (-0.15, -0.62, 0.95)  # over the robot's right shoulder
    target: tuple = (0.56, 0.0, -0.08)
    near: float = 0.05
    far: float = 3.0

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 K of the pinhole the renderer uses."""
        return pinhole_intrinsics(self.width, self.height, self.fov_deg)


@dataclass(frozen=True)
class WristCameraSpec:
    """A RealSense D405 on the FR3 hand, rigidly mounted: its pose in fr3_hand_tcp and its pinhole.

    The camera sits beside the hand on its +x side, behind the fingertips (0.009 m past the TCP),
    and looks along the approach axis (+z) turned by `tilt_deg` toward the fingers, so that the
    fingertips show at the bottom of the image and the hand's +x is the image's up.
    """

    width: int = 96
    height: int = 96
    fov_deg: float = 58.0  # vertical: the D405's colour field of view (87 x 58 deg)
    offset: tuple = (0.06, 0.0, -0.07)  # m in fr3_hand_tcp: clear of the hand body (x <= 0.032)
    tilt_deg: float = 18.0  # about the TCP's y axis, from +z toward the fingers
    near: float = 0.01  # m: nothing between the fingers is clipped (their tips are 0.1 m away)
    far: float = 2.0

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 K of the pinhole the renderer uses."""
        return pinhole_intrinsics(self.width, self.height, self.fov_deg)

    def mount(self) -> tuple:
        """Position (3,), viewing direction (3,) and image-up direction (3,) in fr3_hand_tcp."""
        t = math.radians(self.tilt_deg)
        return (np.asarray(self.offset, dtype=float), np.array([-math.sin(t), 0.0, math.cos(t)]),
                np.array([math.cos(t), 0.0, math.sin(t)]))


class World:
    def __init__(self, *, physics_rate: float = 240.0, camera: CameraSpec = CameraSpec(),
                 wrist_camera: WristCameraSpec | None = WristCameraSpec(), gui: bool = False):
        self.dt = 1.0 / physics_rate
        self.camera = camera
        self.wrist_camera = wrist_camera  # None: no wrist camera
        self.client = pb.connect(pb.GUI if gui else pb.DIRECT)
        self._pb = _Bound(self.client)
        p = self._pb
        p.setGravity(0, 0, -9.81)
        p.setTimeStep(self.dt)
        p.setPhysicsEngineParameter(numSolverIterations=SOLVER_ITERATIONS,
                                    deterministicOverlappingPairs=1)
        self.robot = p.loadURDF(str(assets.fr3_urdf()), useFixedBase=True,
                                flags=pb.URDF_USE_SELF_COLLISION
                                | pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT)
        self.desk = p.loadURDF(str(assets.desk_urdf()), useFixedBase=True)
        self.blocks = {name: p.loadURDF(str(assets.block_urdf(name))) for name in BLOCKS}
        self._index_joints()
        # fr3_link7 and fr3_hand are joined through the massless fr3_link8: their meshes overlap.
        for link in [self.hand_link] + self.finger_links:
            p.setCollisionFilterPair(self.robot, self.robot, self.arm_joints[6], link, 0)
        p.setCollisionFilterPair(self.robot, self.desk, -1, -1, 0)  # fr3_link0 sits on its stand
        for body in self.blocks.values():
            p.changeDynamics(body, -1, lateralFriction=0.9, spinningFriction=0.002,
                             rollingFriction=0.0005)
        for link in self.finger_links:
            p.changeDynamics(self.robot, link, lateralFriction=1.5, spinningFriction=0.01)
        self._view = pb.computeViewMatrix(camera.eye, camera.target, (0, 0, 1))
        self._proj = pb.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height,
                                                   camera.near, camera.far)
        if wrist_camera is not None:
            self._wrist_mount = wrist_camera.mount()
            self._wrist_proj = pb.computeProjectionMatrixFOV(
                wrist_camera.fov_deg, wrist_camera.width / wrist_camera.height, wrist_camera.near,
                wrist_camera.far)
        self.led = 0
        self.lightbulb = 0
        self._button_was_pressed = False
        self.time = 0.0
        self._torque_control = False
        # Resetting bodies one at a time keeps PyBullet's contact and solver caches from before,
        # so that an episode would depend on the ones run earlier: set_state starts from here.
        self._snapshot = p.saveState()

    # --- set-up -------------------------------------------------------------------------------

    def _index_joints(self) -> None:
        p = self._pb
        names = {}
        links = {}
        for j in range(p.getNumJoints(self.robot)):
            info = p.getJointInfo(self.robot, j)
            names[info[1].decode()] = j
            links[info[12].decode()] = j
        self.arm_joints = [names[n] for n in fr3.ARM_JOINTS]
        self.finger_joints = [names[n] for n in fr3.FINGER_JOINTS]
        self.finger_links = [links['fr3_leftfinger'], links['fr3_rightfinger']]
        self.tcp_link = links['fr3_hand_tcp']
        self.hand_link = links['fr3_hand']
        self.movable = [j for j in range(p.getNumJoints(self.robot))
                        if p.getJointInfo(self.robot, j)[2] != pb.JOINT_FIXED]
        self.desk_joint = {}
        self.desk_link_surface = {-1: 'table'}
        surface = {'tray': 'slider', 'drawer': 'drawer'}
        for j in range(p.getNumJoints(self.desk)):
            link = p.getJointInfo(self.desk, j)[12].decode()
            self.desk_joint[link] = j
            self.desk_link_surface[j] = surface.get(link, 'cabinet')
        self._apply_desk_forces()
        self._body_name = {self.robot: 'robot', **{b: n for n, b in self.blocks.items()}}

    # --- scene state ----------------------------------------------------------------------------

    def randomize(self, seed: int) -> SceneState:
        """A CALVIN-style random initial scene: drawer, door, lights and blocks from the seed."""
        rng = np.random.default_rng(seed)
        drawer = float(rng.uniform(0.0, 0.03) if rng.random() < 0.5 else rng.uniform(0.16, 0.24))
        slider = float(rng.uniform(0.0, assets.SLIDER_RANGE[1]))
        led, bulb = int(rng.integers(2)), int(rng.integers(2))
        switch = float(rng.uniform(0.055, 0.075) if bulb else rng.uniform(0.005, 0.025))
        blocks = {}
        placed = []
        for name in BLOCKS:
            where = rng.choice(['table', 'slider', 'drawer'], p=[0.7, 0.2, 0.1])
            for _ in range(100):
                if where == 'table':
                    (x0, x1), (y0, y1) = assets.BLOCK_REGION
                    z = assets.BLOCK_SIZE / 2
                    dx = 0.0
                elif where == 'slider':
                    x0, x1 = assets.TRAY_X[0] + 0.035, assets.TRAY_X[1] - 0.035
                    y0, y1 = assets.TRAY_Y[0] + 0.035, assets.TRAY_Y[1] - 0.035
                    z = assets.TRAY_FLOOR_Z + assets.BLOCK_SIZE / 2
                    dx = 0.0
                else:
                    (x0, x1), (y0, y1) = assets.DRAWER_INSIDE
                    z = assets.DRAWER_FLOOR_Z + assets.BLOCK_SIZE / 2
                    dx = -drawer
                xy = np.array([rng.uniform(x0, x1) + dx, rng.uniform(y0, y1)])
                if all(np.linalg.norm(xy - q) > 0.075 for q in placed):
                    break
            placed.append(xy)
            yaw = rng.uniform(-math.pi, math.pi)
            blocks[name] = BlockState(np.array([xy[0], xy[1], z + 0.002]),
                                      np.array([0, 0, math.sin(yaw / 2), math.cos(yaw / 2)]))
        state = SceneState(drawer=drawer, slider=slider, switch=switch, led=led, lightbulb=bulb,
                           blocks=blocks, arm=list(fr3.HOME), gripper=fr3.GRIPPER_MAX_WIDTH)
        self.set_state(state)
        self.settle()
        return self.state()

    def set_state(self, state: SceneState) -> None:
        """Puts the scene (and the arm, where the state gives it) exactly into `state`."""
        p = self._pb
        arm, fingers = self.arm_q(), self.finger_q()
        others = {n: p.getBasePositionAndOrientation(b) for n, b in self.blocks.items()
                  if n not in state.blocks}
        p.restoreState(self._snapshot)  # no contact or solver history from earlier episodes
        if state.arm is None:
            for j, q in zip(self.arm_joints, arm):
                p.resetJointState(self.robot, j, q, 0.0)
        if state.gripper is None:
            for j, q in zip(self.finger_joints, fingers):
                p.resetJointState(self.robot, j, q, 0.0)
        for n, (pos, quat) in others.items():
            p.resetBasePositionAndOrientation(self.blocks[n], pos, quat)
        for link, value in (('drawer', state.drawer), ('door', state.slider),
                            ('switch', state.switch), ('button', 0.0)):
            p.resetJointState(self.desk, self.desk_joint[link], value, 0.0)
        self.led = state.led
        self.lightbulb = state.lightbulb
        self._button_was_pressed = False
        for name, b in state.blocks.items():
            p.resetBasePositionAndOrientation(self.blocks[name], b.pos.tolist(), b.quat.tolist())
            p.resetBaseVelocity(self.blocks[name], [0, 0, 0], [0, 0, 0])
        if state.arm is not None:
            for j, q in zip(self.arm_joints, state.arm):
                p.resetJointState(self.robot, j, q, 0.0)
            self.command_arm(np.asarray(state.arm))
        if state.gripper is not None:
            for j in self.finger_joints:
                p.resetJointState(self.robot, j, state.gripper / 2, 0.0)
            self.command_gripper(state.gripper)
        self._update_lights()
        p.performCollisionDetection()

    def settle(self, seconds: float = SETTLE_SECONDS) -> None:
        for _ in range(int(round(seconds / self.dt))):
            self.step()

    def state(self) -> SceneState:
        p = self._pb
        blocks = {}
        for name, body in self.blocks.items():
            pos, quat = p.getBasePositionAndOrientation(body)
            blocks[name] = BlockState(np.array(pos), np.array(quat), self._contacts(body))
        return SceneState(drawer=self._desk_q('drawer'), slider=self._desk_q('door'),
                          switch=self._desk_q('switch'), led=self.led, lightbulb=self.lightbulb,
                          blocks=blocks, arm=self.arm_q().tolist(), gripper=self.gripper_width(),
                          stamp=self.time)

    def _contacts(self, body: int) -> frozenset:
        touching = set()
        for c in self._pb.getContactPoints(bodyA=body):
            other, link = c[2], c[4]
            if other == self.desk:
                touching.add(self.desk_link_surface.get(link, 'cabinet'))
            elif other in self._body_name:
                touching.add(self._body_name[other])
        return frozenset(touching)

    def _desk_q(self, link: str) -> float:
        return float(self._pb.getJointState(self.desk, self.desk_joint[link])[0])

    # --- physics ---------------------------------------------------------------------------------

    def step(self) -> None:
        self._pb.stepSimulation()
        self.time += self.dt
        pressed = self._desk_q('button') > BUTTON_PRESSED
        led = 1 - self.led if pressed and not self._button_was_pressed else self.led
        self._button_was_pressed = pressed
        if led != self.led or int(self._desk_q('switch') > SWITCH_ON) != self.lightbulb:
            self.led = led
            self._update_lights()

    def _apply_desk_forces(self) -> None:
        """Dry friction on the drawer, door and switch, a spring under the button (motors persist)."""
        p = self._pb
        for link, force in (('drawer', 4.0), ('door', 4.0), ('switch', 2.0)):
            p.setJointMotorControl2(self.desk, self.desk_joint[link], pb.VELOCITY_CONTROL,
                                    targetVelocity=0.0, force=force)  # dry friction
        p.setJointMotorControl2(self.desk, self.desk_joint['button'], pb.POSITION_CONTROL,
                                targetPosition=0.0, force=3.0, positionGain=0.05)  # spring

    def _update_lights(self) -> None:
        self.lightbulb = int(self._desk_q('switch') > SWITCH_ON)
        p = self._pb
        p.changeVisualShape(self.desk, self.desk_joint['led'], rgbaColor=assets.LED_COLOURS[self.led])
        p.changeVisualShape(self.desk, self.desk_joint['bulb'],
                            rgbaColor=assets.BULB_COLOURS[self.lightbulb])

    # --- the arm ---------------------------------------------------------------------------------

    def arm_state(self) -> tuple:
        """Positions, velocities and efforts (7,) of the arm joints."""
        states = self._pb.getJointStates(self.robot, self.arm_joints)
        return (np.array([s[0] for s in states]), np.array([s[1] for s in states]),
                np.array([s[3] for s in states]))

    def arm_q(self) -> np.ndarray:
        return self.arm_state()[0]

    def finger_q(self) -> np.ndarray:
        return np.array([s[0] for s in self._pb.getJointStates(self.robot, self.finger_joints)])

    def finger_dq(self) -> np.ndarray:
        return np.array([s[1] for s in self._pb.getJointStates(self.robot, self.finger_joints)])

    def gripper_width(self) -> float:
        return float(self.finger_q().sum())

    def tcp_pose(self) -> tuple:
        """Position (3,) and quaternion (4,) x, y, z, w of fr3_hand_tcp in the base frame."""
        s = self._pb.getLinkState(self.robot, self.tcp_link, computeForwardKinematics=True)
        return np.array(s[4]), np.array(s[5])

    def tcp_velocity(self) -> tuple:
        s = self._pb.getLinkState(self.robot, self.tcp_link, computeLinkVelocity=True,
                                  computeForwardKinematics=True)
        return np.array(s[6]), np.array(s[7])

    def ik(self, pos: np.ndarray, quat: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Joint positions (7,) that put the TCP at (pos, quat), near `rest`, within FR3 ranges."""
        n = len(self.movable)
        lower = np.concatenate([fr3.JOINT_LOWER, np.zeros(n - 7)])
        upper = np.concatenate([fr3.JOINT_UPPER, np.full(n - 7, 0.04)])
        rest_all = np.concatenate([rest, self.finger_q()])
        q = self._pb.calculateInverseKinematics(
            self.robot, self.tcp_link, pos.tolist(), quat.tolist(),
            lowerLimits=lower.tolist(), upperLimits=upper.tolist(),
            jointRanges=(upper - lower).tolist(), restPoses=rest_all.tolist(),
            maxNumIterations=50, residualThreshold=1e-5)
        return np.array(q[:7])

    def arm_dynamics(self, q_arm: np.ndarray, dq_arm: np.ndarray) -> tuple:
        """At the arm state (q_arm, dq_arm) just read: the TCP Jacobian (6, 7; linear rows first),
        the arm's mass matrix (7, 7) and its gravity + Coriolis torques (7,), the fingers' load
        included."""
        p = self._pb
        fingers = p.getJointStates(self.robot, self.finger_joints)
        q = list(q_arm) + [s[0] for s in fingers]
        dq = list(dq_arm) + [s[1] for s in fingers]
        zero = [0.0] * len(q)
        lin, ang = p.calculateJacobian(self.robot, self.tcp_link, [0.0, 0.0, 0.0], q, zero, zero)
        jacobian = np.vstack([np.asarray(lin), np.asarray(ang)])[:, :7]
        mass = np.asarray(p.calculateMassMatrix(self.robot, q))[:7, :7]
        bias = np.asarray(p.calculateInverseDynamics(self.robot, q, dq, zero))[:7]
        return jacobian, mass, bias

    def command_arm_torque(self, tau: np.ndarray) -> None:
        """Joint torques (7,) for the next physics step, the position motors released."""
        if not self._torque_control:
            self._pb.setJointMotorControlArray(self.robot, self.arm_joints, pb.VELOCITY_CONTROL,
                                               forces=[0.0] * 7)
            self._torque_control = True
        self._pb.setJointMotorControlArray(self.robot, self.arm_joints, pb.TORQUE_CONTROL,
                                           forces=np.asarray(tau, dtype=float).tolist())

    def command_arm(self, q: np.ndarray, dq: np.ndarray | None = None) -> None:
        """Joint position targets (7,), with the velocity (7,) they move at, if they move."""
        dq = np.zeros(7) if dq is None else dq
        self._torque_control = False
        self._pb.setJointMotorControlArray(self.robot, self.arm_joints, pb.POSITION_CONTROL,
                                           targetPositions=q.tolist(), targetVelocities=dq.tolist(),
                                           forces=fr3.JOINT_TORQUE.tolist(), positionGains=[0.3] * 7,
                                           velocityGains=[1.0] * 7)

    def command_gripper(self, width: float) -> None:
        for j in self.finger_joints:
            self._pb.setJointMotorControl2(self.robot, j, pb.POSITION_CONTROL,
                                           targetPosition=width / 2, force=FINGER_FORCE,
                                           maxVelocity=FINGER_SPEED / 2)

    def self_collisions(self) -> list:
        """(link, link) name pairs of the arm touching itself, fingers against each other aside."""
        p = self._pb
        pairs = set()
        fingers = set(self.finger_links)
        for c in p.getContactPoints(bodyA=self.robot, bodyB=self.robot):
            a, b = sorted((c[3], c[4]))
            if {a, b} <= fingers or c[8] > -1e-3:
                continue
            pairs.add((self._link_name(a), self._link_name(b)))
        return sorted(pairs)

    def external_force(self) -> float:
        """Magnitude (N) of the net contact force the scene exerts on the arm and hand.

        A grasp squeezes with opposite finger forces that cancel; pressing into the desk does not.
        """
        total = np.zeros(3)
        for c in self._pb.getContactPoints(bodyA=self.robot):
            if c[2] != self.robot:
                total += c[9] * np.asarray(c[7])  # normal force along the normal on B, onto A
        return float(np.linalg.norm(total))

    def _link_name(self, link: int) -> str:
        return self._pb.getJointInfo(self.robot, link)[12].decode() if link >= 0 else 'fr3_link0'

    # --- cameras ---------------------------------------------------------------------------------

    def render(self) -> np.ndarray:
        """The static camera's RGB frame, (H, W, 3) uint8."""
        return self._render(self.camera.width, self.camera.height, self._view, self._proj)

    def render_wrist(self) -> np.ndarray:
        """The wrist camera's RGB frame, (H, W, 3) uint8, from where the hand is now."""
        c = self.wrist_camera
        if c is None:
            raise RuntimeError('this world has no wrist camera (wrist_camera=None)')
        pos, quat = self.tcp_pose()
        rot = np.asarray(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
        offset, forward, up = self._wrist_mount
        eye = pos + rot @ offset
        view = pb.computeViewMatrix(eye.tolist(), (eye + rot @ forward).tolist(),
                                    (rot @ up).tolist())
        return self._render(c.width, c.height, view, self._wrist_proj)

    def _render(self, width: int, height: int, view, proj) -> np.ndarray:
        _, _, rgba, _, _ = self._pb.getCameraImage(
            width, height, view, proj, renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None


class _Bound:
    """pybullet with the physicsClientId filled in, so that several worlds can live in a process."""

    def __init__(self, client: int):
        self._client = client

    def __getattr__(self, name):
        fn = getattr(pb, name)

        def call(*args, **kwargs):
            return fn(*args, physicsClientId=self._client, **kwargs)
        return call
