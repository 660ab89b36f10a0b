"""A batched ``predict`` (the compiled loops) equals one ``predict`` per row, its mode codes equal ``describe``,
and it refuses batches of the wrong shape."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import mobman.controllers as controllers
import mobman.envs  # noqa: F401
from mobman.controllers import batched
from mobman.controllers.base import BATCH_THRESHOLD
from mobman.controllers.convergence import random_robot
from mobman.controllers.hybrid import E
from mobman.envs.observation import batch_rows
from mobman.envs.robot import Joint, RobotDescription

#: Rows of every batch: enough for the compiled loops.
ROWS = BATCH_THRESHOLD
#: Episode length of the vector envs, and steps driven: every row ends an episode and starts another.
EPISODE_STEPS, STEPS = 40, 50

NAMES = sorted(controllers.CONTROLLERS)


#: Random robots the hybrid controller accepts: a serial 5-joint arm and a tree whose two leaves share the tip.
RANDOM_ROBOT_SEEDS = (2, 5)


CASES = {
    "reach": ("mobman/Reach3R-v0", {}),
    "reach-rpr": ("mobman/ReachRPR-v0", {}),
    "path": ("mobman/PathFollow3R-v0", {}),
    "goal-conditioned": ("mobman/Reach3RGoal-v0", {}),
    "goal-features": ("mobman/Reach3R-v0", {"goal_features": True}),
    "path-goal-features": ("mobman/PathFollow3R-v0", {"goal_features": True}),
    **{
        f"random-{seed}": ("mobman/Reach3R-v0", {"robot": robot, "goal_distance": (1.0, robot.reach + 4.0)})
        for seed in RANDOM_ROBOT_SEEDS
        for robot in [random_robot(np.random.default_rng(seed))]
    },
}


def drive(name: str, env_id: str, kwargs: dict) -> list[int]:
    """Whole episodes of the native vector env under the batched ``predict``, each row checked against its own.

    Returns the modes (the first state column) seen, over every row and step.
    """
    vector = gym.make_vec(
        env_id,
        num_envs=ROWS,
        vectorization_mode="vector_entry_point",
        backend="kinematic",
        autoreset_mode=AutoresetMode.SAME_STEP,
        max_episode_steps=EPISODE_STEPS,
        init_margin=0.05,
        **kwargs,
    )
    policy = controllers.make(name, gym.make(env_id, backend="kinematic", **kwargs))
    observations, _ = vector.reset(seed=7)
    state, start = None, np.ones(ROWS, dtype=bool)
    row_states = [None] * ROWS
    modes = []
    for _ in range(STEPS):
        actions, state = policy.predict(observations, state, start)
        for row in range(ROWS):
            single = batch_rows(observations, row)
            action, row_states[row] = policy.predict(single, row_states[row], start[row : row + 1])
            np.testing.assert_allclose(actions[row], action, rtol=0.0, atol=1e-12)
            np.testing.assert_array_equal(state[row, :-1], row_states[row][0, :-1])  # modes and steps
            np.testing.assert_allclose(state[row], row_states[row][0], rtol=0.0, atol=1e-12)
        coded = policy.mode_codes(state)  # the batch's mode reports as codes: the same reports as describe
        assert [coded.reports[code] for code in coded.codes.tolist()] == policy.describe(state)
        modes.extend(state[:, 0].tolist())
        observations, _, terminated, truncated, _ = vector.step(actions)
        start = terminated | truncated
    vector.close()
    return modes


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("name", NAMES)
def test_batched_predict_equals_one_predict_per_row_over_whole_episodes(name, case):
    env_id, kwargs = CASES[case]
    modes = drive(name, env_id, kwargs)
    if name.startswith("hybrid") and case == "reach":
        assert set(modes) - {E}, "no row left mode e: the switching is not compared"


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/PathFollow3R-v0"])
@pytest.mark.parametrize("name", ["hybrid", "dls"])
def test_a_controller_ignores_the_goal_features(name, env_id):
    """The same actions, one row and a batch, in an env with the goal features as in one without."""
    envs = [gym.make_vec(env_id, num_envs=ROWS, backend="kinematic", goal_features=f) for f in (False, True)]
    policy = controllers.make(name, gym.make(env_id, backend="kinematic"))
    (plain, _), (featured, _) = (env.reset(seed=5) for env in envs)
    assert featured.shape[1] == plain.shape[1] + 5
    state = featured_state = None
    for _ in range(30):
        actions, state = policy.predict(plain, state)
        featured_actions, featured_state = policy.predict(featured, featured_state)
        np.testing.assert_array_equal(featured_actions, actions)
        np.testing.assert_array_equal(policy.predict(featured[0])[0], policy.predict(plain[0])[0])
        (plain, *_), (featured, *_) = (env.step(actions) for env in envs)
    for env in envs:
        env.close()


@pytest.mark.parametrize("name", NAMES)
def test_every_controller_has_a_compiled_loop_for_a_box(name):
    env = gym.make("mobman/Reach3R-v0", backend="kinematic")
    policy = controllers.make(name, env)
    observation, _ = env.reset(seed=0)
    rows = np.tile(observation.astype(float), (ROWS, 1))
    state = np.tile(policy.initial_state(), (ROWS, 1))
    actions = batched.predict_rows(policy, rows, rows, False, state, np.ones(ROWS, dtype=np.bool_))
    assert actions is not None and actions.shape == (ROWS, 5)
    np.testing.assert_allclose(actions, np.tile(policy.predict(observation)[0], (ROWS, 1)), rtol=0.0, atol=1e-12)


def test_a_feasible_set_beyond_a_box_is_predicted_row_by_row_with_the_same_result():
    joints = (
        Joint("revolute", 0.6),
        Joint("revolute", 0.5, lower=-1.5, upper=1.5),
        Joint("prismatic", 0.3, lower=0.0, upper=0.6),
    )
    robot = RobotDescription(joints, q_star=(0.3, 0.8, 0.3), linear_A=((0.0, 1.0, 1.0),), linear_b=(1.6,))
    env = gym.make("mobman/Reach3R-v0", robot=robot, backend="kinematic")
    policy = controllers.make("hybrid", env)
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(ROWS)])
    rows = observations.astype(float)
    state = np.tile(policy.initial_state(), (ROWS, 1))
    assert batched.predict_rows(policy, rows, rows, False, state, np.ones(ROWS, dtype=np.bool_)) is None
    actions, _ = policy.predict(observations)
    np.testing.assert_array_equal(actions, np.stack([policy.predict(row)[0] for row in observations]))


def test_a_vec_normalize_batch_is_read_raw_and_predicted_as_the_raw_batch():
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    def make():
        return gym.make("mobman/Reach3R-v0", backend="kinematic")

    venv = VecNormalize(DummyVecEnv([make] * ROWS), norm_obs=True, norm_reward=False)
    policy = controllers.make("hybrid", venv)
    observations = venv.reset()
    actions, state = policy.predict(observations, episode_start=np.ones(ROWS, dtype=bool))
    raw = controllers.make("hybrid", make())
    expected, expected_state = raw.predict(venv.get_original_obs(), episode_start=np.ones(ROWS, dtype=bool))
    np.testing.assert_array_equal(actions, expected)
    np.testing.assert_array_equal(state, expected_state)


@pytest.mark.parametrize("name", ["hybrid", "pinv"])
def test_batches_of_the_wrong_shape_are_refused_naming_the_shape(name):
    env = gym.make("mobman/Reach3R-v0", backend="kinematic")
    policy = controllers.make(name, env)
    observation, _ = env.reset(seed=0)
    batch = np.tile(observation, (ROWS, 1))
    with pytest.raises(ValueError, match=rf"observation must have shape .*got \({ROWS}, 9\)"):
        policy.predict(np.zeros((ROWS, 9), dtype=np.float32))
    with pytest.raises(ValueError, match=r"observation must have shape .*got \(2, 9\)"):
        policy.predict(np.zeros((2, 9), dtype=np.float32))
    with pytest.raises(ValueError, match=r"1 or 2 dimensions, got shape \(2, 3, 17\)"):
        policy.predict(np.zeros((2, 3, 17), dtype=np.float32))
    with pytest.raises(ValueError, match=rf"state must have shape \({ROWS}, {policy.STATE_SIZE}\), got \(3, "):
        policy.predict(batch, np.zeros((3, policy.STATE_SIZE)))
    with pytest.raises(ValueError, match=rf"episode_start must have {ROWS} entries, got 3"):
        policy.predict(batch, None, np.ones(3, dtype=bool))
    broken = batch.copy()
    broken[5, 0] = np.nan
    with pytest.raises(ValueError, match=r"^observation must be finite"):
        policy.predict(broken)


def test_goal_conditioned_batches_of_the_wrong_shape_are_refused_naming_the_shapes():
    env = gym.make("mobman/Reach3RGoal-v0", backend="kinematic")
    policy = controllers.make("hybrid", env)
    observation, _ = env.reset(seed=0)
    batch = {key: np.tile(value, (ROWS, 1)) for key, value in observation.items()}
    wrong = {**batch, "desired_goal": np.zeros((ROWS, 3))}
    with pytest.raises(ValueError, match=rf"got \({ROWS}, 11\) and \({ROWS}, 3\)"):
        policy.predict(wrong)


def test_a_controller_that_predicted_a_batch_pickles_and_predicts_the_same_after():
    import pickle

    env = gym.make("mobman/Reach3R-v0", backend="kinematic")
    policy = controllers.make("hybrid", env)
    observations = np.stack([env.reset(seed=seed)[0] for seed in range(ROWS)])
    actions, state = policy.predict(observations)
    restored = pickle.loads(pickle.dumps(policy))
    np.testing.assert_array_equal(restored.predict(observations, state)[0], policy.predict(observations, state)[0])
    np.testing.assert_array_equal(restored.predict(observations)[0], actions)
