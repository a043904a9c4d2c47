"""The wrist camera in the world: rigidly on the hand, its intrinsics those of the renderer."""

from dataclasses import replace

import numpy as np
import pybullet as pb
import pytest

from taksie_common import geometry
from taksie_common.scene_state import BlockState
from taksie_sim_bridge.world import CameraSpec, World, WristCameraSpec

SIZE = 64
# With the gripper closed, the fingertips fill the bottom quarter of the image around its middle
# (finger pixels by PyBullet's segmentation mask: rows 48..63, columns 19..45 at row 52).
FINGERS = (slice(52, SIZE), slice(24, 40))


@pytest.fixture(scope='module')
def scene():
    """A world with a 64 px wrist camera and its scene of seed 1, the arm at home."""
    world = World(camera=CameraSpec(width=16, height=16),
                  wrist_camera=WristCameraSpec(width=SIZE, height=SIZE))
    yield world, world.randomize(1)
    world.close()


def hand_moved(scene, shift, yaw=0.0) -> np.ndarray:
    """The wrist frame with the TCP moved by `shift` (m, base) and turned by `yaw` about its
    approach axis, gripper closed; the scene as at the start."""
    world, start = scene
    world.set_state(replace(start, gripper=0.0))
    pos, quat = world.tcp_pose()
    target = geometry.mul(quat, geometry.from_rotvec(np.array([0.0, 0.0, yaw])))
    q = world.ik(pos + np.asarray(shift), target, world.arm_q())
    world.set_state(replace(start, arm=q.tolist(), gripper=0.0))
    assert np.linalg.norm(world.tcp_pose()[0] - pos - shift) < 0.01  # the hand did move
    return world.render_wrist().astype(int)


def test_the_view_follows_the_hand_and_the_fingers_stay_put_in_it(scene):
    home = hand_moved(scene, [0.0, 0.0, 0.0])
    assert home.shape == (SIZE, SIZE, 3)
    rest = slice(0, 40)  # the scene above the fingers
    for shift, yaw in (([0.08, -0.06, -0.12], 0.0), ([0.0, 0.0, -0.3], 0.0), ([0.05, 0.1, -0.2], 0.6)):
        moved = hand_moved(scene, shift, yaw)
        assert np.abs(moved[rest] - home[rest]).mean() > 20, (shift, yaw)  # the scene moved
        fingers = np.abs(moved[FINGERS] - home[FINGERS])
        if yaw == 0.0:  # translated: the same pixels exactly (a directional light, no shadows)
            assert fingers.max() <= 2, shift
        else:  # turned: the same place in the image, shaded a little differently under the light
            assert fingers.mean() < 5, shift


def test_the_intrinsics_and_the_mount_project_a_block_where_it_is_rendered(scene):
    world, start = scene
    world.set_state(start)
    spec = world.wrist_camera
    pos, quat = world.tcp_pose()
    rot = np.asarray(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
    offset, forward, up = spec.mount()
    eye, z, y = pos + rot @ offset, rot @ forward, -(rot @ up)  # optical frame: x right, y down
    x = np.cross(y, z)
    on_desk = start.blocks['red'].pos[2]  # height of a block's centre resting on the desk
    block = eye + z * (eye[2] - on_desk) / -z[2] + np.array([0.08, 0.12, 0.0])  # off the axis
    block[2] = on_desk
    world.set_state(replace(start, blocks={'red': BlockState(block, np.array([0, 0, 0, 1.0]))}))
    d = block - eye
    u, v, _ = spec.intrinsics @ (np.array([d @ x, d @ y, d @ z]) / (d @ z))
    assert 8 < u < SIZE - 8 and 8 < v < SIZE - 8  # well inside, not at the centre
    r, g, b = world.render_wrist()[int(v), int(u)].astype(int)
    assert r > 120 and r > 2 * g and r > 2 * b  # the red block


def test_a_world_without_a_wrist_camera_refuses_to_render_one():
    w = World(camera=CameraSpec(width=16, height=16), wrist_camera=None)
    try:
        with pytest.raises(RuntimeError, match='no wrist camera'):
            w.render_wrist()
    finally:
        w.close()
