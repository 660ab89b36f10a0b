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
    """The state a model-based policy recovers from one observation."""

    base_pose: np.ndarray  # (3,) x, y, theta
    q: np.ndarray  # (n,)
    ee_pos: np.ndarray  # (2,)
    goal: np.ndarray  # (2,)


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
        vector = np.asarray(observation["observation"], dtype=float)
        goal = np.asarray(observation["desired_goal"], dtype=float)
        expected = goal_conditioned_size(n)
        ee_index = 4 + n
    else:
        vector = np.asarray(observation, dtype=float)
        expected = flat_size(n)
        ee_index = 4 + n
        goal = vector[6 + n : 8 + n]
    if vector.shape != (expected,):
        raise ValueError(f"observation must have shape ({expected},) for n={n} joints, got {vector.shape}")
    theta = math.atan2(vector[3], vector[2])
    base_pose = np.array((vector[0], vector[1], theta))
    return DecodedObservation(base_pose, vector[4 : 4 + n].copy(), vector[ee_index : ee_index + 2].copy(), goal.copy())
