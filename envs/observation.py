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

Every entry lies inside the declared bounds (:func:`bounds`) for every input
the env accepts: see :data:`WORKSPACE_BOUND` and :data:`EXTENT_BOUND`.

Path following (``task="path"``) appends, after index ``13+n``::

    14+n, 15+n   nominal reference velocity r'(s) * path_speed    m/s
    16+n         progress s / L along the path                    -

and the set-point entries hold the reference point ``r(s)``.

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

#: Half side of the square workspace [m]: the platform's p_m, the set-point and every point of a placed
#: path lie in ``|x|, |y| <= WORKSPACE_BOUND`` (reset options beyond are refused; a platform that drives
#: out truncates the episode with ``info["physics_error"]``).
WORKSPACE_BOUND = 1.0e3

#: Largest distance the arm reaches from p_m (reach + |d| + the prismatic stops' overshoot), the largest
#: sampled set-point distance (``goal_distance``), path start offset and path radius accepted [m].
EXTENT_BOUND = 100.0

#: Largest path speed accepted (the reference velocity entries hold up to it) [m/s].
MAX_PATH_SPEED = 100.0

#: d(q, F^c) is reported within +-MARGIN_CLIP (an arm without limits has d = inf) [rad or m].
MARGIN_CLIP = POSITION_BOUND

# With these, every entry of an observation lies well inside +-POSITION_BOUND: positions within
# WORKSPACE_BOUND, the end effector within WORKSPACE_BOUND + EXTENT_BOUND, and the error p* - p_e in
# either frame within sqrt(2) * (2 * WORKSPACE_BOUND + EXTENT_BOUND) = 2970 m.
assert math.sqrt(2.0) * (2.0 * WORKSPACE_BOUND + EXTENT_BOUND) < POSITION_BOUND
assert MAX_PATH_SPEED < POSITION_BOUND


#: Entries the path-following task appends to the flat observation.
PATH_EXTRA = 3


def flat_size(n: int, path: bool = False) -> int:
    """Length of the flat observation for ``n`` joints (``path``: with the path-following entries)."""
    return 14 + n + (PATH_EXTRA if path else 0)


def goal_conditioned_size(n: int) -> int:
    """Length of the ``observation`` entry of the goal-conditioned Dict."""
    return 8 + n


def goal_conditioned_indices(n: int) -> np.ndarray:
    """Indices of the flat vector kept in the goal-conditioned ``observation``."""
    return np.r_[0 : 6 + n, 12 + n : 14 + n]


def bounds(robot, stop_margin: float, path: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Finite ``(low, high)`` of the flat observation for a robot whose stops sit ``stop_margin`` outside ``F``."""
    n = robot.n
    low = np.full(flat_size(n, path), -POSITION_BOUND)
    high = np.full(flat_size(n, path), POSITION_BOUND)
    if path:
        low[16 + n], high[16 + n] = 0.0, 1.0
    low[2:4], high[2:4] = -1.0, 1.0
    for i, joint in enumerate(robot.joints):
        if joint.is_revolute:
            low[4 + i], high[4 + i] = -math.pi, math.pi
        else:
            low[4 + i], high[4 + i] = joint.lower - stop_margin, joint.upper + stop_margin
    low[12 + n], high[12 + n] = 0.0, JPINV_NORM_CLIP
    return low.astype(np.float32), high.astype(np.float32)


def write_observation(out, x, y, theta, q, ex, ey, gx, gy, jpinv, margin) -> None:
    """Write the flat observation's first ``14 + n`` entries into ``out`` (a list or an array row).

    The one place the layout above is computed: the single env writes a
    list, the vector env (:mod:`mobman.envs.batched`) compiles this same
    function and writes each row of its batch.
    """
    n = len(q)
    c, s = math.cos(theta), math.sin(theta)
    out[0], out[1], out[2], out[3] = x, y, c, s
    for i in range(n):
        out[4 + i] = q[i]
    dx, dy = gx - ex, gy - ey
    out[4 + n], out[5 + n], out[6 + n], out[7 + n] = ex, ey, gx, gy
    out[8 + n], out[9 + n] = dx, dy
    out[10 + n], out[11 + n] = c * dx + s * dy, -s * dx + c * dy
    out[12 + n] = jpinv if jpinv < JPINV_NORM_CLIP else JPINV_NORM_CLIP
    if not -MARGIN_CLIP <= margin <= MARGIN_CLIP:  # inf for an arm without limits
        margin = MARGIN_CLIP if margin > 0.0 else -MARGIN_CLIP
    out[13 + n] = margin


def write_path_entries(out, n: int, tangent_x, tangent_y, path_speed, progress) -> None:
    """Write the path-following entries (``14 + n`` on) into ``out``: ``r'(s) * path_speed`` and ``s / L``."""
    out[14 + n], out[15 + n], out[16 + n] = tangent_x * path_speed, tangent_y * path_speed, progress


class DecodedObservation(NamedTuple):
    """The state a model-based policy recovers from one observation (tuples of floats)."""

    base_pose: tuple[float, float, float]  # x, y, theta [m, m, rad]
    q: tuple[float, ...]  # (n,)
    ee_pos: tuple[float, float]  # [m]
    goal: tuple[float, float]  # set-point or reference point r(s) [m]
    reference_velocity: tuple[float, float] | None = None  # path following: r'(s) * path_speed [m/s]
    progress: float | None = None  # path following: s / L


def not_numbers(observation) -> ValueError:
    """The error for an observation that cannot be read as numbers (raised by :func:`decode` and the policies)."""
    return ValueError(f"observation must be an array of numbers or a goal-conditioned dict, got {observation!r}")


def decode(observation, n: int) -> DecodedObservation:
    """Recover pose, ``q``, end effector and set-point from a flat or Dict observation.

    Parameters
    ----------
    observation:
        A flat observation of shape ``(14 + n,)`` (``(17 + n,)`` when following
        a path) or a goal-conditioned dict.
    n:
        Number of joints.

    Raises
    ------
    ValueError
        For an observation of another shape, or not numbers, or not finite.
    """
    try:
        if isinstance(observation, Mapping):
            vector = np.asarray(observation["observation"], dtype=float).tolist()
            goal = tuple(np.asarray(observation["desired_goal"], dtype=float).tolist())
            expected = goal_conditioned_size(n)
        else:
            vector = np.asarray(observation, dtype=float).tolist()
            expected = flat_size(n, path=len(vector) == flat_size(n, path=True))
            goal = (vector[6 + n], vector[7 + n]) if len(vector) == expected else ()
    except (TypeError, ValueError, KeyError):
        raise not_numbers(observation) from None
    if len(vector) != expected or len(goal) != 2 or not isinstance(vector[0], float):
        raise ValueError(
            f"observation must have shape ({flat_size(n)},) or ({flat_size(n, True)},) for n={n} joints, "
            f"got {np.shape(observation)}"
        )
    if not (all(map(math.isfinite, vector)) and all(map(math.isfinite, goal))):
        raise ValueError(f"observation must be finite, got {vector}")
    theta = math.atan2(vector[3], vector[2])
    if expected == flat_size(n, path=True):
        return DecodedObservation(
            (vector[0], vector[1], theta),
            tuple(vector[4 : 4 + n]),
            (vector[4 + n], vector[5 + n]),
            goal,
            (vector[14 + n], vector[15 + n]),
            vector[16 + n],
        )
    return DecodedObservation(
        (vector[0], vector[1], theta), tuple(vector[4 : 4 + n]), (vector[4 + n], vector[5 + n]), goal
    )
