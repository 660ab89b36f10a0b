"""The exact simulator integrates System 1 in closed form."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.envs import presets
from mobman.envs.kinematic_simulator import KinematicSimulator, integrate_unicycle


def rk4_unicycle(pose, u_v, u_omega, dt, steps=2000):
    x, y, theta = pose
    h = dt / steps

    def rate(state):
        return np.array([u_v * math.cos(state[2]), u_v * math.sin(state[2]), u_omega])

    state = np.array([x, y, theta], dtype=float)
    for _ in range(steps):
        k1 = rate(state)
        k2 = rate(state + 0.5 * h * k1)
        k3 = rate(state + 0.5 * h * k2)
        k4 = rate(state + h * k3)
        state = state + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return state


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-1, 1), st.floats(-1, 1), st.floats(-3, 3), st.floats(-1, 1),
    st.one_of(st.floats(-2, 2), st.just(0.0), st.floats(-1e-8, 1e-8)),
)  # fmt: skip
def test_unicycle_closed_form_matches_rk4(x, y, theta, u_v, u_omega):
    exact = integrate_unicycle(x, y, theta, u_v, u_omega, 0.5)
    np.testing.assert_allclose(exact, rk4_unicycle((x, y, theta), u_v, u_omega, 0.5), atol=1e-9)


def test_joints_integrate_linearly_and_stop_outside_their_limits():
    robot = presets.paper_3r()
    simulator = KinematicSimulator(robot, stop_margin=0.1)
    simulator.reset((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    simulator.step([0.0, 0.0, 1.0, 2.0, -0.5], 0.1)
    np.testing.assert_allclose(simulator.q, (0.1, 0.2, -0.05))
    for _ in range(100):
        simulator.step([0.0, 0.0, 2.0, 2.0, 0.0], 0.1)
    assert simulator.q[1] == pytest.approx(2 * math.pi / 3 + 0.1)
    assert -math.pi < simulator.q[0] <= math.pi


def test_prismatic_joint_stops_and_platform_heading_wraps():
    robot = presets.rpr()
    simulator = KinematicSimulator(robot, stop_margin=0.05)
    simulator.reset((0.0, 0.0, 3.0), robot.q_star)
    for _ in range(50):
        simulator.step([0.0, 1.0, 0.0, -0.5, 0.0], 0.1)
    assert simulator.q[1] == pytest.approx(-0.05)
    assert -math.pi < simulator.base_pose[2] <= math.pi
    assert simulator.base_pose[2] == pytest.approx(math.remainder(3.0 + 5.0, 2 * math.pi))


def test_bad_stop_margin_is_refused():
    with pytest.raises(ValueError, match="stop_margin"):
        KinematicSimulator(presets.paper_3r(), stop_margin=-1.0)
