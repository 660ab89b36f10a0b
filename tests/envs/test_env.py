"""Gymnasium and SB3 contracts of every registered env id."""

import copy
import math
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import mobman.envs
from mobman.envs import MobileManipulatorEnv, presets

IDS = sorted(mobman.envs.ENV_IDS)
INFO_KEYS = {"q", "base_pose", "ee_pos", "goal", "distance", "jpinv_norm", "joint_margin", "is_success", "cost"}


def rollout(env, seed, steps=200):
    env.action_space.seed(seed)
    observation, _ = env.reset(seed=seed)
    trace = [observation]
    for _ in range(steps):
        observation, reward, terminated, truncated, info = env.step(env.action_space.sample())
        trace.append((observation, reward, info["jpinv_norm"], info["joint_margin"]))
        if terminated or truncated:
            trace.append(env.reset()[0])
    return trace


def same(a, b):
    if isinstance(a, dict):
        return all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return all(same(x, y) for x, y in zip(a, b, strict=True))
    return np.array_equal(a, b)


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, backend="kinematic")
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(gym.make(env_id, backend="kinematic").unwrapped, warn=True)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_gives_identical_trajectories(env_id):
    first = rollout(gym.make(env_id, backend="kinematic"), seed=7)
    second = rollout(gym.make(env_id, backend="kinematic"), seed=7)
    assert len(first) == len(second)
    assert all(same(a, b) for a, b in zip(first, second, strict=True))
    other = rollout(gym.make(env_id, backend="kinematic"), seed=8, steps=5)
    assert not same(first[0], other[0])


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_and_deepcopy_continue_identically(env_id):
    env = gym.make(env_id, backend="kinematic")
    env.reset(seed=3)
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    action = np.linspace(-0.5, 0.5, env.action_space.shape[0]).astype(np.float32)
    expected = env.step(action)[0]
    for clone in clones:
        assert same(clone.step(action)[0], expected)


def test_vector_envs_run_sync_async_and_subproc():
    for mode in ("sync", "async"):
        # worker processes import nothing: the module-qualified id registers the envs there
        vec = gym.make_vec("mobman.envs:mobman/Reach3R-v0", num_envs=2, vectorization_mode=mode, backend="kinematic")
        observations, _ = vec.reset(seed=0)
        assert observations.shape == (2, 17)
        for _ in range(5):
            observations, rewards, *_ = vec.step(vec.action_space.sample())
        assert np.all(np.isfinite(observations))
        vec.close()
    subproc = SubprocVecEnv([lambda: gym.make("mobman.envs:mobman/Reach3R-v0", backend="kinematic")] * 2)
    subproc.seed(0)
    assert subproc.reset().shape == (2, 17)
    subproc.step(np.zeros((2, 5), dtype=np.float32))
    subproc.close()


def test_registration_needs_no_prior_import():
    code = "import gymnasium as gym; env = gym.make('mobman.envs:mobman/Reach3R-v0'); print(env.unwrapped.robot.name)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "paper_3r"


@pytest.mark.parametrize("env_id", IDS)
def test_info_carries_every_metric_on_reset_and_step(env_id):
    env = gym.make(env_id, backend="kinematic")
    _, info = env.reset(seed=0)
    assert INFO_KEYS <= set(info)
    _, reward, _, _, info = env.step(env.action_space.sample())
    assert INFO_KEYS <= set(info)
    robot = env.unwrapped.robot
    assert info["jpinv_norm"] == pytest.approx(robot.kinematics.jpinv_norm(info["q"]))
    assert info["joint_margin"] == pytest.approx(robot.feasible_set.margin(info["q"]))
    np.testing.assert_allclose(info["ee_pos"], robot.kinematics.end_effector(info["base_pose"], info["q"]))
    assert reward == pytest.approx(info["reward_task"] + info["reward_singularity"] + info["reward_constraint"])


@pytest.mark.parametrize("action", [[0.0] * 4, [0.0] * 6, [math.nan, 0, 0, 0, 0], [0, math.inf, 0, 0, 0], [[0.0] * 5]])
def test_bad_actions_raise_and_leave_the_state_unchanged(action):
    env = gym.make("mobman/Reach3R-v0", backend="kinematic")
    env.reset(seed=1)
    before = env.unwrapped.render_state()
    with pytest.raises(ValueError, match="action"):
        env.unwrapped.step(np.array(action, dtype=float))
    assert env.unwrapped.render_state() == before


