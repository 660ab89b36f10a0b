"""The native vector env equals N single envs stepped alone, and refuses bad input at its boundary."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv

import mobman.envs  # noqa: F401
from mobman.controllers.convergence import random_robot
from mobman.envs import ENV_IDS
from mobman.envs.robot import Joint, RobotDescription

#: Short episodes and a wide success tolerance, so rows terminate and truncate within a test.
SHORT = {"max_episode_steps": 25, "success_tolerance": 0.6, "goal_distance": (0.3, 1.5), "goal_clearance": None}
PATH_SHORT = {"max_episode_steps": 25, "success_tolerance": 0.6, "path": "line", "path_speed": 5.0}


def kwargs_for(env_id: str, **extra):
    path = ENV_IDS[env_id][1].get("task") == "path"
    return {**(PATH_SHORT if path else SHORT), **extra}


def make_pair(env_id: str, num_envs: int, mode=AutoresetMode.NEXT_STEP, **kwargs):
    native = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    singles = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )
    return native, singles


def assert_same(native, single, where: str) -> None:
    """Equal structure, flags and masks; numbers to 1e-9 (observations to one float32 step)."""
    if isinstance(single, dict):
        assert isinstance(native, dict), where
        assert set(native) == set(single), f"{where}: keys {sorted(set(native) ^ set(single))}"
        for key in single:
            assert_same(native[key], single[key], f"{where}[{key!r}]")
        return
    if isinstance(single, (tuple, list)):
        assert isinstance(native, (tuple, list)) and len(native) == len(single), where
        for k, (a, b) in enumerate(zip(native, single)):
            assert_same(a, b, f"{where}[{k}]")
        return
    if isinstance(single, (str, type(None))):
        assert native == single, where
        return
    single, native = np.asarray(single), np.asarray(native)
    assert native.shape == single.shape, where
    if single.dtype == object:
        for k, (a, b) in enumerate(zip(native.reshape(-1), single.reshape(-1))):
            if b is None:
                assert a is None, f"{where}[{k}]"
            elif isinstance(b, str):
                assert a == b, f"{where}[{k}]"
            else:
                assert_same(a, b, f"{where}[{k}]")
    elif single.dtype == np.bool_:
        assert native.dtype == np.bool_, where
        np.testing.assert_array_equal(native, single, err_msg=where)
    elif single.dtype == np.float32:
        assert native.dtype == np.float32, where
        np.testing.assert_allclose(native, single, rtol=2e-7, atol=1e-6, err_msg=where)
    else:
        np.testing.assert_allclose(native, single, rtol=0, atol=1e-9, err_msg=where)


def run_both(native, singles, seed: int, steps: int, rng: np.random.Generator) -> dict[str, int]:
    """Step both with the same actions; the count of ended episodes by kind."""
    assert_same(native.reset(seed=seed), singles.reset(seed=seed), "reset")
    ended = {"terminated": 0, "truncated": 0}
    for t in range(steps):
        actions = rng.uniform(-1.2, 1.2, native.action_space.shape)
        a, b = native.step(actions), singles.step(actions)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), a, b):
            assert_same(x, y, f"step {t} {name}")
        ended["terminated"] += int(np.sum(b[2]))
        ended["truncated"] += int(np.sum(b[3]))
    return ended


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_every_id_equals_single_envs_over_whole_episodes(env_id, mode):
    native, singles = make_pair(env_id, 3, mode, **kwargs_for(env_id, backend="kinematic"))
    assert isinstance(native.unwrapped if hasattr(native, "unwrapped") else native, VectorEnv)
    ended = run_both(native, singles, seed=11, steps=60, rng=np.random.default_rng(5))
    assert ended["truncated"] > 0  # autoresets were crossed
    native.close()
    singles.close()


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/PathFollow3R-v0"])
def test_goal_features_equal_single_envs_over_whole_episodes(env_id):
    native, singles = make_pair(env_id, 3, **kwargs_for(env_id, backend="kinematic", goal_features=True))
    assert native.single_observation_space == singles.single_observation_space
    assert "goal_log_distance" in native.unwrapped.observation_layout
    ended = run_both(native, singles, seed=4, steps=60, rng=np.random.default_rng(2))
    assert ended["truncated"] > 0
    native.close()
    singles.close()


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/PathFollow3R-v0"])
def test_distances_and_rewards_equal_single_envs_bit_for_bit(env_id):
    """The harness's records (final error, returns) come from these: they must be the same numbers, not close."""
    native, singles = make_pair(env_id, 64, **kwargs_for(env_id, backend="kinematic"))
    rng = np.random.default_rng(9)
    _, info_a = native.reset(seed=3)
    _, info_b = singles.reset(seed=3)
    np.testing.assert_array_equal(info_a["distance"], info_b["distance"])
    for _ in range(150):
        actions = rng.uniform(-1.0, 1.0, native.action_space.shape)
        _, reward_a, _, _, info_a = native.step(actions)
        _, reward_b, _, _, info_b = singles.step(actions)
        np.testing.assert_array_equal(reward_a, reward_b)
        np.testing.assert_array_equal(info_a["distance"], info_b["distance"])
    native.close()
    singles.close()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_robots_equal_single_envs(seed):
    robot = random_robot(np.random.default_rng(100 + seed))
    kwargs = {**SHORT, "robot": robot, "backend": "kinematic", "init_margin": 0.05}
    native, singles = make_pair("mobman/Reach3R-v0", 4, **kwargs)
    run_both(native, singles, seed=seed, steps=55, rng=np.random.default_rng(seed))


