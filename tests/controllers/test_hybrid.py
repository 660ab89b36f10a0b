"""The paper's guarantees as properties of the hybrid controller on the exact kinematic backend."""

import math

import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy

import mobman.controllers as controllers
from mobman.controllers.convergence import hold_drifts
from mobman.controllers.hybrid import E, HybridController, M, P
from mobman.controllers.laws import body_offset, geometry, held_platform_inputs
from mobman.envs import observation as layout
from mobman.envs.kinematic_simulator import integrate_unicycle
from tests.controllers.rollouts import make_env, make_policy, run, visits

PRESET_IDS = ["mobman/Reach3R-v0", "mobman/ReachRPR-v0", "mobman/ReachDualArm-v0"]
ALLOWED = {("e", "m"), ("m", "e"), ("m", "p"), ("p", "m")}


@pytest.fixture(scope="module", params=PRESET_IDS)
def episodes(request):
    """25 closed-loop episodes per preset from starts with d(q, F^c) >= eps^e."""
    env = make_env(request.param, init_margin=0.1)
    policy = make_policy("hybrid", env)
    return env, policy, [run(policy, env, seed=seed) for seed in range(25)]


def test_every_episode_reaches_the_set_point(episodes):
    _, _, records = episodes
    assert all(record.success for record in records)


def test_controls_are_bounded(episodes):
    _, _, records = episodes
    for record in records:
        assert np.max(np.abs(record.array("actions"))) <= 1.0


def test_controls_are_continuous_across_switches(episodes):
    """No step changes an input by more than the ramp's 1/K plus the in-mode Lipschitz change."""
    _, policy, records = episodes
    bound = 1.0 / policy.half_steps + 0.25
    for record in records:
        jumps = np.abs(np.diff(record.array("actions"), axis=0)).max(axis=1)
        assert jumps.max() <= bound


#: Largest one-step change of a normalised action at dt = 0.05 s: L_a dt with L_a = 6 /s (hybrid module docstring).
ACTION_RATE_BOUND = 0.3


def test_normalised_actions_change_at_most_the_rate_bound_per_step_in_every_mode(episodes):
    """Assumption 2 at the sampled-data level: a Lipschitz bound in time, in e, m, p, t and across switches."""
    env, _, records = episodes
    assert env.unwrapped.dt == 0.05
    for record in records:
        jumps = np.abs(np.diff(record.array("actions"), axis=0)).max(axis=1)
        assert jumps.max() <= ACTION_RATE_BOUND


@pytest.mark.parametrize(
    ("env_id", "seed"),
    [
        ("mobman/Reach3R-v0", 2971),
        ("mobman/Reach3R-v0", 7444),
        ("mobman/Reach3R-v0", 6923),
        ("mobman/ReachDualArm-v0", 4688),
    ],
)
def test_a_start_in_m_with_a_folded_arm_keeps_the_rate_bound(env_id, seed):
    """Default starts (q anywhere in F) that begin in m with p_e near p_m: q1's bearing law moved u_q1 by 0.7-1.0."""
    env = make_env(env_id)
    policy = make_policy("hybrid", env)
    record = run(policy, env, seed=seed)
    assert record.modes[0] == "m"
    radius = policy.params.fold_fraction * env.unwrapped.robot.reach
    assert np.hypot(*body_offset(policy.kinematics, record.q[0])) < radius  # folded
    assert np.abs(np.diff(record.array("actions"), axis=0)).max() <= ACTION_RATE_BOUND
    assert record.success


@pytest.mark.parametrize(
    ("env_id", "seed", "mode"),
    [
        ("mobman/ReachRPR-v0", 2232, "t"),  # e -> t: the e-law's cap factor fell by a third under the ramp (0.359)
        ("mobman/ReachDualArm-v0", 6307, "m"),  # t -> m: the ramp's last 0.2 plus the m-law's own change (0.311)
        ("mobman/ReachRPR-v0", 8001, "m"),  # in m: the shaping scaled an unbounded joint law (u_v 0.89 -> 0.58)
        ("mobman/PathFollow3R-v0", 5628, "t"),  # e -> t two steps into e: the path rate lost e's ramp (0.358)
    ],
)
def test_starts_that_broke_the_rate_bound_keep_it(env_id, seed, mode):
    """Starts of the 10,000-start sweep whose largest one-step change of a normalised action exceeded 0.3."""
    env = make_env(env_id, init_margin=0.1)
    policy = make_policy("hybrid", env)
    record = run(policy, env, seed=seed)
    jumps = np.abs(np.diff(record.array("actions"), axis=0)).max(axis=1)
    assert mode in record.modes[1:]
    assert jumps.max() <= ACTION_RATE_BOUND
    assert record.success