@pytest.mark.parametrize("action", ["abc", np.array(["a"] * 5), [0, 0, "x", 0, 0], np.array([0, 0, None, 0, 0])])
def test_actions_that_are_not_numbers_are_refused_by_name(action):
    env = gym.make("mobman/Reach3R-v0", backend="kinematic")
    env.reset(seed=1)
    before = env.unwrapped.render_state()
    with pytest.raises(ValueError, match=r"^action must be 5 numbers, got "):
        env.unwrapped.step(action)
    assert env.unwrapped.render_state() == before
    with pytest.raises(ValueError, match=r"^reset option 'q' must be 3 numbers, got 'abc'$"):
        env.unwrapped.reset(options={"q": "abc"})


def test_out_of_range_actions_are_clipped_to_the_bounds():
    env = MobileManipulatorEnv(backend="kinematic")
    env.reset(seed=0, options={"base_pose": (0, 0, 0), "q": (0.0, 0.5, 0.5), "goal": (5.0, 5.0)})
    _, _, _, _, info = env.step(np.array([10.0, 0, 0, 0, 0]))
    assert info["base_pose"][0] == pytest.approx(env.robot.platform.max_speed * env.dt)


def test_reset_options_set_the_initial_condition_and_bad_ones_are_refused():
    env = MobileManipulatorEnv(backend="kinematic")
    _, info = env.reset(options={"base_pose": (1.0, 2.0, 0.5), "q": (0.1, 0.2, 0.3), "goal": (-1.0, 0.0)})
    np.testing.assert_allclose(info["base_pose"], (1.0, 2.0, 0.5))
    np.testing.assert_allclose(info["q"], (0.1, 0.2, 0.3))
    np.testing.assert_allclose(info["goal"], (-1.0, 0.0))
    with pytest.raises(ValueError, match="'q' must have shape"):
        env.reset(options={"q": (0.1, 0.2)})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"goal": (math.nan, 0.0)})
    with pytest.raises(ValueError, match="unknown keys"):
        env.reset(options={"target": (0.0, 0.0)})


def test_sampled_starts_follow_the_documented_distribution():
    env = MobileManipulatorEnv(backend="kinematic")
    robot = env.robot
    for seed in range(200):
        _, info = env.reset(seed=seed)
        x, y, _ = info["base_pose"]
        assert -1.0 <= x <= 1.0 and -1.0 <= y <= 1.0
        assert info["joint_margin"] >= 0.0
        assert 1.0 <= info["distance"] <= 4.0
        joint = np.array(robot.kinematics.joint_position(*info["base_pose"]))
        assert np.linalg.norm(info["goal"] - joint) >= robot.reach + 0.1


def test_observations_are_fresh_arrays_matching_the_documented_layout():
    env = MobileManipulatorEnv(backend="kinematic")
    observation, info = env.reset(seed=0)
    n = env.robot.n
    np.testing.assert_allclose(observation[4 : 4 + n], info["q"], atol=1e-6)
    np.testing.assert_allclose(observation[6 + n : 8 + n], info["goal"], atol=1e-6)
    observation[:] = 1e6
    again = env.unwrapped._observation()
    assert np.all(np.abs(again) < 1e5)
    assert again is not env.unwrapped._observation()


def test_cost_and_success_and_termination():
    env = MobileManipulatorEnv(backend="kinematic", epsilon=0.1)
    _, info = env.reset(options={"base_pose": (0, 0, 0), "q": (0.0, 2.05, 0.0), "goal": (3.0, 3.0)})
    assert info["cost"] == 1.0  # 2pi/3 - 2.05 < 0.1
    q = (0.0, 1.0, 1.0)
    ee = env.robot.kinematics.end_effector((0, 0, 0), q)
    env.reset(options={"base_pose": (0, 0, 0), "q": q, "goal": tuple(ee)})
    _, _, terminated, truncated, info = env.step(np.zeros(5))
    assert info["is_success"] and terminated and not truncated


def test_time_limit_truncates_at_the_spec_length():
    env = gym.make("mobman/Reach3R-v0", backend="kinematic")
    env.reset(seed=0)
    assert env.spec.max_episode_steps == 600
    for _ in range(600):
        _, _, terminated, truncated, _ = env.step(np.zeros(5, dtype=np.float32))
        assert not terminated
    assert truncated