def test_a_robot_with_linear_constraints_and_violations_equals_single_envs():
    joints = (
        Joint("revolute", 0.6),
        Joint("revolute", 0.5, lower=-1.5, upper=1.5),
        Joint("prismatic", 0.3, lower=0.0, upper=0.4),
    )
    robot = RobotDescription(joints, q_star=(0.3, 0.8, 0.2), linear_A=((0.0, 1.0, 1.0),), linear_b=(1.6,))
    kwargs = {**SHORT, "robot": robot, "backend": "kinematic", "terminate_on_violation": True}
    native, singles = make_pair("mobman/Reach3R-v0", 3, **kwargs)
    run_both(native, singles, seed=4, steps=50, rng=np.random.default_rng(9))


def test_pymunk_backend_equals_single_envs():
    native, singles = make_pair("mobman/ReachRPR-v0", 2, **kwargs_for("mobman/ReachRPR-v0", backend="pymunk"))
    run_both(native, singles, seed=3, steps=30, rng=np.random.default_rng(1))


def test_a_platform_leaving_the_workspace_truncates_its_row_alone():
    kwargs = {"backend": "kinematic", "max_episode_steps": 50, "dt": 0.5}
    native, singles = make_pair("mobman/Reach3R-v0", 2, **kwargs)
    options = {"base_pose": np.array([[999.9, 0.0, 0.0], [0.0, 0.0, 0.0]])}
    assert_same(native.reset(seed=1, options=options), _reset_each(singles, 1, options), "reset")
    actions = np.zeros((2, 5))
    actions[:, 0] = 1.0
    a, b = native.step(actions), singles.step(actions)
    for name, x, y in zip(("obs", "reward", "terminated", "truncated", "info"), a, b):
        assert_same(x, y, name)
    assert a[3].tolist() == [True, False]
    assert "left the workspace" in a[4]["physics_error"][0]


def _reset_each(singles, seed, options):
    """What the native env's batched options mean: env i reset with row i of each option."""
    results = [
        env.reset(seed=seed + i, options={key: value[i] for key, value in options.items()})
        for i, env in enumerate(singles.envs)
    ]
    observations = np.stack([obs for obs, _ in results])
    infos = {}
    for i, (_, info) in enumerate(results):
        infos = singles._add_info(infos, info, i)
    singles._autoreset_envs[:] = False
    return observations, infos


