"""The renderer: image format, what it draws, headless human mode, video recording and the env checker."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import imageio.v2 as imageio  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.wrappers import RecordVideo  # noqa: E402

import mobman.envs  # noqa: E402
from mobman.envs.presets import get_robot  # noqa: E402
from mobman.envs.rendering import Renderer  # noqa: E402

ENV_IDS = sorted(mobman.envs.ENV_IDS)
BACKENDS = ("kinematic", "pymunk")


def state_of(robot, q=None, base_pose=(0.0, 0.0, 0.0), goal=(1.5, 1.0), **extra):
    q = robot.q_star if q is None else q
    return {
        "base_pose": base_pose,
        "q": q,
        "ee_pos": robot.kinematics.end_effector(base_pose, q),
        "goal": goal,
        "jpinv_norm": robot.kinematics.jpinv_norm(q),
        "joint_margin": robot.feasible_set.margin(q),
        "rho": 5.0,
        "epsilon": 0.1,
        "time": 0.0,
        **extra,
    }


def count_color(image: np.ndarray, color) -> int:
    return int(np.count_nonzero(np.all(image == np.array(color, dtype=np.uint8), axis=-1)))


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("backend", BACKENDS)
def test_rgb_array_is_an_rgb_uint8_image_that_follows_the_robot(env_id, backend):
    env = gym.make(env_id, backend=backend, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == (Renderer.HEIGHT, Renderer.WIDTH, 3) and first.dtype == np.uint8
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 5
    for _ in range(10):
        env.step(np.ones(env.action_space.shape, dtype=np.float32))
    assert np.any(env.render() != first)
    env.close()


def test_set_point_is_drawn_where_it_is():
    robot = get_robot("paper_3r")
    renderer = Renderer(robot)
    with_goal = renderer.render(state_of(robot, goal=(1.5, 1.0)))
    moved = renderer.render(state_of(robot, goal=(-1.5, -1.0)))
    # the ring is centred at the set-point's pixel: the pixels of its colour sit around it
    for image, goal in ((with_goal, (1.5, 1.0)), (moved, (-1.5, -1.0))):
        renderer._set_view(0.0, 0.0, goal)
        px, py = renderer._pixel(*goal)
        rows, cols = np.nonzero(np.all(image == np.array(Renderer.GOAL, dtype=np.uint8), axis=-1))
        assert abs(cols.mean() - px) < 2 and abs(rows.mean() - py) < 2


def test_a_joint_near_its_limit_is_drawn_red():
    robot = get_robot("paper_3r")
    renderer = Renderer(robot)
    inside = renderer.render(state_of(robot))
    near = renderer.render(state_of(robot, q=(0.8, robot.joints[1].upper - 0.05, 0.5)))
    assert count_color(inside, Renderer.JOINT_CLOSE) == 0
    assert count_color(near, Renderer.JOINT_CLOSE) > 20


def test_path_is_drawn_only_when_given():
    robot = get_robot("rpr")
    renderer = Renderer(robot)
    path = np.stack([np.linspace(-1.0, 1.5, 30), 0.8 * np.ones(30)], axis=1)
    assert count_color(renderer.render(state_of(robot)), Renderer.PATH) == 0
    assert count_color(renderer.render(state_of(robot, path=path)), Renderer.PATH) > 50


def test_readout_turns_red_when_thresholds_are_crossed():
    robot = get_robot("paper_3r")
    renderer = Renderer(robot)
    calm = renderer.render(state_of(robot))
    alarmed = renderer.render(state_of(robot, jpinv_norm=50.0, joint_margin=-0.05))
    assert count_color(alarmed[:60], Renderer.WARNING) > count_color(calm[:60], Renderer.WARNING) + 20


def test_human_mode_works_headless_and_returns_none():
    robot = get_robot("dual_arm")
    renderer = Renderer(robot, mode="human", fps=1000)
    assert renderer.render(state_of(robot)) is None
    renderer.close()
    with pytest.raises(ValueError, match="closed"):
        renderer.render(state_of(robot))


@pytest.mark.parametrize(
    "kwargs",
    [{"mode": "ansi"}, {"fps": 0}, {"fps": float("nan")}, {"width": 10}, {"height": 100.5}],
)
def test_bad_renderer_arguments_raise_value_error(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        Renderer(get_robot("paper_3r"), **kwargs)


@pytest.mark.parametrize("bad", [{"q": (0.1, 0.2)}, {"base_pose": (float("nan"), 0.0, 0.0)}, {"path": np.zeros(4)}])
def test_bad_state_raises_value_error(bad):
    robot = get_robot("paper_3r")
    state = state_of(robot)
    state.update(bad)
    with pytest.raises(ValueError):
        Renderer(robot).render(state)


@pytest.mark.parametrize("backend", BACKENDS)
def test_record_video_writes_a_playable_mp4(tmp_path, backend):
    env = RecordVideo(
        gym.make("mobman/Reach3R-v0", backend=backend, render_mode="rgb_array", max_episode_steps=30),
        video_folder=str(tmp_path / "videos"),
        episode_trigger=lambda episode: True,
        disable_logger=True,
    )
    env.reset(seed=0)
    done = False
    while not done:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        done = terminated or truncated
    env.close()
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert videos
    reader = imageio.get_reader(str(videos[0]))
    frames = [frame for frame in reader]
    reader.close()
    assert len(frames) >= 25
    assert frames[0].shape == (Renderer.HEIGHT, Renderer.WIDTH, 3)


@pytest.mark.parametrize("backend", BACKENDS)
def test_env_checker_passes_with_render_modes(backend):
    for render_mode in (None, "rgb_array"):
        env = gym.make("mobman/ReachRPR-v0", backend=backend, render_mode=render_mode)
        check_env(env.unwrapped)
        env.close()
