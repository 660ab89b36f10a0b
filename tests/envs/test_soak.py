"""Soak: 10^5 steps of random actions across every registered id on both backends, nothing non-finite."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import mobman.envs

TOTAL_STEPS = 100_000
ENV_IDS = sorted(mobman.envs.ENV_IDS)
BACKENDS = ("kinematic", "pymunk")
STEPS_PER_RUN = TOTAL_STEPS // (len(ENV_IDS) * len(BACKENDS))


def flat(observation) -> np.ndarray:
    if isinstance(observation, dict):
        return np.concatenate([np.ravel(v) for v in observation.values()])
    return observation


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_random_actions_never_produce_non_finite_values(env_id, backend):
    env = gym.make(env_id, backend=backend)
    rng = np.random.default_rng(12345)
    low, high = env.action_space.low, env.action_space.high
    # a pool of actions reaching past the [-1, 1] box (clipped by the env), reused in a random order
    pool = rng.uniform(1.5 * low, 1.5 * high, (4096, *env.action_space.shape)).astype(np.float32)
    order = rng.integers(0, len(pool), STEPS_PER_RUN)
    observation, _ = env.reset(seed=7)
    episodes = 1
    physics_errors = 0
    space = env.observation_space
    for index in order:
        observation, reward, terminated, truncated, info = env.step(pool[index])
        if not (np.all(np.isfinite(flat(observation))) and math.isfinite(reward)):
            pytest.fail(f"non-finite step after {episodes} episodes: obs={observation}, reward={reward}")
        if "physics_error" in info:
            physics_errors += 1
        if terminated or truncated:
            assert space.contains(observation)
            episodes += 1
            observation, _ = env.reset()
    env.close()
    assert physics_errors == 0
    assert episodes >= STEPS_PER_RUN // env.spec.max_episode_steps
