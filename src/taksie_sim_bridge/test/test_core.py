"""The FR3 stand-in's controller and safety, without ROS (real PyBullet physics)."""

import math

import numpy as np
import pybullet
import pytest

from taksie_common import fr3, geometry
from taksie_sim_bridge.core import Bridge, BridgeConfig, CommandRejected, Mode
from taksie_sim_bridge.world import CameraSpec, WristCameraSpec


@pytest.fixture(scope='module')
def shared():
    b = Bridge(BridgeConfig(camera=CameraSpec(width=32, height=32)), seed=1)
    yield b
    b.close()


@pytest.fixture
def bridge(shared):
    shared.reset(seed=1)
    return shared


def run(b: Bridge, seconds: float, each_tick=None) -> None:
    for _ in range(int(round(seconds / b.dt))):
        b.step()
        if each_tick:
            each_tick(b)


def test_pose_target_moves_the_tcp_there(bridge):
    pos, quat = bridge.tcp_pose()
    target = pos + np.array([0.06, -0.04, -0.08])
    bridge.command_pose(target, quat, 'base')
    run(bridge, 1.5)
    now, now_quat = bridge.tcp_pose()
    assert np.linalg.norm(now - target) < 0.003
    assert np.linalg.norm(geometry.rotation_between(now_quat, quat)) < 0.02
    assert bridge.mode is Mode.IDLE  # arrived and at rest


def test_pose_target_is_approached_no_faster_than_the_speed_cap(bridge):
    pos, quat = bridge.tcp_pose()
    bridge.command_pose(pos + np.array([0.0, 0.2, 0.0]), quat, 'base')
    speeds = []
    run(bridge, 1.0, lambda b: speeds.append(np.linalg.norm(b.world.tcp_velocity()[0])))
    assert max(speeds) <= bridge.config.max_linear_speed * 1.15
    assert max(speeds) > bridge.config.max_linear_speed * 0.5  # it did move


def test_motion_beyond_the_joint_limits_is_clamped_without_a_reflex(bridge):
    # Spinning the hand about the vertical drives fr3_joint7 into its upper limit (3.0159 rad).
    qs = []
    for _ in range(75):  # 5 s of -0.8 rad/s about z
        bridge.command_twist([0.0, 0.0, 0.0], [0.0, 0.0, -0.8], 'base', bridge.time)
        run(bridge, 1 / 15, lambda b: qs.append(b.world.arm_q()))
    qs = np.array(qs)
    assert np.all(qs >= fr3.JOINT_LOWER - 1e-3) and np.all(qs <= fr3.JOINT_UPPER + 1e-3)
    assert qs[:, 6].max() > fr3.JOINT_UPPER[6] - 0.02  # it reached the limit and stayed there
    assert bridge.mode is not Mode.REFLEX
    run(bridge, 0.5)
    assert np.abs(bridge.world.arm_state()[1]).max() < 0.01  # and came to rest


def test_pose_target_beyond_the_joint_limits_is_clamped(bridge):
    pos, quat = bridge.tcp_pose()
    turned = geometry.mul(geometry.from_rotvec(np.array([0.0, 0.0, -3.0])), quat)
    bridge.command_pose(pos, turned, 'base')
    qs = []
    run(bridge, 5.0, lambda b: qs.append(b.world.arm_q()))
    qs = np.array(qs)
    assert np.all(qs >= fr3.JOINT_LOWER - 1e-3) and np.all(qs <= fr3.JOINT_UPPER + 1e-3)
    assert bridge.mode is not Mode.REFLEX


def test_pose_target_is_clipped_to_a_tenth_of_a_metre_ahead(bridge):
    pos, quat = bridge.tcp_pose()
    bridge.command_pose(pos + np.array([0.0, 0.25, 0.0]), quat, 'base')  # inside the jump limit
    run(bridge, 3.0)
    assert np.linalg.norm(bridge.tcp_pose()[0] - (pos + [0.0, 0.25, 0.0])) < 0.005  # still arrives


