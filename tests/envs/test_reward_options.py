"""The reach task's reward options: the default reward is the formula bit for bit, the success bonus is paid on
success steps only, in the single, the vector and the goal-conditioned env alike, and bad values are refused."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mobman.envs  # noqa: F401
from mobman.envs.tasks import REWARD_TYPES, ReachTask, StepRule, step_outcome
from tests.envs.test_vector_env import PATH_SHORT, SHORT, make_pair, run_both

#: Wide tolerance, no termination at success: episodes cross the tolerance and stay inside it for many steps.
INSIDE = {**SHORT, "backend": "kinematic", "success_tolerance": 1.0, "terminate_on_success": False}


def rollout(steps: int = 120, seed: int = 4, **kwargs):
    """Rewards, infos and termination flags of a seeded rollout with seeded random actions (resets on end)."""
    env = gym.make("mobman/Reach3R-v0", **kwargs)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    rewards, infos, ends = [], [], []
    for _ in range(steps):
        _, reward, terminated, truncated, info = env.step(rng.uniform(-1.0, 1.0, env.action_space.shape))
        rewards.append(reward)
        infos.append(info)
        ends.append(terminated or truncated)
        if terminated or truncated:
            env.reset()
    env.close()
    return rewards, infos, ends


def task_formula(reward_type: str, distance: float, previous: float, tolerance: float) -> float:
    if reward_type == "dense":
        return -distance
    if reward_type == "progress":
        return previous - distance
    return 0.0 if distance < tolerance else -1.0


@pytest.mark.parametrize("reward_type", REWARD_TYPES)
def test_the_default_reward_is_the_formula_bit_for_bit(reward_type):
    rewards, infos, ends = rollout(reward_type=reward_type, **INSIDE)
    explicit, _, _ = rollout(reward_type=reward_type, success_bonus=0.0, **INSIDE)
    assert any(info["is_success"] for info in infos) and not all(info["is_success"] for info in infos)
    assert [r.hex() for r in rewards] == [r.hex() for r in explicit]  # the default is no bonus, to the bit
    previous = None
    for reward, info, ended in zip(rewards, infos, ends):
        if previous is not None:  # the first step of an episode reads the reset's distance
            expected = task_formula(reward_type, info["distance"], previous, INSIDE["success_tolerance"])
            assert reward.hex() == expected.hex()
            assert info["reward_task"] == reward
        previous = None if ended else info["distance"]


def test_the_step_outcome_kernel_adds_the_bonus_on_success_only():
    rule = StepRule(False, 0, 0.05, 1.0, 5.0, 0.1, 0.0, 0.0, True, False)
    assert rule.success_bonus == 0.0  # the positional form of the rule is today's reward
    for distance in (0.0, 0.03, 0.0499, 0.05, 0.2):
        plain = step_outcome(rule, distance, 0.3, 1.0, 1.0, 0.0, 0.0, 0.0, 0.05)
        bonus = step_outcome(rule._replace(success_bonus=2.5), distance, 0.3, 1.0, 1.0, 0.0, 0.0, 0.0, 0.05)
        assert plain[0] == -distance and math.copysign(1.0, plain[0]) == math.copysign(1.0, -distance)
        assert bonus[6] == plain[6] == (distance < 0.05)
        assert bonus[0] == (-distance + 2.5 if distance < 0.05 else -distance)
        assert bonus[3] == bonus[0] and bonus[7] == plain[7]


@pytest.mark.parametrize("reward_type", REWARD_TYPES)
def test_the_bonus_is_paid_on_exactly_the_success_steps(reward_type):
    plain, plain_infos, _ = rollout(reward_type=reward_type, **INSIDE)
    rewards, infos, _ = rollout(reward_type=reward_type, success_bonus=7.5, **INSIDE)
    successes = [info["is_success"] for info in infos]
    assert successes == [info["is_success"] for info in plain_infos]  # the bonus changes no state
    assert 0 < sum(successes) < len(successes)
    for reward, base, success, info in zip(rewards, plain, successes, infos):
        assert reward == (base + 7.5 if success else base)
        assert info["reward_task"] == reward


def test_with_termination_the_bonus_is_the_last_reward_of_a_successful_episode():
    kwargs = {**SHORT, "backend": "kinematic", "success_tolerance": 0.6}
    rewards, infos, ends = rollout(steps=300, success_bonus=3.0, **kwargs)
    plain, _, _ = rollout(steps=300, **kwargs)
    successes = [i for i, info in enumerate(infos) if info["is_success"]]
    assert successes and all(ends[i] for i in successes)
    for i, (reward, base) in enumerate(zip(rewards, plain)):
        assert reward == (base + 3.0 if i in successes else base)


def test_penalties_add_to_the_task_term_with_the_bonus():
    kwargs = {**INSIDE, "singularity_penalty": 0.5, "constraint_penalty": 0.25, "rho": 2.0, "epsilon": 0.5}
    rewards, infos, _ = rollout(success_bonus=1.5, **kwargs)
    assert any(info["reward_singularity"] or info["reward_constraint"] for info in infos)
    for reward, info in zip(rewards, infos):
        assert reward == info["reward_task"] + info["reward_singularity"] + info["reward_constraint"]
        assert info["reward_task"] == -info["distance"] + (1.5 if info["is_success"] else 0.0)


def test_the_path_task_pays_the_bonus_when_the_path_is_completed():
    kwargs = {**PATH_SHORT, "backend": "kinematic", "success_tolerance": 5.0}
    env = gym.make("mobman/PathFollow3R-v0", success_bonus=4.0, **kwargs)
    plain = gym.make("mobman/PathFollow3R-v0", **kwargs)
    env.reset(seed=1)
    plain.reset(seed=1)
    action = np.ones(env.action_space.shape)  # the path rate at its bound: the line is covered within the limit
    for _ in range(25):
        _, reward, terminated, truncated, info = env.step(action)
        _, base, *_ = plain.step(action)
        assert reward == (base + 4.0 if info["is_success"] else base)
        if terminated or truncated:
            break
    assert info["is_success"] and terminated


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/ReachDualArm-v0"])
def test_the_vector_env_equals_single_envs_with_the_bonus(env_id):
    kwargs = {**SHORT, "success_tolerance": 1.0, "backend": "kinematic", "success_bonus": 2.0}
    native, singles = make_pair(env_id, 3, **kwargs)
    assert native.unwrapped._rule.success_bonus == 2.0
    ended = run_both(native, singles, seed=11, steps=60, rng=np.random.default_rng(5))
    assert ended["terminated"] > 0  # successes, and so bonuses, were compared
    native.close()
    singles.close()


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/PathFollow3R-v0"])
def test_vector_rewards_with_the_bonus_equal_single_envs_bit_for_bit(env_id):
    path = "Path" in env_id
    kwargs = {**(PATH_SHORT if path else SHORT), "backend": "kinematic", "success_bonus": 2.0}
    if path:
        kwargs["success_tolerance"] = 5.0
    native, singles = make_pair(env_id, 16, **kwargs)
    rng = np.random.default_rng(2)
    native.reset(seed=7)
    singles.reset(seed=7)
    paid = 0
    for _ in range(80):
        actions = rng.uniform(-1.0, 1.0, native.action_space.shape)
        if path:
            actions[:, -1] = 1.0  # the path rate at its bound, so paths are completed
        _, reward_a, _, _, info_a = native.step(actions)
        _, reward_b, _, _, _ = singles.step(actions)
        np.testing.assert_array_equal(reward_a, reward_b)
        paid += int(np.sum(info_a["is_success"]))
    assert paid > 0
    native.close()
    singles.close()


@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_relabelled_successes_get_the_bonus(reward_type):
    task = ReachTask(reward_type=reward_type, success_tolerance=0.05, success_bonus=5.0)
    plain = ReachTask(reward_type=reward_type, success_tolerance=0.05)
    achieved = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    desired = np.array([[0.0, 0.049], [0.0, 0.05], [0.3, 0.4], [1.0, 1.0]])
    inside = np.array([True, False, False, True])
    np.testing.assert_array_equal(
        task.compute_reward(achieved, desired, None), plain.compute_reward(achieved, desired, None) + 5.0 * inside
    )
    for a, d in zip(achieved, desired):
        assert task.step_reward(a, d, False, False) == task.compute_reward(a, d, None)


def test_the_goal_env_rewards_steps_as_it_relabels_them():
    kwargs = {**SHORT, "backend": "kinematic", "success_bonus": 3.0}
    env = gym.make("mobman/Reach3RGoal-v0", **kwargs)
    rng = np.random.default_rng(0)
    env.reset(seed=2)
    paid = 0
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1.0, 1.0, env.action_space.shape))
        relabelled = env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert reward == relabelled
        paid += bool(info["is_success"])
        if terminated or truncated:
            env.reset()
    assert paid > 0
    native = gym.make_vec("mobman/Reach3RGoal-v0", num_envs=2, vectorization_mode="vector_entry_point", **kwargs)
    obs, info = native.reset(seed=0)
    batch = native.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    np.testing.assert_array_equal(batch, env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], None))
    native.close()
    env.close()


@pytest.mark.parametrize("bad", [-1.0, -1e-12, math.nan, math.inf, -math.inf, True, "1", None, 10**400, [1.0]])
@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/Reach3RGoal-v0", "mobman/PathFollow3R-v0"])
def test_bad_bonuses_are_refused_naming_the_value(env_id, bad):
    with pytest.raises(ValueError, match="success_bonus"):
        gym.make(env_id, backend="kinematic", success_bonus=bad)
    with pytest.raises(ValueError, match="success_bonus"):
        gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", success_bonus=bad)


def test_a_bad_bonus_error_names_the_value():
    with pytest.raises(ValueError, match=r"success_bonus must be >= 0, got -2\.5"):
        ReachTask(success_bonus=-2.5)


def test_numpy_numbers_are_accepted():
    assert ReachTask(success_bonus=np.float32(2.0)).success_bonus == 2.0
    assert ReachTask(success_bonus=np.int64(3)).success_bonus == 3.0


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/Reach3RGoal-v0", "mobman/PathFollow3R-v0"])
def test_env_checker_passes_with_the_bonus(env_id):
    env = gym.make(env_id, backend="kinematic", success_bonus=10.0)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()
