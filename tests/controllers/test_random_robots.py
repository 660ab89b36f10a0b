"""Every robot that passes validation is driven to the set-point, or refused at once naming q* and what it needs."""

import re

import pytest

import mobman.controllers as controllers
import mobman.envs  # noqa: F401
from mobman.controllers.convergence import random_robot_env
from tests.controllers.rollouts import run

#: What a refusal must say: the q* it refuses, the quantity with its value, and what it needs.
REFUSAL = re.compile(r"q\*=\(.*\).*(d\(q\*, F\^c\)|\|cos beta\(q\*\)\||\|\|J\^dagger\(q\*\)\|\|).*need")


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