def test_per_env_seeds_options_and_reset_mask():
    native = gym.make_vec("mobman/Reach3R-v0", num_envs=3, vectorization_mode="vector_entry_point", backend="kinematic")
    single = gym.make("mobman/Reach3R-v0", backend="kinematic")
    obs, _ = native.reset(seed=[7, 8, 9])
    for i, seed in enumerate((7, 8, 9)):
        np.testing.assert_array_equal(obs[i], single.reset(seed=seed)[0])
    again, _ = native.reset(seed=7)  # an int seeds env i with 7 + i
    np.testing.assert_array_equal(again, obs)
    goal = np.array([[1.0, 2.0], [3.0, -1.0], [0.5, 0.5]])
    obs, info = native.reset(seed=0, options={"goal": goal})
    np.testing.assert_allclose(info["goal"], goal)
    before = obs.copy()
    mask = np.array([False, True, False])
    obs, info = native.reset(seed=[None, 5, None], options={"reset_mask": mask})
    np.testing.assert_array_equal(obs[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(obs[1], single.reset(seed=5)[0])
    assert info["_initial_condition"].tolist() == [False, True, False]


def test_render_draws_the_chosen_envs():
    native = gym.make_vec(
        "mobman/Reach3R-v0",
        num_envs=4,
        vectorization_mode="vector_entry_point",
        backend="kinematic",
        render_mode="rgb_array",
        render_envs=[2, 0],
        width=64,
        height=64,
    )
    single = gym.make("mobman/Reach3R-v0", backend="kinematic", render_mode="rgb_array", width=64, height=64)
    native.reset(seed=3)
    frames = native.render()
    assert len(frames) == 2 and frames[0].shape == (64, 64, 3)
    single.reset(seed=5)
    np.testing.assert_array_equal(frames[0], single.render())


def test_generators_round_trip_through_get_attr_and_set_attr():
    native = gym.make_vec("mobman/Reach3R-v0", num_envs=2, vectorization_mode="vector_entry_point", backend="kinematic")
    native.reset(seed=1)
    saved = [np.random.Generator(np.random.PCG64()) for _ in range(2)]
    for target, source in zip(saved, native.get_attr("np_random")):
        target.bit_generator.state = source.bit_generator.state
    first, _ = native.reset()
    native.set_attr("np_random", saved)
    second, _ = native.reset()
    np.testing.assert_array_equal(first, second)
    with pytest.raises(ValueError, match="np_random only"):
        native.set_attr("rho", [1.0, 1.0])


def test_bad_input_is_refused_and_nothing_steps():
    native = gym.make_vec("mobman/Reach3R-v0", num_envs=3, vectorization_mode="vector_entry_point", backend="kinematic")
    with pytest.raises(ResetNeeded):
        native.step(np.zeros((3, 5)))
    obs, _ = native.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 5\)"):
        native.step(np.zeros((2, 5)))
    bad = np.zeros((3, 5))
    bad[1, 2] = np.nan
    bad[2, 0] = np.inf
    with pytest.raises(ValueError, match=r"rows \[1, 2\]"):
        native.step(bad)
    with pytest.raises(ValueError, match="actions must be numbers"):
        native.step([["a"] * 5] * 3)
    with pytest.raises(ValueError, match="leading axis of num_envs=3"):
        native.reset(options={"goal": [1.0, 2.0]})
    with pytest.raises(ValueError, match="unknown keys"):
        native.reset(options={"goal": np.zeros((3, 2)), "speed": np.zeros(3)})
    with pytest.raises(ValueError, match="seed must be"):
        native.reset(seed=[1, 2])
    # nothing above changed the state: a zero action steps from the observation reset returned
    after, *_ = native.step(np.zeros((3, 5)))
    np.testing.assert_allclose(after[:, :4], obs[:, :4], atol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_envs": 0}, "num_envs must be a positive integer"),
        ({"num_envs": 2.5}, "num_envs must be a positive integer"),
        ({"num_envs": True}, "num_envs must be a positive integer"),
        ({"num_envs": 2, "speed": 3}, r"unknown keyword arguments \['speed'\]"),
        ({"num_envs": 2, "render_mode": "human"}, "rgb_array"),
        ({"num_envs": 2, "autoreset_mode": "sometimes"}, "autoreset_mode must be one of"),
        ({"num_envs": 2, "backend": "bullet"}, "backend must be one of"),
        ({"num_envs": 2, "render_envs": [5]}, "render_envs must be indices"),
    ],
)
def test_make_vec_refuses_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make_vec("mobman/Reach3R-v0", vectorization_mode="vector_entry_point", **kwargs)


