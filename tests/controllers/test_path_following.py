"""Path following with the hybrid controller (Remark 3)."""

import numpy as np
import pytest

from mobman.controllers.convergence import study
from tests.controllers.rollouts import make_policy, run


def make_path_env(env_id="mobman/PathFollow3R-v0", **kwargs):
    import gymnasium as gym

    kwargs.setdefault("backend", "kinematic")
    return gym.make(env_id, init_margin=0.1, **kwargs)


@pytest.fixture(scope="module", params=["mobman/PathFollow3R-v0", "mobman/PathFollowDualArm-v0"])
def episodes(request):
    env = make_path_env(request.param)
    policy = make_policy("hybrid", env)
    records = []
    for seed in range(10):
        observation, info = env.reset(seed=seed)
        record = run(policy, env, options=info["initial_condition"], max_steps=1200)
        records.append(record)
    return env, policy, records


def test_the_path_is_completed(episodes):
    _, _, records = episodes
    assert all(record.success for record in records)


def test_error_vector_is_constant_while_in_m_and_p(episodes):
    env, policy, records = episodes
    dt = env.unwrapped.dt
    checked = 0
    for seed, record in enumerate(records):
        # replay the episode to read the reference point of every step
        observation, info = env.reset(seed=seed)
        goals = [info["goal"]]
        state, start = None, np.array([True])
        for _ in range(record.steps):
            action, state = policy.predict(observation, state, start)
            start = np.array([False])
            observation, _, _, _, info = env.step(action)
            goals.append(info["goal"])
        error = np.array(goals) - record.array("ee")
        held = [k for k, mode in enumerate(record.modes) if mode in ("m", "p")]
        for k in held:
            assert np.linalg.norm(error[k + 1] - error[k]) <= 3.0 * dt * dt
        checked += len(held)
    assert checked > 20


def test_jpinv_norm_below_rho_in_e_and_margin_above_eps(episodes):
    _, policy, records = episodes
    for record in records:
        task = np.array([d["task_space"] for d in record.descriptions])
        assert np.all(record.array("jpinv")[1:][task] <= policy.params.rho)
        assert record.array("margin").min() >= policy.params.eps_e


def test_controls_are_bounded_and_the_rate_is_zero_outside_e(episodes):
    _, _, records = episodes
    for record in records:
        actions = record.array("actions")
        assert np.max(np.abs(actions)) <= 1.0
        for description, action in zip(record.descriptions, actions):
            if description["mode"] in ("m", "p"):
                assert action[-1] == 0.0
            assert action[-1] >= 0.0


def test_path_is_completed_from_random_starts_without_violations():
    result = study("mobman/PathFollow3R-v0", "hybrid", 20, seed=500)
    assert result.successes == 20 and result.margin_violations == 0 and result.jpinv_violations == 0


def test_baselines_run_the_path_task_unchanged():
    env = make_path_env()
    for name in ("pinv", "dls", "wln"):
        observation, _ = env.reset(seed=0)
        action, _ = make_policy(name, env).predict(observation)
        assert action.shape == (6,) and 0.0 <= action[-1] <= 1.0


def test_normalised_actions_change_at_most_the_rate_bound_per_step(episodes):
    """The rate bound of the hybrid controller holds while following a path (it reached 0.95-0.97 in m on u_v)."""
    env, _, records = episodes
    assert env.unwrapped.dt == 0.05
    for record in records:
        assert np.abs(np.diff(record.array("actions"), axis=0)).max() <= 0.3


@pytest.mark.parametrize("seed", [7997, 5987])
def test_entering_e_from_t_feeds_the_path_velocity_forward_from_zero(seed):
    """e -> t -> e: the second half's e-law fed the full reference velocity while the reference held (u_v 0.45)."""
    import gymnasium as gym

    env = gym.make("mobman/PathFollow3R-v0", backend="kinematic")  # the default starts: q anywhere in F
    policy = make_policy("hybrid", env)
    observation, _ = env.reset(seed=seed)
    state, start, actions, entered = None, np.array([True]), [], False
    for _ in range(1200):
        action, state = policy.predict(observation, state, start)
        start = np.array([False])
        actions.append(action)
        entered |= (policy.describe(state)[0]["transition"] or ("", ""))[1] == "e"
        observation, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break
    assert entered
    assert np.abs(np.diff(np.array(actions), axis=0)).max() <= 0.3
