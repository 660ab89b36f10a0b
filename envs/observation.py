"""Layout of the flat observation vector, shared by the env and every policy that reads it.

Flat ``Box`` observation (float32, length ``14 + n``)::

    index        quantity                                         unit
    0, 1         platform position p_m = (x, y)                   m
    2, 3         cos(theta), sin(theta) of the heading            -
    4 .. 4+n-1   joint vector q (revolute entries in (-pi, pi])   rad or m
    4+n, 5+n     end effector p_e                                 m
    6+n, 7+n     set-point p*                                     m
    8+n, 9+n     p* - p_e in the inertial frame                   m
    10+n, 11+n   p* - p_e in the platform frame (R^T (p* - p_e))  m
    12+n         ||J^dagger||, clipped to JPINV_NORM_CLIP         1/m
    13+n         d(q, F^c), signed                                rad or m

The goal-conditioned ``Dict`` observation has ``achieved_goal = p_e``,
``desired_goal = p*`` and ``observation`` = the flat vector without the
set-point entries (indices ``6+n .. 11+n``), length ``8 + n``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

#: ||J^dagger|| is reported up to this value in the observation [1/m].
JPINV_NORM_CLIP = 100.0

#: Bound declared for positions in the observation space [m] (30 s at 1 m/s stays far inside).
POSITION_BOUND = 1.0e4


def flat_size(n: int) -> int:
    """Length of the flat observation for ``n`` joints."""
    return 14 + n


def goal_conditioned_size(n: int) -> int:
    """Length of the ``observation`` entry of the goal-conditioned Dict."""
    return 8 + n


def goal_conditioned_indices(n: int) -> np.ndarray:
    """Indices of the flat vector kept in the goal-conditioned ``observation``."""
    return np.r_[0 : 6 + n, 12 + n : 14 + n]


def bounds(robot, stop_margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Finite ``(low, high)`` of the flat observation for a robot whose stops sit ``stop_margin`` outside ``F``."""
    n = robot.n
    low = np.full(flat_size(n), -POSITION_BOUND)
    high = np.full(flat_size(n), POSITION_BOUND)
    low[2:4], high[2:4] = -1.0, 1.0
    for i, joint in enumerate(robot.joints):
        if joint.is_revolute:
            low[4 + i], high[4 + i] = -math.pi, math.pi
        else:
            low[4 + i], high[4 + i] = joint.lower - stop_margin, joint.upper + stop_margin
    low[12 + n], high[12 + n] = 0.0, JPINV_NORM_CLIP
    return low.astype(np.float32), high.astype(np.float32)


class DecodedObservation(NamedTuple):
    """The state a model-based policy recovers from one observation (tuples of floats)."""

    base_pose: tuple[float, float, float]  # x, y, theta [m, m, rad]
    q: tuple[float, ...]  # (n,)
    ee_pos: tuple[float, float]  # [m]
    goal: tuple[float, float]  # [m]


def decode(observation, n: int) -> DecodedObservation:
    """Recover pose, ``q``, end effector and set-point from a flat or Dict observation.

    Parameters
    ----------
    observation:
        A flat observation of shape ``(14 + n,)`` or a goal-conditioned dict.
    n:
        Number of joints.
    """
    if isinstance(observation, Mapping):
        vector = np.asarray(observation["observation"], dtype=float).tolist()
        goal = tuple(np.asarray(observation["desired_goal"], dtype=float).tolist())
        expected = goal_conditioned_size(n)
    else:
        vector = np.asarray(observation, dtype=float).tolist()
        expected = flat_size(n)
        goal = (vector[6 + n], vector[7 + n]) if len(vector) == expected else ()
    if len(vector) != expected or len(goal) != 2 or not isinstance(vector[0], float):
        raise ValueError(f"observation must have shape ({expected},) for n={n} joints, got {np.shape(observation)}")
    theta = math.atan2(vector[3], vector[2])
    return DecodedObservation(
        (vector[0], vector[1], theta), tuple(vector[4 : 4 + n]), (vector[4 + n], vector[5 + n]), goal
    )