@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_goal_conditioned_compute_reward_matches_step_rewards(reward_type):
    """HER relabels with compute_reward: it must give each step's reward exactly, batched or one at a time."""
    env = gym.make(
        "mobman/Reach3RGoal-v0", backend="kinematic", singularity_penalty=0.5, constraint_penalty=0.7,
        reward_type=reward_type, success_tolerance=0.5, rho=2.0, epsilon=0.5,
    )  # fmt: skip
    assert not hasattr(gym.make("mobman/Reach3R-v0").unwrapped, "compute_reward")
    observation, _ = env.reset(seed=0)
    env.action_space.seed(0)
    achieved, desired, rewards, infos = [], [], [], []
    for _ in range(200):
        action = env.action_space.sample()
        observation, reward, terminated, truncated, info = env.step(action)
        achieved.append(observation["achieved_goal"])
        desired.append(observation["desired_goal"])
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            observation, _ = env.reset()
    assert any(info["cost"] for info in infos)  # the penalties took part
    batch = env.unwrapped.compute_reward(np.array(achieved), np.array(desired), np.array(infos))
    np.testing.assert_array_equal(batch, rewards)
    for k in range(0, 200, 17):
        assert env.unwrapped.compute_reward(achieved[k], desired[k], infos[k]) == rewards[k]


def test_goal_conditioned_variant_refuses_progress_rewards():
    with pytest.raises(ValueError, match="progress"):
        gym.make("mobman/Reach3RGoal-v0", reward_type="progress")


def test_user_robot_description_goes_through_gym_make():
    robot = presets.paper_3r(link_length=0.6)
    env = gym.make("mobman/Reach3R-v0", robot=robot, backend="kinematic")
    assert env.unwrapped.robot is robot
    assert env.unwrapped.backend == "kinematic"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(dt=0.0), "dt"),
        (dict(dt=True), "dt must be a finite number, got True"),
        (dict(init_margin="0.1"), "init_margin must be a finite number, got '0.1'"),
        (dict(singularity_penalty=-1.0), "singularity_penalty must be >= 0, got -1.0"),
        (dict(robot="hexapod"), "robot"),
        (dict(task="dance"), "task"),
        (dict(backend="mujoco"), "backend"),
        (dict(reward_type="shaped"), "reward_type"),
        (dict(render_mode="ascii"), "render_mode"),
        (dict(success_tolerance=-1.0), "success_tolerance"),
        (dict(goal_distance=(3.0, 1.0)), "goal_distance"),
        (dict(goal_conditioned=True), "GoalConditionedMobileManipulatorEnv"),
        (dict(goal_clearance="None"), "goal_clearance must be a finite number, got 'None'"),
        (dict(terminate_on_violation="false"), "terminate_on_violation must be True or False, got 'false'"),
        (dict(terminate_on_success=0), "terminate_on_success must be True or False, got 0"),
        (dict(goal_conditioned=None), "goal_conditioned must be True or False, got None"),
    ],
)
def test_bad_constructor_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MobileManipulatorEnv(**kwargs)


def test_numpy_scalars_are_accepted_where_numbers_are():
    env = MobileManipulatorEnv(
        dt=np.float32(0.05),
        success_tolerance=np.float64(0.05),
        init_margin=np.int64(0),
        terminate_on_violation=np.bool_(True),
    )
    assert type(env.dt) is float and env.terminate_on_violation is True and env.dt == pytest.approx(0.05)
    env.reset(seed=0)
    env.step(env.action_space.sample())


@pytest.mark.parametrize("env_id", IDS)
def test_every_id_defaults_to_the_pymunk_backend(env_id):
    env = gym.make(env_id)
    assert env.unwrapped.backend == "pymunk"
    assert gym.make(env_id, backend="kinematic").unwrapped.backend == "kinematic"


def test_goal_clearance_none_allows_near_set_points():
    env = MobileManipulatorEnv(backend="kinematic", goal_distance=(0.2, 0.4), goal_clearance=None)
    for seed in range(50):
        _, info = env.reset(seed=seed)
        assert 0.2 <= info["distance"] <= 0.4
    strict = MobileManipulatorEnv(backend="kinematic", goal_distance=(0.2, 0.4))
    with pytest.raises(ValueError, match="goal_distance"):
        for seed in range(50):
            strict.reset(seed=seed)


@pytest.mark.parametrize("env_id", IDS)
def test_pymunk_envs_pickle_and_continue_closely(env_id):
    """Chipmunk's warm-started solver impulses are not part of pymunk's copy, so a clone is close, not exact."""
    env = gym.make(env_id)
    env.reset(seed=0)
    action = np.full(env.action_space.shape, 0.3, dtype=np.float32)
    for _ in range(5):
        env.step(action)
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    expected = env.step(action)[0]
    flat = (lambda o: np.concatenate([o[k] for k in sorted(o)])) if isinstance(expected, dict) else (lambda o: o)
    for clone in clones:
        np.testing.assert_allclose(flat(clone.step(action)[0]), flat(expected), atol=0.02)