@pytest.mark.parametrize("seed", [86, 241, 276])
def test_e_to_m_ending_inside_the_p_region_goes_on_to_p_without_a_jump(seed):
    """Starts whose e -> t -> m ends with |cos beta| < eps^m' (cos beta crossed 0 under the m-law: u_v jumped)."""
    env = make_env(init_margin=0.1)
    policy = make_policy("hybrid", env)
    record = run(policy, env, seed=seed)
    runs = visits(record)
    inside = []
    for index, (_, transition, first, length) in enumerate(runs[:-1]):
        if transition == ("e", "m") and policy._p_region(record.q[first + length], policy.params.eps_m_prime):
            inside.append(index)
            assert runs[index + 1][1] == ("m", "p")  # m is left at once through (17), as the paper allows
    assert inside, "the start no longer leaves e inside the p region: pick another seed"
    assert np.abs(np.diff(record.array("actions"), axis=0)).max() <= ACTION_RATE_BOUND
    assert record.success


def test_m_law_is_lipschitz_where_cos_beta_crosses_zero():
    """(18) divides by cos beta; the shaped m-law changes in proportion to cos beta across 0 (it jumped by 2)."""
    env = make_env()
    policy = make_policy("hybrid", env)
    bounds = np.array(policy.bounds)
    for shape in ((0.4, 0.3), (1.5, 0.5), (-1.0, 1.2)):
        for cosine in (0.002, 0.0002):
            laws = []
            for side in (cosine, -cosine):
                q = in_p_region(policy, shape, side)
                laws.append(np.array(policy._law_m(geometry(policy.kinematics, (0.0, 0.0, 0.2), q), q)) / bounds)
            assert np.abs(laws[0] - laws[1]).max() <= 10.0 * (2.0 * cosine)


def test_jpinv_norm_stays_below_rho_in_task_space_control(episodes):
    _, policy, records = episodes
    for record in records:
        task = [d["task_space"] for d in record.descriptions]
        jpinv = record.array("jpinv")
        # the state after every action taken under task-space control
        assert np.all(jpinv[1:][np.array(task)] <= policy.params.rho)
        assert np.all(jpinv[:-1][np.array(task)] <= policy.params.rho)


def test_joint_margin_never_drops_below_eps_e(episodes):
    _, policy, records = episodes
    for record in records:
        assert record.array("margin").min() >= policy.params.eps_e


def test_only_allowed_switches_and_transitions_last_two_delta_tau(episodes):
    _, policy, records = episodes
    for record in records:
        runs = visits(record)
        for index, (mode, transition, _, length) in enumerate(runs):
            if mode != "t":
                assert transition is None
                continue
            assert transition in ALLOWED
            if index > 0 and runs[index - 1][0] != "t":
                assert runs[index - 1][0] == transition[0]
            if index + 1 < len(runs):
                following = runs[index + 1]
                assert length == 2 * policy.half_steps  # 2 Delta tau^t / dt
                # the next mode is the target, or a transition that starts from it at once
                assert following[0] == transition[1] or following[1][0] == transition[1]
        for first, second in zip(runs, runs[1:]):
            assert "t" in (first[0], second[0]), f"direct switch {first[0]} -> {second[0]}"


def test_end_effector_holds_still_in_m_and_p(episodes):
    env, _, records = episodes
    dt = env.unwrapped.dt
    for record in records:
        ee = record.array("ee")
        for k, mode in enumerate(record.modes):
            if mode in ("m", "p"):
                # zero-order hold: u_e = 0 at the sample, drift of order dt^2
                assert np.linalg.norm(ee[k + 1] - ee[k]) <= 3.0 * dt * dt


