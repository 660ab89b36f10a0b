"""Every robot that passes validation is driven to the set-point, or refused at once naming q* and what it needs."""

import re

import gymnasium as gym
import numpy as np
import pytest

import mobman.controllers as controllers
import mobman.envs  # noqa: F401
from mobman.controllers.convergence import random_robot
from tests.controllers.rollouts import run

#: What a refusal must say: the q* it refuses, the quantity with its value, and what it needs.
REFUSAL = re.compile(r"q\*=\(.*\).*(d\(q\*, F\^c\)|\|cos beta\(q\*\)\||\|\|J\^dagger\(q\*\)\|\|).*need")


def random_robot_env(seed: int):
    robot = random_robot(np.random.default_rng(seed))
    # set-points within reach + 4 m of the end effector, so a far-reaching arm is not timed out by distance alone
    return gym.make(
        "mobman/Reach3R-v0",
        robot=robot,
        backend="kinematic",
        init_margin=0.1,
        goal_distance=(1.0, robot.reach + 4.0),
        max_episode_steps=1200,
    )


@pytest.mark.parametrize("seed", range(10))
def test_a_random_robot_is_refused_naming_q_star_or_reaches_the_set_point(seed):
    env = random_robot_env(seed)
    try:
        policy = controllers.make("hybrid", env)
    except ValueError as error:
        assert REFUSAL.search(str(error)), str(error)
        return
    for start in range(10):
        record = run(policy, env, seed=start, max_steps=1200)
        assert record.success, f"robot {seed}, start {start}: ended in {record.modes[-1]}"
