"""The observation layout, defined once (names to slices), read the same by the envs, the vector env and decode."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import mobman.envs  # noqa: F401
from mobman.envs import observation
from mobman.envs.observation import (
    FIELDS,
    GOAL_FEATURE_FIELDS,
    GOAL_FIELDS,
    PATH_FIELDS,
    ObservationLayout,
    decode,
    observation_layout,
)

IDS = sorted(env_id for env_id in gym.registry if env_id.startswith("mobman/"))


@pytest.mark.parametrize("n", [1, 3, 6])
@pytest.mark.parametrize("path", [False, True])
def test_the_fields_tile_the_vector_in_their_order(n, path):
    layout = ObservationLayout(n, path)
    names = [name for name, _ in FIELDS + (PATH_FIELDS if path else ())]
    assert list(layout) == names
    covered = np.concatenate([np.arange(layout[name].start, layout[name].stop) for name in layout])
    np.testing.assert_array_equal(covered, np.arange(layout.size))
    assert layout["q"] == slice(4, 4 + n)
    assert layout.size == observation.flat_size(n, path) == 14 + n + (3 if path else 0)
    np.testing.assert_array_equal(layout.flat_indices, np.arange(layout.size))


def test_the_goal_conditioned_layout_leaves_out_the_goal_fields():
    flat, kept = ObservationLayout(3), ObservationLayout(3, goal_conditioned=True)
    assert list(kept) == [name for name, _ in FIELDS if name not in GOAL_FIELDS]
    for name in kept:  # each kept field comes from the same field of the flat vector
        np.testing.assert_array_equal(kept.flat_indices[kept[name]], np.arange(flat[name].start, flat[name].stop))
    assert kept.size == observation.goal_conditioned_size(3)
    with pytest.raises(KeyError, match="no field 'goal'"):
        kept["goal"]
    with pytest.raises(ValueError, match="no goal-conditioned"):
        ObservationLayout(3, path=True, goal_conditioned=True)


@pytest.mark.parametrize("env_id", IDS)
def test_every_id_writes_its_fields_where_its_layout_says(env_id):
    env = gym.make(env_id, backend="kinematic")
    layout = env.unwrapped.observation_layout
    obs, info = env.reset(seed=3)
    for _ in range(5):
        obs, _, _, _, info = env.step(env.action_space.sample())
    vector = obs["observation"] if isinstance(obs, dict) else obs
    assert vector.shape == (layout.size,)
    x, y, theta = info["base_pose"]
    np.testing.assert_allclose(vector[layout["base_position"]], (x, y), atol=1e-5)
    np.testing.assert_allclose(vector[layout["heading"]], (math.cos(theta), math.sin(theta)), atol=1e-6)
    np.testing.assert_allclose(vector[layout["q"]], info["q"], atol=1e-5)
    np.testing.assert_allclose(vector[layout["ee_pos"]], info["ee_pos"], atol=1e-5)
    np.testing.assert_allclose(vector[layout["jpinv_norm"]], min(info["jpinv_norm"], 100.0), rtol=1e-6)
    np.testing.assert_allclose(vector[layout["joint_margin"]], info["joint_margin"], rtol=1e-6)
    if isinstance(obs, dict):
        np.testing.assert_allclose(obs["desired_goal"], info["goal"], atol=1e-5)
    else:
        np.testing.assert_allclose(vector[layout["goal"]], info["goal"], atol=1e-5)
        np.testing.assert_allclose(vector[layout["error"]], info["goal"] - info["ee_pos"], atol=1e-4)
    if "progress" in layout:
        assert vector[layout["progress"]][0] == pytest.approx(info["path_progress"], rel=1e-6)
    decoded = decode(obs, env.unwrapped.robot.n)
    np.testing.assert_array_equal(decoded.q, vector[layout["q"]].astype(float))
    # the declared bounds follow the same layout: the heading in [-1, 1], q within its stops
    space = env.observation_space["observation"] if isinstance(obs, dict) else env.observation_space
    assert np.all(space.low[layout["heading"]] == -1.0) and np.all(space.high[layout["heading"]] == 1.0)


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/Reach3RGoal-v0", "mobman/PathFollow3R-v0"])
def test_the_vector_env_has_the_single_envs_layout(env_id):
    envs = gym.make_vec(env_id, num_envs=2, backend="kinematic")
    single = gym.make(env_id, backend="kinematic")
    assert envs.unwrapped.observation_layout is single.unwrapped.observation_layout
    assert envs.unwrapped.observation_layout is observation_layout(
        single.unwrapped.robot.n, single.unwrapped.path_following, single.unwrapped.goal_conditioned
    )
    obs, info = envs.reset(seed=0)
    vector = obs["observation"] if isinstance(obs, dict) else obs
    np.testing.assert_allclose(vector[:, envs.unwrapped.observation_layout["q"]], info["q"], atol=1e-5)
    envs.close()


@pytest.mark.parametrize("n", [1, 3, 6])
def test_every_flat_layout_has_its_own_length_so_a_length_names_it(n):
    layouts = observation.flat_layouts(n)
    assert sorted(layouts) == [14 + n, 17 + n, 19 + n, 22 + n]
    for size, layout in layouts.items():
        names = [name for name, _ in FIELDS + (PATH_FIELDS if layout.path else ())]
        names += [name for name, _ in GOAL_FEATURE_FIELDS] if layout.goal_features else []
        assert list(layout) == names and layout.size == size


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/PathFollow3R-v0", "mobman/ReachDualArm-v0"])
def test_goal_features_are_the_unit_error_in_both_frames_and_its_log_distance(env_id):
    plain = gym.make(env_id, backend="kinematic")
    env = gym.make(env_id, backend="kinematic", goal_features=True)
    layout = env.unwrapped.observation_layout
    assert layout.size == plain.unwrapped.observation_layout.size + 5
    obs, _ = env.reset(seed=7)
    reference, _ = plain.reset(seed=7)
    for _ in range(20):
        action = env.action_space.sample()
        np.testing.assert_array_equal(obs[: reference.size], reference)  # the other fields are unchanged
        for name, slice_ in zip(("error", "error_platform"), ("goal_direction", "goal_direction_platform")):
            error = obs[layout[name]].astype(float)
            np.testing.assert_allclose(obs[layout[slice_]], error / np.linalg.norm(error), atol=1e-5)
            assert np.linalg.norm(obs[layout[slice_]]) == pytest.approx(1.0, abs=1e-6)
        distance = np.linalg.norm(obs[layout["error"]].astype(float))
        assert obs[layout["goal_log_distance"]][0] == pytest.approx(math.log(distance + 1e-3), abs=1e-5)
        assert env.observation_space.contains(obs)
        obs, *_ = env.step(action)
        reference, *_ = plain.step(action)
    decoded, same = decode(obs, env.unwrapped.robot.n), decode(reference, env.unwrapped.robot.n)
    assert decoded == same  # what a controller reads from it


@pytest.mark.parametrize("env_id", ["mobman/Reach3R-v0", "mobman/PathFollow3R-v0", "mobman/ReachDualArm-v0"])
def test_goal_features_appended_to_an_observation_without_them_are_those_an_env_with_them_writes(env_id):
    from mobman.envs.batched import append_goal_features

    plain = gym.make(env_id, backend="kinematic")
    env = gym.make(env_id, backend="kinematic", goal_features=True)
    n, path = plain.unwrapped.robot.n, plain.unwrapped.path_following
    obs, _ = env.reset(seed=11)
    reference, _ = plain.reset(seed=11)
    written, appended = [obs], [append_goal_features(reference, n, path)]
    for _ in range(40):
        action = env.action_space.sample()
        obs, *_ = env.step(action)
        reference, *_ = plain.step(action)
        written.append(obs)
        appended.append(append_goal_features(reference, n, path))
    written, appended = np.array(written), np.array(appended)
    assert appended.dtype == np.float32 and appended.shape == written.shape
    np.testing.assert_array_equal(appended[:, : reference.size], written[:, : reference.size])
    np.testing.assert_allclose(appended, written, atol=1e-5)  # float32 rounding of the entries read
    rows = np.array([reference] * 3)
    np.testing.assert_array_equal(append_goal_features(rows, n, path), np.array([appended[-1]] * 3))
    with pytest.raises(ValueError, match=rf"without the goal features have {reference.size} entries, got shape"):
        append_goal_features(written, n, path)  # already with them


def test_goal_features_at_the_goal_give_no_direction_and_the_floor():
    out = [9.0] * 5
    observation.write_goal_features(out, 0, 0.3, 1.0, 2.0, 1.0, 2.0)
    assert out == [0.0, 0.0, 0.0, 0.0, math.log(observation.GOAL_DISTANCE_FLOOR)]


def test_goal_features_are_refused_for_goal_conditioned_observations_and_as_non_flags():
    with pytest.raises(ValueError, match="goal_features=True cannot be used with goal_conditioned=True"):
        gym.make("mobman/Reach3RGoal-v0", goal_features=True)
    with pytest.raises(ValueError, match="goal_features must be True or False, got 'yes'"):
        gym.make("mobman/Reach3R-v0", goal_features="yes")


@pytest.mark.parametrize("goal_conditioned", [False, True])
def test_batch_rows_cuts_flat_and_dict_batches_and_copies_when_asked(goal_conditioned):
    flat = np.arange(12.0).reshape(4, 3)
    batch = {"observation": flat, "desired_goal": flat[:, :2] + 100.0} if goal_conditioned else flat

    def entries(value):
        return list(value.values()) if goal_conditioned else [value]

    view = observation.batch_rows(batch, 2)
    copied = observation.batch_rows(batch, 2, copy=True)
    picked = observation.batch_rows(batch, np.array([3, 1]))
    for whole, one, kept, two in zip(entries(batch), entries(view), entries(copied), entries(picked)):
        np.testing.assert_array_equal(one, whole[2])
        np.testing.assert_array_equal(kept, whole[2])
        np.testing.assert_array_equal(two, whole[[3, 1]])
        assert np.shares_memory(one, whole) and not np.shares_memory(kept, whole)
        assert not np.shares_memory(two, whole)
