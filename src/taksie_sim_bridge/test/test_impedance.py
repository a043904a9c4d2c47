"""The Cartesian impedance law on its own: random but valid kinematics, no physics."""

import numpy as np
import pytest

from taksie_common import fr3
from taksie_sim_bridge.impedance import ImpedanceGains, sqrt_spd, torque


@pytest.fixture
def arm():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(7, 7))
    return dict(jacobian=rng.normal(size=(6, 7)) * 0.3, mass=a @ a.T + 7 * np.eye(7),
                q=fr3.HOME.copy(), dq=np.zeros(7))


def test_the_square_root_squares_back():
    a = np.random.default_rng(1).normal(size=(6, 6))
    spd = a @ a.T
    r = sqrt_spd(spd)
    np.testing.assert_allclose(r @ r, spd, atol=1e-9)
    np.testing.assert_allclose(r, r.T)


def test_at_rest_on_target_the_torque_is_the_bias(arm):
    bias = np.linspace(-5, 5, 7)
    tau = torque(ImpedanceGains(), bias=bias, error=np.zeros(6), twist_desired=np.zeros(6),
                 posture=arm['q'], **arm)
    np.testing.assert_allclose(tau, bias, atol=1e-9)


def test_a_position_error_pulls_with_the_stiffness(arm):
    gains = ImpedanceGains(stiffness=500.0)
    error = np.array([0.01, 0.0, -0.02, 0.0, 0.0, 0.0])
    tau = torque(gains, bias=np.zeros(7), error=error, twist_desired=np.zeros(6),
                 posture=arm['q'], **arm)
    np.testing.assert_allclose(tau, arm['jacobian'].T @ (500.0 * error), atol=1e-9)


def test_the_posture_spring_never_accelerates_the_tcp(arm):
    q_away = arm['q'] + 0.3
    tau = torque(ImpedanceGains(), bias=np.zeros(7), error=np.zeros(6), twist_desired=np.zeros(6),
                 posture=q_away, **arm)
    def tcp_acceleration(t):
        return np.linalg.norm(arm['jacobian'] @ np.linalg.solve(arm['mass'], t))
    unprojected = ImpedanceGains().nullspace_stiffness * (q_away - arm['q'])
    assert np.linalg.norm(tau) > 0.1
    assert tcp_acceleration(tau) < 1e-3 * tcp_acceleration(unprojected)  # Lambda is regularised


def test_damping_opposes_tracking_error_velocity(arm):
    dq = np.linalg.pinv(arm['jacobian']) @ np.array([0.1, 0, 0, 0, 0, 0])
    common = dict(bias=np.zeros(7), error=np.zeros(6), posture=arm['q'], jacobian=arm['jacobian'],
                  mass=arm['mass'], q=arm['q'])
    tau = torque(ImpedanceGains(nullspace_stiffness=1e-9), dq=dq, twist_desired=np.zeros(6), **common)
    power = tau @ dq
    assert power < 0  # it brakes
    following = torque(ImpedanceGains(nullspace_stiffness=1e-9), dq=dq,
                       twist_desired=arm['jacobian'] @ dq, **common)
    np.testing.assert_allclose(following, 0.0, atol=1e-6)  # moving as commanded: nothing to brake


def test_a_joint_near_its_end_is_pushed_back_and_torques_are_clamped(arm):
    q = arm['q'].copy()
    q[3] = fr3.JOINT_UPPER[3] - 0.01  # inside the limit margin
    tau = torque(ImpedanceGains(), bias=np.zeros(7), error=np.zeros(6), twist_desired=np.zeros(6),
                 posture=q, **{**arm, 'q': q})
    assert tau[3] < 0
    huge = torque(ImpedanceGains(stiffness=5000.0), bias=np.zeros(7), error=np.full(6, 10.0),
                  twist_desired=np.zeros(6), posture=arm['q'], **arm)
    assert np.all(np.abs(huge) <= fr3.JOINT_TORQUE + 1e-9)


@pytest.mark.parametrize('bad', [dict(stiffness=0.0), dict(rot_stiffness=float('nan')),
                                 dict(nullspace_stiffness=1e4)])
def test_bad_gains_are_refused_with_the_gain_named(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        ImpedanceGains(**bad)
