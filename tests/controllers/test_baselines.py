"""The resolved-rate baselines implement their right inverses of J."""

import math

import numpy as np
import pytest

from mobman.controllers.laws import geometry, task_residual
from tests.controllers.rollouts import make_env, make_policy, run


def sample_geometry(policy, seed):
    rng = np.random.default_rng(seed)
    q = policy.feasible_set.sample(rng, 0.2)
    pose = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi))
    return q, geometry(policy.kinematics, pose, q)


@pytest.mark.parametrize("name", ["pinv", "wln"])
def test_exact_inverses_realise_the_residual(name):
    policy = make_policy(name, make_env())
    for seed in range(50):
        q, geo = sample_geometry(policy, seed)
        w = (0.3, -0.2)
        u_q = policy.joint_rates(geo, q, w)
        np.testing.assert_allclose(geo.state.J @ np.array(u_q), w, atol=1e-9)


def test_pseudo_inverse_is_the_minimum_norm_solution():
    policy = make_policy("pinv", make_env())
    q, geo = sample_geometry(policy, 3)
    u_q = np.array(policy.joint_rates(geo, q, (0.3, -0.2)))
    np.testing.assert_allclose(u_q, np.linalg.pinv(geo.state.J) @ np.array((0.3, -0.2)), atol=1e-9)


def test_damped_least_squares_matches_its_formula_and_adapts():
    env = make_env()
    fixed = make_policy("dls", env, adaptive=False, damping=0.2)
    q, geo = sample_geometry(fixed, 5)
    J = geo.state.J
    expected = J.T @ np.linalg.solve(J @ J.T + 0.04 * np.eye(2), np.array((0.1, 0.4)))
    np.testing.assert_allclose(fixed.joint_rates(geo, q, (0.1, 0.4)), expected, atol=1e-9)
    adaptive = make_policy("dls", env, damping=0.2, manipulability_threshold=0.1)
    assert adaptive.damping_squared(0.2) == 0.0
    assert adaptive.damping_squared(0.05) == pytest.approx(0.04 * 0.25)
    assert adaptive.damping_squared(0.0) == pytest.approx(0.04)


def test_weighted_least_norm_slows_joints_moving_toward_a_limit():
    env = make_env()
    wln = make_policy("wln", env)
    pinv = make_policy("pinv", env)
    q = np.array([0.3, 1.9, 0.2])  # q2 near its upper limit 2pi/3
    geo = geometry(wln.kinematics, (0, 0, 0), q)
    for w in [(0.3, 0.1), (-0.3, 0.2), (0.1, -0.3)]:
        plain = np.array(pinv.joint_rates(geo, q, w))
        weighted = np.array(wln.joint_rates(geo, q, w))
        if plain[1] > 0:  # toward the limit
            assert weighted[1] < plain[1]


def test_every_baseline_shares_the_platform_inputs_of_the_hybrid_controller():
    env = make_env()
    hybrid = make_policy("hybrid", env)
    observation, _ = env.reset(options={"base_pose": (0, 0, 0.2), "q": (0.8, 1.5, 0.5), "goal": (3.0, 1.0)})
    reference, _ = hybrid.predict(observation)
    for name in ("pinv", "dls", "wln"):
        action, _ = make_policy(name, env).predict(observation)
        np.testing.assert_allclose(action[:2], reference[:2], atol=1e-6)


def test_pseudo_inverse_without_switching_runs_into_singularities():
    """What the switching buys: the plain law drives ||J^dagger|| far past rho from the same starts."""
    env = make_env(init_margin=0.1)
    worst = max(max(run(make_policy("pinv", env), env, seed=seed).jpinv) for seed in range(20))
    assert worst > 10.0


def test_residual_is_what_the_arm_must_produce():
    policy = make_policy("pinv", make_env())
    _, geo = sample_geometry(policy, 9)
    u_e, u_v, u_omega = (0.2, 0.1), 0.3, -0.4
    w = np.array(task_residual(geo, u_e, u_v, u_omega))
    c, s = geo.heading
    rebuilt = u_v * np.array((c, s)) + u_omega * np.array((-geo.p_em[1], geo.p_em[0])) + w
    np.testing.assert_allclose(rebuilt, u_e, atol=1e-12)
