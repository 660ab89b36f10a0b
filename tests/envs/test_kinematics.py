"""The shared kinematic model against finite differences, numpy's SVD and geometry."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.envs import presets
from mobman.envs.kinematics import joint_parents, jpinv_norm_from_gram
from mobman.envs.robot import Joint, wrap_angle, wrap_angle_scalar
from tests.envs.strategies import configurations, robots

S = np.array([[0.0, -1.0], [1.0, 0.0]])
PRESET_ROBOTS = [factory() for factory in presets.PRESETS.values()]


def finite_difference_jacobian(kinematics, q, theta, step=1e-6):
    columns = []
    for i in range(len(q)):
        offset = np.zeros(len(q))
        offset[i] = step
        columns.append((kinematics.forward(q + offset, theta) - kinematics.forward(q - offset, theta)) / (2 * step))
    return np.stack(columns, axis=1)


@settings(max_examples=120, deadline=None)
@given(robot=robots(), seed=st.integers(0, 2**31 - 1))
def test_jacobian_matches_finite_differences_on_random_robots(robot, seed):
    rng = np.random.default_rng(seed)
    for q in configurations(robot, rng, 4):
        theta = rng.uniform(-math.pi, math.pi)
        numeric = finite_difference_jacobian(robot.kinematics, q, theta)
        np.testing.assert_allclose(robot.kinematics.jacobian(q, theta), numeric, atol=1e-6)


@settings(max_examples=80, deadline=None)
@given(robot=robots(), seed=st.integers(0, 2**31 - 1))
def test_first_column_of_jacobian_is_s_f(robot, seed):
    rng = np.random.default_rng(seed)
    for q in configurations(robot, rng, 4):
        state = robot.kinematics.evaluate(q, rng.uniform(-3, 3))
        np.testing.assert_allclose(state.J[:, 0], S @ state.f, atol=1e-12)


@settings(max_examples=80, deadline=None)
@given(robot=robots(), seed=st.integers(0, 2**31 - 1))
def test_jpinv_norm_and_manipulability_match_numpy(robot, seed):
    rng = np.random.default_rng(seed)
    for q in configurations(robot, rng, 4):
        state = robot.kinematics.evaluate(q, rng.uniform(-3, 3))
        singular_values = np.linalg.svd(state.J, compute_uv=False)
        assert state.jpinv_norm == pytest.approx(1.0 / singular_values[-1], rel=1e-8)
        assert np.linalg.norm(np.linalg.pinv(state.J), 2) == pytest.approx(state.jpinv_norm, rel=1e-8)
        assert state.manipulability == pytest.approx(np.prod(singular_values), rel=1e-8, abs=1e-12)


def test_jpinv_norm_is_infinite_at_a_singularity_and_exact_near_one():
    # a stretched 3R arm: all columns parallel (exactly so along the x axis)
    robot = presets.paper_3r()
    assert robot.kinematics.jpinv_norm([0.0, 0.0, 0.0]) == math.inf
    assert robot.kinematics.jpinv_norm([0.3, 0.0, 0.0]) > 1e12  # only rounding separates the columns
    near = [0.3, 1e-5, -1e-5]
    J = robot.kinematics.jacobian(near)
    assert robot.kinematics.jpinv_norm(near) == pytest.approx(1.0 / np.linalg.svd(J, compute_uv=False)[-1], rel=1e-6)
    assert jpinv_norm_from_gram(0.0, 0.0, 0.0) == math.inf


def test_jacobian_does_not_depend_on_heading_except_by_rotation():
    robot = presets.dual_arm()
    q = np.array(robot.q_star)
    theta = 1.1
    rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    np.testing.assert_allclose(robot.kinematics.jacobian(q, theta), rotation @ robot.kinematics.jacobian(q, 0.0))
    np.testing.assert_allclose(robot.kinematics.forward(q, theta), rotation @ robot.kinematics.forward(q, 0.0))


def test_paper_3r_forward_kinematics_is_the_sum_of_link_vectors():
    robot = presets.paper_3r()
    q = np.array([0.8, 1.5, 0.5])
    angles = np.cumsum(q) + 0.2
    expected = 0.5 * np.array([np.cos(angles).sum(), np.sin(angles).sum()])
    np.testing.assert_allclose(robot.kinematics.forward(q, 0.2), expected, atol=1e-12)


def test_dual_arm_operational_point_is_the_midpoint_of_the_hands():
    robot = presets.dual_arm()
    q = np.array(robot.q_star)
    _, _, ends = robot.kinematics.frames(q, 0.3)
    midpoint = 0.5 * (np.array(ends[2]) + np.array(ends[4]))
    np.testing.assert_allclose(robot.kinematics.forward(q, 0.3), midpoint, atol=1e-12)


def test_a_joint_without_parent_hangs_from_the_previous_one():
    joints = [Joint("revolute", 0.5), Joint("revolute", 0.4), Joint("revolute", 0.3, parent=0, mount=(0.1, 0.2))]
    joints.append(Joint("prismatic", 0.2, lower=0.0, upper=0.3))
    assert joint_parents(joints) == (-1, 0, 0, 2)


def test_end_effector_adds_the_axle_offset_on_the_platform_left():
    robot = presets.rpr()
    pose = (1.0, -2.0, 0.7)
    q = np.array(robot.q_star)
    left = np.array([-math.sin(0.7), math.cos(0.7)])
    expected = np.array(pose[:2]) + robot.axle_offset * left + robot.kinematics.forward(q, 0.7)
    np.testing.assert_allclose(robot.kinematics.end_effector(pose, q), expected, atol=1e-12)


@given(st.floats(-1e3, 1e3, allow_nan=False))
def test_wrap_angle_lands_in_half_open_interval_and_preserves_direction(angle):
    wrapped = wrap_angle_scalar(angle)
    assert -math.pi < wrapped <= math.pi
    assert math.cos(wrapped) == pytest.approx(math.cos(angle), abs=1e-9)
    assert math.sin(wrapped) == pytest.approx(math.sin(angle), abs=1e-9)
    assert wrap_angle(angle) == pytest.approx(wrapped, abs=1e-9) or abs(abs(wrapped) - math.pi) < 1e-9


def test_q1_wrapping_leaves_kinematics_unchanged():
    robot = presets.paper_3r()
    q = np.array([0.8, 1.5, 0.5])
    for turns in (-3, -1, 1, 5):
        shifted = q + np.array([2 * math.pi * turns, 0.0, 0.0])
        np.testing.assert_allclose(robot.kinematics.forward(shifted), robot.kinematics.forward(q), atol=1e-9)
        np.testing.assert_allclose(robot.wrap(shifted), q, atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(robot=robots(allow_tree=False), seed=st.integers(0, 2**31 - 1))
def test_one_pass_chain_norm_matches_the_full_evaluation(robot, seed):
    rng = np.random.default_rng(seed)
    for q in configurations(robot, rng, 5):
        theta = rng.uniform(-3, 3)
        state = robot.kinematics.evaluate(q, theta)
        fx, fy, norm = robot.kinematics.measure(q, theta)
        assert norm == pytest.approx(state.jpinv_norm, rel=1e-9)
        assert (fx, fy) == pytest.approx((state.fx, state.fy), abs=1e-12)
        assert robot.kinematics.jpinv_norm(q) == pytest.approx(state.jpinv_norm, rel=1e-9)