def test_shape_joints_are_frozen_in_p(episodes):
    _, _, records = episodes
    for record in records:
        q = record.array("q")
        for k, mode in enumerate(record.modes):
            if mode == "p":
                np.testing.assert_allclose(q[k + 1][1:], q[k][1:], atol=1e-12)


def test_dwell_time_in_e_after_manipulator_mode():
    """Without platform inputs in e the arm reaches out repeatedly: every return to e lasts a while."""
    env = make_env(init_margin=0.1)
    policy = make_policy("hybrid", env, platform_law="none")
    dwell = []
    for seed in range(8):
        record = run(policy, env, seed=seed)
        assert record.success
        runs = visits(record)
        for index in range(1, len(runs) - 1):
            if runs[index][0] == "e" and runs[index - 1][1] == ("m", "e"):
                dwell.append(runs[index][3])
    assert dwell and min(dwell) >= 3


def test_end_effector_moves_at_most_a_millimetre_per_m_interval(episodes):
    """Equations (15) and (19) at the sampled-data level: p_e holds over whole m- and p-intervals."""
    _, _, records = episodes
    for record in records:
        drifts = hold_drifts(record.modes, record.array("ee"))
        assert drifts["m"] <= 1e-3 and drifts["p"] <= 1e-3


@pytest.mark.parametrize("dt", [0.05, 0.02])
def test_end_effector_holds_in_m_whatever_dt(dt):
    """The hold is exact for the held inputs, so the drift does not scale with dt (it did as O(dt) before)."""
    env = make_env(dt=dt)
    policy = make_policy("hybrid", env, delta_tau_t=0.1)
    record = run(policy, env, options={"base_pose": (0, 0, 0.3), "q": (0.0, 0.2, 0.2), "goal": (3.0, 1.0)})
    assert "m" in record.modes
    assert hold_drifts(record.modes, record.array("ee"))["m"] <= 1e-6


def end_effector_after_one_period(policy, pose, q, law):
    """``p_e`` after holding ``law`` for ``dt`` with the simulator's closed-form unicycle step."""
    u_v, u_omega, u_q = law[0], law[1], np.array(law[2 : 2 + policy.n])
    pose_next = integrate_unicycle(*pose, u_v, u_omega, policy.dt)
    return policy.kinematics.end_effector(pose_next, np.asarray(q) + policy.dt * u_q)


def test_m_and_p_laws_return_the_end_effector_after_one_period():
    """Sampled-data (15) and (19): under the held m- and p-inputs p_e is back in place after dt, saturated or not."""
    for env_id in PRESET_IDS:
        env = make_env(env_id)
        for variant in ("designed", "paper"):
            policy = make_policy("hybrid", env, variant=variant)
            rng = np.random.default_rng(0)
            for _ in range(50):
                q = policy.feasible_set.sample(rng)
                pose = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
                if policy._p_region(q, policy.params.eps_m_prime):
                    continue
                geo = geometry(policy.kinematics, pose, q)
                for law in (policy._law_m(geo, q), policy._law_m(geo, q, 0.5), policy._law_p(geo, q)):
                    assert np.all(np.abs(law) <= np.array(policy.bounds[: len(law)]) + 1e-12)
                    after = end_effector_after_one_period(policy, pose, q, law)
                    np.testing.assert_allclose(after, geo.p_e, atol=1e-12)


def test_control_law_of_m_and_p_gives_zero_end_effector_velocity():
    """Equation (9): u_e = 0 for the p law, and the held m law tends to (18) (signs as derived) as dt -> 0."""
    rng = np.random.default_rng(0)
    for env_id in PRESET_IDS:
        env = make_env(env_id)
        for variant in ("designed", "paper"):
            policy = make_policy("hybrid", env, variant=variant)
            for _ in range(50):
                q = policy.feasible_set.sample(rng)
                pose = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
                geo = geometry(policy.kinematics, pose, q)
                c, s = geo.heading
                if abs(c * geo.p_em[0] + s * geo.p_em[1]) < 0.05:
                    continue
                along, normal = np.array((c, s)), np.array((-geo.p_em[1], geo.p_em[0]))
                law = policy._law_p(geo, q)
                u_e = law[0] * along + law[1] * normal + geo.state.J @ np.array(law[2:])
                np.testing.assert_allclose(u_e, 0.0, atol=1e-9)
                # the m hold over a tiny period, with the joint rates of the m-law
                u_q = np.array(policy._law_m(geo, q)[2:])
                tiny = 1e-7
                b = body_offset(policy.kinematics, q)
                b_next = body_offset(policy.kinematics, np.asarray(q) + tiny * u_q)
                u_v, u_omega = held_platform_inputs(b, b_next, tiny)
                u_e = u_v * along + u_omega * normal + geo.state.J @ u_q
                np.testing.assert_allclose(u_e, 0.0, atol=1e-5)