def test_twist_moves_and_a_stale_stream_halts(bridge):
    start = bridge.tcp_pose()[0]
    for _ in range(15):  # 1 s of a 15 Hz stream at 0.1 m/s along +y, stamped with sim time
        bridge.command_twist([0.0, 0.1, 0.0], [0.0, 0.0, 0.0], 'base', bridge.time)
        run(bridge, 1 / 15)
    moved = bridge.tcp_pose()[0] - start
    assert 0.08 < moved[1] < 0.12
    stop_pos = bridge.tcp_pose()[0]
    run(bridge, 1.0)  # the stream stopped
    assert np.linalg.norm(bridge.tcp_pose()[0] - stop_pos) < 0.015  # at most the timeout's travel
    assert np.linalg.norm(bridge.world.tcp_velocity()[0]) < 1e-3
    assert bridge.mode is Mode.IDLE


def test_twist_stamped_older_than_the_timeout_does_not_move(bridge):
    run(bridge, 0.5)
    start = bridge.tcp_pose()[0]
    for _ in range(10):
        bridge.command_twist([0.1, 0.0, 0.0], [0.0, 0.0, 0.0], 'base', bridge.time - 0.3)
        run(bridge, 1 / 15)
    assert np.linalg.norm(bridge.tcp_pose()[0] - start) < 1e-3


def test_twist_is_scaled_to_the_speed_cap(bridge):
    speeds = []
    for _ in range(15):
        bridge.command_twist([0.0, 0.0, -1.5], [0.0, 0.0, 0.0], 'base', bridge.time)
        run(bridge, 1 / 15, lambda b: speeds.append(np.linalg.norm(b.world.tcp_velocity()[0])))
    assert bridge.config.max_linear_speed * 0.8 < max(speeds) <= bridge.config.max_linear_speed * 1.15


def test_a_target_jump_is_a_reflex_that_blocks_commands_until_recovery(bridge):
    pos, quat = bridge.tcp_pose()
    bridge.command_pose(pos + np.array([0.0, 0.0, -0.4]), quat, 'base')
    assert bridge.mode is Mode.REFLEX
    assert bridge.errors == ['cartesian_motion_generator_velocity_discontinuity']
    with pytest.raises(CommandRejected, match='reflex'):
        bridge.command_pose(pos + np.array([0.05, 0.0, 0.0]), quat, 'base')
    with pytest.raises(CommandRejected, match='reflex'):
        bridge.command_twist([0.05, 0, 0], [0, 0, 0], 'base', None)
    run(bridge, 0.5)
    assert np.linalg.norm(bridge.tcp_pose()[0] - pos) < 0.002  # it did not move
    assert bridge.recover().startswith('recovered')
    assert bridge.mode is Mode.IDLE and bridge.errors == []
    bridge.command_pose(pos + np.array([0.05, 0.0, 0.0]), quat, 'base')
    run(bridge, 1.0)
    assert np.linalg.norm(bridge.tcp_pose()[0] - (pos + [0.05, 0, 0])) < 0.003


def test_self_collision_is_a_reflex(bridge):
    state = bridge.scene_state()
    state.arm = [0.01, -1.13, -1.18, -1.38, -2.0, 0.6, -0.4]  # the hand inside fr3_link5
    bridge.reset(state=state)
    run(bridge, 0.05)
    assert bridge.mode is Mode.REFLEX
    assert bridge.errors == ['self_collision_avoidance_violation']
    pos, quat = bridge.tcp_pose()
    with pytest.raises(CommandRejected, match='self_collision'):
        bridge.command_pose(pos + [0.0, 0.0, 0.02], quat, 'base')
    bridge.command_gripper(0.04)  # the hand is a device of its own, as on the real arm


