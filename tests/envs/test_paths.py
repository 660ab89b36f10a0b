"""Arc-length paths and the path-following task of the env."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mobman.envs  # noqa: F401
from mobman.envs import paths

PATH_IDS = ["mobman/PathFollow3R-v0", "mobman/PathFollowDualArm-v0"]


@pytest.mark.parametrize(
    ("path", "length"),
    [(paths.line(3.0), 3.0), (paths.circle(1.0), 2 * math.pi), (paths.circle(0.5), math.pi)],
)
def test_arc_length_of_known_shapes(path, length):
    assert path.length == pytest.approx(length, rel=1e-5)


@pytest.mark.parametrize("path", [paths.circle(), paths.figure_eight(), paths.spline([(0, 0), (1, 1), (2, 0), (3, 1)])])
def test_points_are_parametrised_by_arc_length_with_unit_tangents(path):
    stations = np.linspace(0.0, path.length, 200)
    points = np.array([path.point(s) for s in stations])
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    np.testing.assert_allclose(steps, stations[1] - stations[0], rtol=2e-2)
    for s in stations:
        assert math.hypot(*path.tangent(s)) == pytest.approx(1.0)
    np.testing.assert_allclose(path.point(0.0), (0.0, 0.0), atol=1e-12)
    assert path.point(-1.0) == path.point(0.0) and path.point(path.length + 5) == path.point(path.length)


def test_spline_passes_through_its_waypoints():
    waypoints = np.array([(0.0, 0.0), (1.0, 1.0), (2.0, 0.0), (3.0, 1.0)])
    path = paths.spline(waypoints)
    dense = np.array([path.point(s) for s in np.linspace(0, path.length, 4000)])
    for point in waypoints:
        assert np.min(np.linalg.norm(dense - point, axis=1)) < 5e-3


def test_placement_rotates_and_translates():
    path = paths.line(2.0).placed((1.0, 1.0), math.pi / 2)
    np.testing.assert_allclose(path.point(2.0), (1.0, 3.0), atol=1e-12)
    np.testing.assert_allclose(path.tangent(1.0), (0.0, 1.0), atol=1e-12)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: paths.line(-1.0), "length"),
        (lambda: paths.circle(math.nan), "radius"),
        (lambda: paths.spline([(0, 0)]), "waypoints"),
        (lambda: paths.Path(np.zeros((3, 2))), "coincide"),
        (lambda: paths.make_path("spiral"), "path must be one of"),
        (lambda: paths.Path(np.eye(2), closed="no"), "closed must be True or False, got 'no'"),
    ],
)
def test_bad_paths_are_refused(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("env_id", PATH_IDS)
def test_path_ids_pass_the_checker_and_carry_the_path_entries(env_id):
    env = gym.make(env_id, backend="kinematic")
    check_env(env.unwrapped, skip_render_check=True)
    observation, info = env.reset(seed=0)
    n, layout = env.unwrapped.robot.n, env.unwrapped.observation_layout
    assert env.action_space.shape == (3 + n,)
    assert observation.shape == (layout.size,) == (17 + n,)
    assert info["path_progress"] == observation[layout["progress"]][0] == 0.0
    speed = np.linalg.norm(observation[layout["reference_velocity"]])
    assert speed == pytest.approx(env.unwrapped.task.path_speed, rel=1e-5)
    assert "path" in env.unwrapped.render_state()


def test_the_last_action_channel_sets_the_path_rate_and_non_positive_holds():
    env = gym.make("mobman/PathFollow3R-v0", backend="kinematic")
    env.reset(seed=1)
    hold = np.zeros(6, dtype=np.float32)
    hold[-1] = -0.7
    _, _, _, _, info = env.step(hold)
    assert info["path_progress"] == 0.0 and info["path_rate"] == 0.0
    half = np.zeros(6, dtype=np.float32)
    half[-1] = 0.5
    _, reward, _, _, info = env.step(half)
    task = env.unwrapped.task
    advance = 0.5 * task.path_speed * env.unwrapped.dt
    assert info["path_progress"] * task.path.length == pytest.approx(advance)
    assert reward == pytest.approx(advance - task.tracking_weight * info["tracking_error"] * env.unwrapped.dt)


def test_initial_condition_in_info_reproduces_the_episode():
    env = gym.make("mobman/PathFollow3R-v0", backend="kinematic")
    _, info = env.reset(seed=5)
    replay = gym.make("mobman/PathFollow3R-v0", backend="kinematic")
    _, again = replay.reset(options=info["initial_condition"])
    np.testing.assert_allclose(again["goal"], info["goal"])
    np.testing.assert_allclose(again["ee_pos"], info["ee_pos"])
    reach = gym.make("mobman/Reach3R-v0", backend="kinematic")
    _, first = reach.reset(seed=3)
    _, second = gym.make("mobman/Reach3R-v0", backend="kinematic").reset(options=first["initial_condition"])
    np.testing.assert_allclose(second["goal"], first["goal"])
    np.testing.assert_allclose(second["q"], first["q"])


def test_success_needs_the_end_of_the_path():
    env = gym.make("mobman/PathFollow3R-v0", backend="kinematic", path="line", start_offset=0.0)
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.zeros(6, dtype=np.float32))
    assert info["tracking_error"] < 0.05 and not info["is_success"] and not terminated


def test_path_task_refuses_bad_arguments():
    with pytest.raises(ValueError, match="path_speed"):
        gym.make("mobman/PathFollow3R-v0", path_speed=0.0)
    with pytest.raises(ValueError, match="goal_conditioned"):
        gym.make("mobman/PathFollow3R-v0", goal_conditioned=True)
    env = gym.make("mobman/PathFollow3R-v0", backend="kinematic")
    with pytest.raises(ValueError, match="unknown keys"):
        env.reset(options={"goal": (0, 0)})
    with pytest.raises(ValueError, match="path_angle"):
        env.reset(options={"path_angle": math.inf})
