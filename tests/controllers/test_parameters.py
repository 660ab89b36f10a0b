"""The parameter object refuses every ordering the paper requires, naming the inequality."""

import math
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import mobman.controllers as controllers
from mobman.controllers.laws import body_offset
from mobman.controllers.parameters import (
    MIN_COS_BETA_STAR,
    HybridParameters,
    cos_beta_at_q_star,
    derive_parameters,
    estimate_rates,
    transition_gain,
)
from mobman.envs import presets

ROBOT = presets.paper_3r()
DT = 0.05


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (dict(rho=4.0, rho_prime=4.0), "rho' < rho"),
        (dict(eps_e=0.3, eps_e_prime=0.2), "eps\\^e < eps\\^e'"),
        (dict(eps_m_prime=0.4, delta_p=0.3), "eps\\^m' < delta\\^p"),
        (dict(delta_p=1.2, eps_m_prime=0.1), "delta\\^p < 1"),
        (dict(rho=-1.0), "rho must be > 0"),
        (dict(ee_gain=math.nan), "ee_gain must be a finite number"),
        (dict(variant="literal"), "variant"),
        (dict(platform_law="fly"), "platform_law"),
    ],
)
def test_orderings_are_checked_at_construction(fields, message):
    with pytest.raises(ValueError, match=message):
        HybridParameters(**fields)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        (dict(delta_tau_t=0.07), "whole number"),
        (dict(rho=5.0, rho_prime=4.99), "rho - rho'"),
        (dict(eps_e_prime=0.1001, eps_e=0.1), "eps\\^e' - eps\\^e"),
        (dict(rho_prime=2.0, rho=5.0), "rho'"),
        (dict(eps_e_prime=0.58), "d\\(q\\*, F\\^c\\)"),
        (dict(delta_p=0.9, eps_m_prime=0.1), "platform-mode region"),
        (dict(bearing_rate=3.0), "bearing_rate"),
        (dict(variant="paper", delta_p=0.9, eps_m_prime=0.1), "platform-mode region"),
    ],
)
def test_conditions_involving_the_robot_and_rates_are_checked(fields, message):
    params = replace(derive_parameters(ROBOT, DT), **fields)
    with pytest.raises(ValueError, match=message):
        params.validate_for(ROBOT, DT)


@pytest.mark.parametrize("factory", list(presets.PRESETS.values()))
@pytest.mark.parametrize("variant", ["designed", "paper"])
def test_derived_parameters_are_consistent_for_every_preset(factory, variant):
    robot = factory()
    params = derive_parameters(robot, DT, variant=variant)
    params.validate_for(robot, DT)
    assert params.delta_tau_t == pytest.approx(5 * DT)  # 1 / K = 0.2 per step of the ramp (23)
    assert params.eps_e < params.eps_e_prime < robot.feasible_set.margin(robot.q_star)


def test_rate_estimate_is_positive_and_cached():
    params = HybridParameters()
    first = estimate_rates(ROBOT, params)
    assert first.jpinv_rate_per_w > 0 and first.samples > 100
    assert estimate_rates(ROBOT, params) is first


@pytest.mark.parametrize("robot", [presets.paper_3r(), presets.dual_arm()], ids=["paper_3r", "dual_arm"])
def test_rate_estimate_is_the_same_with_and_without_the_batched_core(robot, monkeypatch):
    import sys

    import mobman.controllers.parameters as parameters
    import mobman.envs.batched as envs_batched

    params = HybridParameters()
    monkeypatch.setattr(parameters, "_RATE_CACHE", {})
    compiled = estimate_rates(robot, params, samples=1000, seed=3)
    monkeypatch.setattr(parameters, "_RATE_CACHE", {})
    monkeypatch.delitem(sys.modules, "mobman.envs.batched")
    one_at_a_time = estimate_rates(robot, params, samples=1000, seed=3)
    assert compiled == one_at_a_time  # bit for bit: the same norm function on the same numbers
    # and the central difference is the gradient of the norm the env reports
    q = np.asarray(robot.feasible_set.sample(np.random.default_rng(0)))
    gradient = parameters._norm_gradients(robot, q[None, :], 1e-6)[0]
    monkeypatch.setitem(sys.modules, "mobman.envs.batched", envs_batched)
    assert np.array_equal(parameters._norm_gradients(robot, q[None, :], 1e-6)[0], gradient)
    for i in range(robot.n):
        shifted = q.copy()
        shifted[i] += 1e-4
        change = robot.kinematics.jpinv_norm(shifted) - robot.kinematics.jpinv_norm(q)
        assert change == pytest.approx(gradient[i] * 1e-4, rel=1e-2, abs=1e-8)