def _press_into_desk(b: Bridge, seconds: float = 4.0) -> list:
    """Moves over the desk, lowers the target 2 mm per 15 Hz step to 5 cm inside it and holds
    there; returns the filtered contact force of every physics tick."""
    pos, quat = b.tcp_pose()
    target = np.array([0.5, 0.0, 0.04])
    while np.linalg.norm(target - b.tcp_pose()[0]) > 0.005:
        here = b.tcp_pose()[0]
        b.command_pose(here + _towards(target - here, 0.08), quat, 'base')
        run(b, 1 / 15)
    forces = []
    for _ in range(int(seconds * 15)):
        if b.mode is Mode.REFLEX:
            break
        target[2] = max(target[2] - 0.002, -0.05)
        b.command_pose(target, quat, 'base')
        run(b, 1 / 15, lambda b: forces.append(b.contact_force))
    return forces


def test_impedance_presses_into_the_desk_with_its_stiffness_not_a_reflex(bridge):
    forces = _press_into_desk(bridge)
    assert bridge.mode is not Mode.REFLEX
    assert bridge.tcp_pose()[0][2] > -0.005  # the fingertips stopped at the surface
    # The commanded pose runs at most WINDUP (5 cm) ahead of the TCP: K * 0.05 = 30 N.
    assert np.mean(forces[-15:]) == pytest.approx(bridge.config.gains.stiffness * 0.05, rel=0.25)


@pytest.mark.parametrize('config', [
    dict(max_contact_force=20.0),  # the impedance's 30 N beyond a lowered threshold
    dict(pose_control='position'),  # a stiff joint loop presses far harder
])
def test_contact_force_beyond_the_threshold_is_a_reflex(config):
    b = Bridge(BridgeConfig(camera=CameraSpec(width=32, height=32), **config), seed=1)
    _press_into_desk(b)
    assert b.errors == ['cartesian_reflex']
    assert b.tcp_pose()[0][2] > -0.01
    b.close()


def test_impedance_yields_to_a_push_by_its_stiffness(bridge):
    pos, quat = bridge.tcp_pose()
    bridge.command_pose(pos, quat, 'base')
    push = 10.0  # N along +y at the TCP
    w = bridge.world

    def pushed(b):
        w._pb.applyExternalForce(w.robot, w.tcp_link, [0.0, push, 0.0], b.tcp_pose()[0].tolist(),
                                 pybullet.WORLD_FRAME)
    run(bridge, 2.0, pushed)
    moved = bridge.tcp_pose()[0] - pos
    assert moved[1] == pytest.approx(push / bridge.config.gains.stiffness, rel=0.2)
    run(bridge, 2.0)  # let go: back to the target
    assert np.linalg.norm(bridge.tcp_pose()[0] - pos) < 0.001