def test_mode_m_law_moves_the_bearing_toward_its_value_at_q_star():
    env = make_env()
    policy = make_policy("hybrid", env)
    rng = np.random.default_rng(1)
    for _ in range(100):
        q = policy.feasible_set.sample(rng, 0.1)
        geo = geometry(policy.kinematics, (0.0, 0.0, 0.3), q)
        law = policy._law_m(geo, q)
        bx, by = body_offset(policy.kinematics, q)
        error = math.remainder(math.atan2(by, bx) - policy.beta_star, 2 * math.pi)
        step = np.array(q) + 1e-6 * np.array(law[2:])
        bx2, by2 = body_offset(policy.kinematics, step)
        error2 = math.remainder(math.atan2(by2, bx2) - policy.beta_star, 2 * math.pi)
        if abs(error) > 1e-3:
            assert abs(error2) < abs(error)


def test_the_paper_variant_is_selectable_and_reported():
    env = make_env()
    assert make_policy("hybrid-paper", env).params.variant == "paper"
    assert make_policy("hybrid-paper", env).name == "hybrid-paper"
    with pytest.raises(ValueError, match="variant"):
        make_policy("hybrid-paper", env, variant="designed")


def test_state_resets_on_episode_start_and_evaluate_policy_runs_it():
    env = make_env(init_margin=0.1)
    policy = make_policy("hybrid", env)
    observation, _ = env.reset(seed=0)
    _, state = policy.predict(observation)
    state[0, 0] = M
    state[0, 1] = 17
    _, fresh = policy.predict(observation, state, episode_start=np.array([True]))
    assert fresh[0, 0] == E and fresh[0, 1] <= 1
    mean, _ = evaluate_policy(policy, env, n_eval_episodes=2, deterministic=True)
    assert np.isfinite(mean)


def test_batched_prediction_matches_single_prediction():
    env = make_env()
    policy = make_policy("hybrid", env)
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(3)])
    batch, states = policy.predict(observations)
    assert batch.shape == (3, 5) and states.shape == (3, HybridController.STATE_SIZE)
    for k in range(3):
        single, _ = policy.predict(observations[k])
        np.testing.assert_allclose(batch[k], single)


def test_goal_conditioned_observations_are_understood():
    env = make_env("mobman/Reach3RGoal-v0")
    policy = make_policy("hybrid", env)
    observation, _ = env.reset(seed=0)
    action, _ = policy.predict(observation)
    assert action.shape == (5,)


def test_wrong_observation_shape_is_refused():
    policy = make_policy("hybrid", make_env())
    with pytest.raises(ValueError, match="observation must have shape"):
        policy.predict(np.zeros(9, dtype=np.float32))
    with pytest.raises(ValueError, match="episode_start"):
        policy.predict(np.zeros(17, dtype=np.float32), None, np.array([True, False]))


@pytest.mark.parametrize("name", ["hybrid", "pinv", "dls", "wln"])
def test_observations_that_are_not_finite_numbers_are_refused(name):
    env = make_env()
    policy = make_policy(name, env)
    observation, _ = env.reset(seed=0)
    broken = observation.copy()
    broken[2] = np.nan
    with pytest.raises(ValueError, match=r"^observation must be finite"):
        policy.predict(broken)
    with pytest.raises(ValueError, match=r"^observation must be finite"):
        policy.predict(np.stack([observation, np.where(np.arange(observation.size) == 0, np.inf, observation)]))
    with pytest.raises(ValueError, match=r"^observation must be an array of numbers .*, got 'abc'"):
        policy.predict("abc")


