"""Random robot descriptions and configurations for property tests."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from mobman.envs.kinematics import joint_parents
from mobman.envs.robot import Joint, RobotDescription

lengths = st.floats(0.1, 1.5, allow_nan=False, allow_infinity=False)


@st.composite
def robots(draw, max_joints: int = 5, allow_tree: bool = True) -> RobotDescription:
    """A random valid robot: revolute first joint, then revolute/prismatic joints, maybe a tree."""
    n = draw(st.integers(2, max_joints))
    joints = [Joint("revolute", draw(lengths))]
    for i in range(1, n):
        kind = draw(st.sampled_from(["revolute", "prismatic"]))
        parent = None
        mount = None
        if allow_tree and i >= 2 and draw(st.booleans()):
            parent = draw(st.integers(0, i - 1))
            mount = (draw(st.floats(-0.5, 0.5)), draw(st.floats(-0.5, 0.5)))
        if kind == "revolute":
            limit = draw(st.floats(0.5, math.pi))
            joints.append(Joint("revolute", draw(lengths), lower=-limit, upper=limit, parent=parent, mount=mount))
        else:
            upper = draw(st.floats(0.2, 1.0))
            joints.append(Joint("prismatic", draw(lengths), lower=0.0, upper=upper, parent=parent, mount=mount))
    parents = set(joint_parents(joints))
    leaves = [i for i in range(n) if i not in parents]
    weights = np.full(len(leaves), 1.0 / len(leaves))
    tips = tuple(zip(leaves, weights.tolist()))
    axle_offset = draw(st.floats(-0.3, 0.3))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    lower = np.array([-math.pi if j.lower is None else j.lower for j in joints])
    upper = np.array([math.pi if j.upper is None else j.upper for j in joints])
    middle, half = 0.5 * (lower + upper), 0.25 * (upper - lower)
    for _ in range(32):
        q_star = rng.uniform(middle - half, middle + half)
        try:
            robot = RobotDescription(
                joints=tuple(joints), q_star=tuple(q_star), axle_offset=axle_offset, tips=tips, name="random"
            )
        except ValueError:
            continue
        if robot.kinematics.jpinv_norm(q_star) < 50.0:
            return robot
    assume(False)


def configurations(robot: RobotDescription, rng: np.random.Generator, count: int) -> np.ndarray:
    """``count`` configurations drawn from a box a little larger than ``F``; shape ``(count, n)``."""
    lower = np.array([-math.pi if j.lower is None else j.lower - 0.2 for j in robot.joints])
    upper = np.array([math.pi if j.upper is None else j.upper + 0.2 for j in robot.joints])
    return rng.uniform(lower, upper, size=(count, robot.n))
