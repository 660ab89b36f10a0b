"""Every observation of every accepted input lies in the declared observation space."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.envs import GoalConditionedMobileManipulatorEnv, MobileManipulatorEnv, Platform, RobotDescription
from mobman.envs.mobile_manipulator import MAX_DT, MIN_DT
from mobman.envs.observation import EXTENT_BOUND, MAX_PATH_SPEED, WORKSPACE_BOUND
from tests.envs.strategies import robots

W = WORKSPACE_BOUND
#: A coordinate anywhere in the workspace, its edges drawn often.
coordinates = st.one_of(st.sampled_from([-W, W, 0.0]), st.floats(-W, W))
#: What the rest of the draw is made of: every accepted dt, platform speeds up to fast enough to leave.
dts = st.one_of(st.sampled_from([MIN_DT, MAX_DT]), st.floats(MIN_DT, MAX_DT))


@st.composite
def accepted_robots(draw) -> RobotDescription:
    """A random valid robot, sometimes without joint limits (d(q, F^c) = inf), on a platform of random speed."""
    robot = draw(robots(max_joints=4))
    if draw(st.booleans()):
        free = [
            dataclasses.replace(j, lower=None, upper=None) if j.is_revolute and i > 0 else j
            for i, j in enumerate(robot.joints)
        ]
        robot = dataclasses.replace(robot, joints=tuple(free))
    speed = draw(st.sampled_from([1.0, 20.0, 200.0]))
    return dataclasses.replace(robot, platform=Platform(max_speed=speed, max_turn_rate=draw(st.floats(0.5, 10.0))))


def inside(space, observation) -> bool:
    return space.contains(observation)


def run(env, options, seed: int, steps: int) -> None:
    observation, _ = env.reset(seed=seed, options=options)
    assert inside(env.observation_space, observation), observation
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        action = rng.uniform(-1.5, 1.5, env.action_space.shape)
        observation, _, terminated, truncated, info = env.step(action)
        assert inside(env.observation_space, observation), (observation, info.get("physics_error"))
        if terminated or truncated:
            observation, _ = env.reset(seed=seed + 1)
            assert inside(env.observation_space, observation), observation


@settings(max_examples=40, deadline=None)
@given(
    robot=accepted_robots(),
    dt=dts,
    backend=st.sampled_from(["kinematic", "pymunk"]),
    goal_conditioned=st.booleans(),
    start=st.tuples(coordinates, coordinates, st.floats(-10.0, 10.0)),
    goal=st.tuples(coordinates, coordinates),
    drawn=st.sampled_from(["none", "start", "goal", "all"]),
    goal_distance=st.floats(0.5, EXTENT_BOUND),
    seed=st.integers(0, 1000),
)
def test_reach_observations_lie_in_the_space(
    robot, dt, backend, goal_conditioned, start, goal, drawn, goal_distance, seed
):
    cls = GoalConditionedMobileManipulatorEnv if goal_conditioned else MobileManipulatorEnv
    env = cls(robot=robot, dt=dt, backend=backend, goal_distance=(0.0, goal_distance), goal_clearance=None)
    options = {
        "none": {"base_pose": start, "goal": goal},
        "start": {"goal": goal},
        "goal": {"base_pose": start},
        "all": {},
    }[drawn]
    run(env, options, seed, steps=15)


@settings(max_examples=25, deadline=None)
@given(
    robot=accepted_robots(),
    dt=dts,
    backend=st.sampled_from(["kinematic", "pymunk"]),
    waypoints=st.lists(st.tuples(st.floats(-30.0, 30.0), st.floats(-30.0, 30.0)), min_size=2, max_size=5),
    speed=st.floats(0.01, MAX_PATH_SPEED),
    start=st.tuples(coordinates, coordinates, st.floats(-10.0, 10.0)),
    corner=st.tuples(st.sampled_from([-1.0, 1.0]), st.sampled_from([-1.0, 1.0])),
    angle=st.floats(-math.pi, math.pi),
    seed=st.integers(0, 1000),
)
def test_path_observations_lie_in_the_space(robot, dt, backend, waypoints, speed, start, corner, angle, seed):
    points = np.array(waypoints)
    if np.ptp(points, axis=0).max() < 1e-3:
        points[-1] += 1.0
    env = MobileManipulatorEnv(robot=robot, dt=dt, backend=backend, task="path", path=points, path_speed=speed)
    radius = env.task.radius
    origin = (corner[0] * (W - radius), corner[1] * (W - radius))  # the path touches the workspace's corner
    run(env, {"base_pose": start, "path_origin": origin, "path_angle": angle}, seed, steps=15)