def test_state_dependent_cap_shrinks_near_the_thresholds():
    params = derive_parameters(ROBOT, DT)
    rates = estimate_rates(ROBOT, params)
    coefficients = params.cap_coefficients(rates, DT)
    far = params.w_cap(2.0, 0.5, coefficients)
    near_rho = params.w_cap(params.rho_prime, 0.5, coefficients)
    near_eps = params.w_cap(2.0, params.eps_e_prime, coefficients)
    assert params.w_cap(params.rho + 1.0, 0.5, coefficients) == 0.0
    assert far > near_rho > 0 and far > near_eps > 0
    exposure = params.exposure_time(DT)
    assert params.rho_prime + rates.jpinv_rate_per_w * near_rho * exposure <= params.rho + 1e-9
    assert params.eps_e_prime - params.rho * near_eps * exposure >= params.eps_e - 1e-9


def with_q_star(robot, q_star):
    return replace(robot, q_star=tuple(q_star))


def q_star_at_cos_beta(robot, cosine):
    """``robot.q_star`` with ``q1`` turned so that ``|cos beta(q*)| = cosine`` (joint 1 on the axle, d = 0)."""
    shape = np.array([0.0, *robot.q_star[1:]])
    bx, by = body_offset(robot.kinematics, shape)
    return (math.acos(cosine) - math.atan2(by, bx), *robot.q_star[1:])


@pytest.mark.parametrize("make", ["derive", "controllers.make"])
def test_q_star_abeam_of_the_platform_is_refused_naming_q_star_and_cos_beta(make):
    """|cos beta(q*)| = 0.006 passed before and then reached the set-point in 1 episode of 20."""
    robot = with_q_star(ROBOT, q_star_at_cos_beta(ROBOT, 0.006))
    assert cos_beta_at_q_star(robot) == pytest.approx(0.006)
    pattern = r"q\*=\(.*\) .*\|cos beta\(q\*\)\|=0\.006, needs at least 0\.15"
    with pytest.raises(ValueError, match=pattern):
        if make == "derive":
            derive_parameters(robot, DT)
        else:
            controllers.make("hybrid", gym.make("mobman/Reach3R-v0", robot=robot, backend="kinematic"))


def test_q_star_just_above_the_cos_beta_floor_is_accepted():
    robot = with_q_star(ROBOT, q_star_at_cos_beta(ROBOT, MIN_COS_BETA_STAR + 0.01))
    derive_parameters(robot, DT).validate_for(robot, DT)


def test_q_star_near_a_limit_is_refused_saying_how_far_to_move_it():
    """It failed inside HybridParameters with a message about eps^e and eps^e' only."""
    limit = ROBOT.joints[1].upper
    robot = with_q_star(ROBOT, (ROBOT.q_star[0], limit - 0.12, ROBOT.q_star[2]))
    with pytest.raises(ValueError, match=r"q\*=\(.*\) is too close to a joint limit: d\(q\*, F\^c\)=0\.12, needs at "
                       r"least 0\.225 .*move q\* at least 0\.105 further from the nearest limit"):  # fmt: skip
        derive_parameters(robot, DT)


def test_singular_q_star_is_refused_naming_q_star():
    robot = with_q_star(ROBOT, (0.8, 0.3, 0.2))
    with pytest.raises(ValueError, match=r"q\*=\(0\.8, 0\.3, 0\.2\) is too close to a singular configuration: "
                       r"need \|\|J\^dagger\(q\*\)\|\| < rho'"):  # fmt: skip
        derive_parameters(robot, DT)


@pytest.mark.parametrize("half", [1, 2, 5, 8])
def test_transition_ramp_is_linear_down_and_eases_up_into_the_incoming_law(half):
    """g = 1, 0, 1 at the ends and the middle; down by 1/K a step (the exposure time), up steps shrinking toward 1."""
    gains = [transition_gain(steps, half) for steps in range(2 * half + 1)]
    assert gains[0] == 1.0 and gains[half] == 0.0 and gains[-1] == pytest.approx(1.0)
    assert np.allclose(np.diff(gains[: half + 1]), -1.0 / half)
    steps_up = np.diff(gains[half:])
    assert np.all(steps_up > 0.0) and np.all(np.diff(steps_up) < 0.0)
    dt = 0.05
    params = HybridParameters(delta_tau_t=half * dt)
    assert params.exposure_time(dt) == pytest.approx(0.5 * (half + 1) * dt)