def test_goal_conditioned_vector_env_relabels_as_the_single_env():
    native = gym.make_vec(
        "mobman/Reach3RGoal-v0", num_envs=2, vectorization_mode="vector_entry_point", backend="kinematic"
    )
    obs, info = native.reset(seed=0)
    reward = native.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
    np.testing.assert_allclose(reward, -np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"], axis=1), rtol=1e-6)


def test_a_reset_that_finds_no_start_changes_nothing():
    # an annulus entirely within the arm's reach leaves no set-point beyond reach + clearance
    native = gym.make_vec("mobman/Reach3R-v0", num_envs=3, vectorization_mode="vector_entry_point", backend="kinematic")
    obs, _ = native.reset(seed=0)
    template = native.unwrapped._template
    before = [g.bit_generator.state for g in native.unwrapped._generators]
    template.task.goal_distance = (0.0, 0.01)
    with pytest.raises(ValueError, match="leaves no set-point"):
        native.reset()
    assert [g.bit_generator.state for g in native.unwrapped._generators] == before
    template.task.goal_distance = (1.0, 4.0)
    after, *_ = native.step(np.zeros((3, 5)))
    np.testing.assert_allclose(after[:, :4], obs[:, :4], atol=1e-6)


@pytest.mark.parametrize("backend", ["kinematic", "pymunk"])
def test_held_rows_stand_still_and_the_others_step_as_without_them(backend):
    kwargs = {**SHORT, "backend": backend}
    held = gym.make_vec("mobman/Reach3R-v0", num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    free = gym.make_vec("mobman/Reach3R-v0", num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    with pytest.raises(ResetNeeded, match="hold"):
        held.unwrapped.hold([0])
    first, _ = held.reset(seed=7)
    free.reset(seed=7)
    with pytest.raises(ValueError, match=r"rows \[3\]"):
        held.unwrapped.hold([1, 3])
    actions = np.random.default_rng(0).uniform(-1.0, 1.0, (40, 3, 5))
    held.unwrapped.hold([1])
    ends = np.zeros(3, dtype=int)
    for k in range(40):  # past the time limit: rows 0 and 2 end and autoreset, row 1 never does
        obs, reward, terminated, truncated, info = held.step(actions[k])
        free_obs, free_reward, free_terminated, free_truncated, free_info = free.step(actions[k])
        np.testing.assert_array_equal(obs[1], first[1])
        assert reward[1] == 0.0 and not terminated[1] and not truncated[1]
        assert not info["_distance"][1] and not info.get("_initial_condition", np.zeros(3, bool))[1]
        for row in (0, 2):
            np.testing.assert_array_equal(obs[row], free_obs[row])
            assert reward[row] == free_reward[row] and truncated[row] == free_truncated[row]
        ends += terminated | truncated
    assert ends[1] == 0 and ends[0] >= 1 and ends[2] >= 1
    # a reset of the row takes it up again
    obs, _ = held.reset(seed=[None, 11, None], options={"reset_mask": np.array([False, True, False])})
    obs, reward, *_ = held.step(np.zeros((3, 5)))
    assert not np.array_equal(obs[1], first[1])