def in_p_region(policy, shape, cosine=0.05):
    """A configuration with the given shape whose end effector sits nearly abeam of the platform."""
    q = np.array([0.0, *shape])
    bx, by = body_offset(policy.kinematics, q)
    q[0] = math.acos(cosine) - math.atan2(by, bx)
    return q


@pytest.mark.parametrize("env_id", PRESET_IDS)
def test_p_turns_at_its_full_rate_over_the_whole_p_region(env_id):
    """The p-law's turn falls off only within p_error_width of beta*, which no bearing in the p region reaches."""
    env = make_env(env_id)
    policy = make_policy("hybrid", env)
    delta_p = policy.params.delta_p
    checked = 0
    for shape in np.random.default_rng(0).uniform(-1.0, 1.0, size=(10, policy.n - 1)):
        for q1 in np.linspace(-math.pi, math.pi, 721):
            q = np.array([q1, *shape])
            bx, by = body_offset(policy.kinematics, q)
            if abs(bx) > delta_p * math.hypot(bx, by):
                continue
            checked += 1
            u = policy._law_p(geometry(policy.kinematics, (0.0, 0.0, 0.3), q), q)
            assert abs(u[1]) == pytest.approx(policy.params.platform_turn_rate)
    assert checked > 100


def test_platform_mode_ends_even_with_a_folded_arm():
    """A start in the p region with ||f|| far below the paper's length threshold still returns to e."""
    env = make_env()
    policy = make_policy("hybrid", env)
    q = in_p_region(policy, (2.0, 2.0))
    bx, by = body_offset(policy.kinematics, q)
    assert math.hypot(bx, by) < 0.1 and abs(bx) / math.hypot(bx, by) < policy.params.eps_m_prime
    record = run(policy, env, options={"base_pose": (0.0, 0.0, 0.0), "q": q, "goal": (2.5, 1.0)})
    assert record.success
    assert "e" in record.modes[-10:]


def test_make_builds_every_controller_and_refuses_unknown_names():
    env = make_env()
    for name in controllers.CONTROLLERS:
        policy = controllers.make(name, env)
        observation, _ = env.reset(seed=0)
        action, _ = policy.predict(observation)
        assert action.shape == (5,) and np.all(np.abs(action) <= 1.0)
    with pytest.raises(ValueError, match="unknown controller 'mpc'"):
        controllers.make("mpc", env)


def test_flags_that_are_not_booleans_are_refused():
    env = make_env()
    with pytest.raises(ValueError, match="adaptive must be True or False, got 'false'"):
        controllers.make("dls", env, adaptive="false")
    with pytest.raises(ValueError, match="path_following must be True or False, got 1"):
        controllers.make("pinv", env, path_following=1)


def test_observation_decoding_round_trips_the_state():
    env = make_env("mobman/ReachRPR-v0")
    observation, info = env.reset(seed=4)
    decoded = layout.decode(observation, env.unwrapped.robot.n)
    np.testing.assert_allclose(decoded.q, info["q"], atol=1e-6)
    np.testing.assert_allclose(decoded.base_pose, info["base_pose"], atol=1e-6)
    np.testing.assert_allclose(decoded.goal, info["goal"], atol=1e-6)


def test_a_start_outside_e_in_the_p_region_starts_in_p_and_otherwise_in_e():
    env = make_env()
    policy = make_policy("hybrid", env)
    observation, _ = env.reset(options={"base_pose": (0.0, 0.0, 0.0), "q": in_p_region(policy, (1.0, 0.5))})
    assert policy.predict(observation)[1][0, 0] == E  # e does not care where the end effector sits
    q = in_p_region(policy, (0.05, 0.05))  # nearly stretched: ||J^dagger|| >= rho'
    assert policy.kinematics.jpinv_norm(q) > policy.params.rho_prime
    observation, _ = env.reset(options={"base_pose": (0.0, 0.0, 0.0), "q": q, "goal": (2.5, 1.0)})
    _, state = policy.predict(observation)
    assert state[0, 0] == P
