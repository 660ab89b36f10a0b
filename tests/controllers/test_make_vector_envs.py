"""``controllers.make`` builds from vectorised envs, and never steers by normalised observations."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor, VecNormalize

import mobman.controllers as controllers
from tests.controllers.rollouts import make_env, run

#: A kinematic start the hybrid controller brings to the set-point.
SEED = 0


def kinematic_env():
    return make_env()


def normalized(venv: DummyVecEnv) -> VecNormalize:
    """A frozen ``VecNormalize`` whose statistics move every observation far from its raw value."""
    normalizer = VecNormalize(venv, norm_obs=True, norm_reward=False, training=False)
    size = venv.observation_space.shape[0]
    normalizer.obs_rms.mean = np.linspace(-1.0, 1.0, size)
    normalizer.obs_rms.var = np.full(size, 4.0)
    return normalizer


def vec_episode(policy, venv, seed: int) -> bool:
    """One episode of env 0 of ``venv`` under ``policy``; whether it reached the set-point."""
    venv.seed(seed)
    observation = venv.reset()
    state, start = None, np.ones(venv.num_envs, dtype=bool)
    for _ in range(1200):
        action, state = policy.predict(observation, state, start)
        observation, _, dones, infos = venv.step(action)
        start = dones
        if dones[0]:
            return bool(infos[0]["is_success"])
    return False


def reference_actions(observations: np.ndarray) -> np.ndarray:
    single = controllers.make("hybrid", kinematic_env())
    return np.array([single.predict(row)[0] for row in observations])


def test_sb3_dummy_vec_env_gives_a_controller_acting_on_its_batch():
    venv = DummyVecEnv([kinematic_env, kinematic_env])
    policy = controllers.make("hybrid", venv)
    observations = venv.reset()
    actions, state = policy.predict(observations, episode_start=np.ones(2, dtype=bool))
    assert actions.shape == (2, venv.action_space.shape[0]) and state.shape == (2, policy.STATE_SIZE)
    np.testing.assert_allclose(actions, reference_actions(observations))


def test_sb3_subproc_vec_env_is_read_through_its_workers():
    venv = SubprocVecEnv([kinematic_env, kinematic_env], start_method="fork")
    try:
        policy = controllers.make("pinv", venv)
        observations = venv.reset()
        assert policy.predict(observations)[0].shape == (2, venv.action_space.shape[0])
        assert policy.dt == kinematic_env().unwrapped.dt
    finally:
        venv.close()


def test_gymnasium_sync_vector_env_gives_a_controller_acting_on_its_batch():
    vector = gym.vector.SyncVectorEnv([kinematic_env, kinematic_env])
    policy = controllers.make("hybrid", vector)
    observations, _ = vector.reset(seed=SEED)
    actions, _ = policy.predict(observations, episode_start=np.ones(2, dtype=bool))
    np.testing.assert_allclose(actions, reference_actions(observations))


def test_hybrid_on_a_vec_normalize_reads_the_raw_observations_and_reaches_the_set_point():
    venv = normalized(DummyVecEnv([kinematic_env]))
    policy = controllers.make("hybrid", venv)
    assert isinstance(policy.observation_source, controllers.OriginalObservations)
    assert vec_episode(policy, venv, SEED)
    # what it guards against: the same controller steering by the normalised observations fails
    assert not vec_episode(controllers.make("hybrid", kinematic_env()), venv, SEED)


def test_controller_built_from_the_raw_env_inside_a_vec_normalize_reaches_the_set_point():
    raw = normalized(DummyVecEnv([kinematic_env])).venv
    policy = controllers.make("hybrid", raw)
    assert policy.observation_source is None and vec_episode(policy, raw, SEED)
    assert run(controllers.make("hybrid", kinematic_env()), kinematic_env(), seed=SEED).success


def test_an_observation_that_is_not_the_vec_normalize_latest_is_refused():
    venv = normalized(DummyVecEnv([kinematic_env]))
    policy = controllers.make("hybrid", venv)
    first = venv.reset()
    action, state = policy.predict(first)
    venv.step(action)
    with pytest.raises(ValueError, match="not the one that VecNormalize returned last"):
        policy.predict(first, state)
    with pytest.raises(ValueError, match="not the one that VecNormalize returned last"):
        policy.predict(venv.get_original_obs(), state)  # raw observations of a normalised env: refused too


def test_vec_normalize_without_observation_normalisation_needs_no_translation():
    venv = VecNormalize(DummyVecEnv([kinematic_env]), norm_obs=False, norm_reward=True)
    assert controllers.make("hybrid", venv).observation_source is None


def test_vec_normalize_below_another_wrapper_is_refused():
    venv = VecMonitor(normalized(DummyVecEnv([kinematic_env])))
    with pytest.raises(ValueError, match="VecNormalize with norm_obs=True below other wrappers"):
        controllers.make("hybrid", venv)


def test_gymnasium_observation_normalisation_is_refused():
    with pytest.raises(ValueError, match=r"normalises its observations.*its \.env"):
        controllers.make("hybrid", gym.wrappers.NormalizeObservation(kinematic_env()))
    vector = gym.wrappers.vector.NormalizeObservation(gym.vector.SyncVectorEnv([kinematic_env]))
    with pytest.raises(ValueError, match=r"normalises its observations.*its \.env"):
        controllers.make("hybrid", vector)


def test_vec_env_without_a_robot_is_refused_with_its_name():
    venv = DummyVecEnv([lambda: gym.make("CartPole-v1")])
    with pytest.raises(ValueError, match="has no robot description"):
        controllers.make("hybrid", venv)


@pytest.mark.parametrize("vectorize", [DummyVecEnv, gym.vector.SyncVectorEnv], ids=["sb3", "gymnasium"])
def test_vector_env_whose_envs_differ_in_what_is_modelled_is_refused(vectorize):
    venv = vectorize([kinematic_env, lambda: make_env(rho=4.0)])
    with pytest.raises(ValueError, match="differ in 'rho'"):
        controllers.make("hybrid", venv)
    assert controllers.make("pinv", vectorize([kinematic_env, kinematic_env])).dt == kinematic_env().unwrapped.dt