def test_a_twist_after_pose_targets_takes_over_where_the_arm_is(bridge):
    pos, quat = bridge.tcp_pose()
    bridge.command_pose(pos + np.array([0.05, 0.0, 0.0]), quat, 'base')
    run(bridge, 0.15)  # moving under impedance
    assert bridge.impedance_active
    start = bridge.tcp_pose()[0]
    bridge.command_twist([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 'base', bridge.time)
    assert not bridge.impedance_active
    run(bridge, 1.0)
    assert np.linalg.norm(bridge.tcp_pose()[0] - start) < 0.03  # stopped, no jump back to pos
    assert bridge.mode is Mode.IDLE


def _towards(d: np.ndarray, step: float) -> np.ndarray:
    n = np.linalg.norm(d)
    return d if n <= step else d * (step / n)


@pytest.mark.parametrize('call, match', [
    (lambda b, p, q: b.command_pose([math.nan, 0, 0], q, 'base'), 'finite'),
    (lambda b, p, q: b.command_pose(p, q, 'world'), 'frame_id'),
    (lambda b, p, q: b.command_pose(p, q, ''), 'frame_id'),
    (lambda b, p, q: b.command_pose(p, [0, 0, 0, 0], 'base'), 'unit quaternion'),
    (lambda b, p, q: b.command_pose([5.0, 0, 0], q, 'base'), 'beyond any reach'),
    (lambda b, p, q: b.command_twist([0, 0, math.inf], [0, 0, 0], 'base', None), 'finite'),
    (lambda b, p, q: b.command_twist([4.0, 0, 0], [0, 0, 0], 'base', None), 'hard limits'),
    (lambda b, p, q: b.command_twist([0, 0, 0], [0, 0, 9.0], 'base', None), 'hard limits'),
    (lambda b, p, q: b.command_twist([0.1, 0, 0], [0, 0, 0], 'fr3_hand', None), 'frame_id'),
    (lambda b, p, q: b.command_gripper(math.nan), 'gripper width'),
    (lambda b, p, q: b.command_gripper(0.5), 'gripper width'),
    (lambda b, p, q: b.command_gripper(-0.01), 'gripper width'),
])
def test_malformed_commands_are_rejected_and_change_nothing(bridge, call, match):
    pos, quat = bridge.tcp_pose()
    width = bridge.world.gripper_width()
    with pytest.raises(CommandRejected, match=match):
        call(bridge, pos, quat)
    run(bridge, 0.3)
    assert bridge.mode is Mode.IDLE
    assert np.linalg.norm(bridge.tcp_pose()[0] - pos) < 1e-3
    assert abs(bridge.world.gripper_width() - width) < 1e-3


def test_gripper_width_command_and_stop(bridge):
    bridge.command_gripper(0.02)
    run(bridge, 0.2)
    midway = bridge.world.gripper_width()
    bridge.stop_gripper()
    run(bridge, 0.5)
    assert 0.02 < midway < 0.08
    assert abs(bridge.world.gripper_width() - midway) < 0.003  # stopped where it was
    bridge.command_gripper(0.02)
    run(bridge, 1.0)
    assert abs(bridge.world.gripper_width() - 0.02) < 0.002


def test_reset_is_deterministic_per_seed(bridge):
    a = bridge.reset(seed=7).to_dict()
    bridge.reset(seed=8)
    b = bridge.reset(seed=7).to_dict()
    for name in a['blocks']:
        assert np.allclose(a['blocks'][name]['pos'], b['blocks'][name]['pos'], atol=1e-6)
    assert (a['drawer'], a['slider'], a['led'], a['lightbulb']) == \
        (b['drawer'], b['slider'], b['led'], b['lightbulb'])


def test_reset_starts_the_control_steps_afresh(bridge, monkeypatch):
    assert bridge._divider > 1
    calls = []
    generate = bridge._generate
    monkeypatch.setattr(bridge, '_generate', lambda dt: (calls.append(dt), generate(dt)))
    bridge.step()  # one tick into an episode: the control step was at tick 0
    bridge.reset(seed=1)
    calls.clear()
    bridge.step()
    assert len(calls) == 1, 'the first tick after a reset is a control step'
    run(bridge, (bridge._divider - 1) * bridge.dt)
    assert len(calls) == 1


def test_seeds_give_different_scenes(bridge):
    states = [bridge.reset(seed=s) for s in range(6)]
    reds = np.array([s.blocks['red'].pos for s in states])
    assert np.ptp(reds[:, 1]) > 0.05
    assert len({round(s.slider, 3) for s in states}) == 6


@pytest.mark.parametrize('bad', [
    dict(physics_rate=0.0), dict(max_linear_speed=5.0), dict(max_linear_speed=math.nan),
    dict(control_rate=100.0), dict(pose_clip=0.5, max_target_jump=0.3),
    dict(camera=CameraSpec(width=4, height=4)), dict(pose_control='torque'),
    dict(contact_filter=-0.1), dict(wrist_camera=WristCameraSpec(width=8)),
    dict(wrist_camera=WristCameraSpec(fov_deg=math.nan)), dict(wrist_camera_enabled='yes'),
])
def test_bad_configuration_is_refused_with_the_parameter_named(bad):
    with pytest.raises(ValueError, match=next(iter(bad)) if 'camera' not in bad else 'camera'):
        BridgeConfig(**bad)
