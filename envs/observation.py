"""Layout of the observation vector, shared by the env, the vector env and every policy that reads it.

The layout is defined once, by :data:`FIELDS` (and :data:`PATH_FIELDS`):
:class:`ObservationLayout` maps each field's name to its slice, and every env
and vector env has one (``env.unwrapped.observation_layout``), so
``obs[..., layout["q"]]`` is the joint vector whatever the robot and task.
Flat ``Box`` observation (float32, length ``14 + n``)::

    index        field            quantity                                         unit
    0, 1         base_position    platform position p_m = (x, y)                   m
    2, 3         heading          cos(theta), sin(theta) of the heading            -
    4 .. 4+n-1   q                joint vector q (revolute entries in (-pi, pi])   rad or m
    4+n, 5+n     ee_pos           end effector p_e                                 m
    6+n, 7+n     goal             set-point p*                                     m
    8+n, 9+n     error            p* - p_e in the inertial frame                   m
    10+n, 11+n   error_platform   p* - p_e in the platform frame (R^T (p* - p_e))  m
    12+n         jpinv_norm       ||J^dagger||, clipped to JPINV_NORM_CLIP         1/m
    13+n         joint_margin     d(q, F^c), signed                                rad or m

Every entry lies inside the declared bounds (:func:`bounds`) for every input
the env accepts: see :data:`WORKSPACE_BOUND` and :data:`EXTENT_BOUND`.

Path following (``task="path"``) appends, after index ``13+n``::

    14+n, 15+n   reference_velocity   nominal reference velocity r'(s) * path_speed    m/s
    16+n         progress             progress s / L along the path                    -

and the set-point entries hold the reference point ``r(s)``.

With ``goal_features=True`` (an env keyword, off by default) the direction and
the log-distance to the set-point follow, after every other field::

    +0, +1       goal_direction            (p* - p_e) / ||p* - p_e||, inertial frame     -
    +2, +3       goal_direction_platform   the same in the platform frame                -
    +4           goal_log_distance         ln(||p* - p_e|| + GOAL_DISTANCE_FLOOR)         ln m

(the unit vectors are 0 where ``p_e = p*``).  The error fields shrink with
the distance, so a network reading them sees the way to the goal fade near
it; these keep it at full scale down to a millimetre.

The goal-conditioned ``Dict`` observation has ``achieved_goal = p_e``,
``desired_goal = p*`` and ``observation`` = the flat vector without the
set-point fields :data:`GOAL_FIELDS` (indices ``6+n .. 11+n``), length ``8 + n``
(``ObservationLayout(n, goal_conditioned=True)``).
"""

from __future__ import annotations

import functools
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

#: Added to ``||p* - p_e||`` before the logarithm of ``goal_log_distance`` [m] (``ln`` of it at the goal).
GOAL_DISTANCE_FLOOR = 1.0e-3

#: d(q, F^c) is reported within +-MARGIN_CLIP (an arm without limits has d = inf) [rad or m].
MARGIN_CLIP = POSITION_BOUND

# With these, every entry of an observation lies well inside +-POSITION_BOUND: positions within
# WORKSPACE_BOUND, the end effector within WORKSPACE_BOUND + EXTENT_BOUND, and the error p* - p_e in
# either frame within sqrt(2) * (2 * WORKSPACE_BOUND + EXTENT_BOUND) = 2970 m.
assert math.sqrt(2.0) * (2.0 * WORKSPACE_BOUND + EXTENT_BOUND) < POSITION_BOUND
assert MAX_PATH_SPEED < POSITION_BOUND


#: The flat observation's fields, in order: name and width (``None``: one entry per joint, ``n``).
#: The one definition of the layout: the slices, the bounds, the kernels' offsets and :func:`decode` follow it.
FIELDS: tuple[tuple[str, int | None], ...] = (
    ("base_position", 2),
    ("heading", 2),
    ("q", None),
    ("ee_pos", 2),
    ("goal", 2),
    ("error", 2),
    ("error_platform", 2),
    ("jpinv_norm", 1),
    ("joint_margin", 1),
)
#: The fields a path-following task appends.
PATH_FIELDS: tuple[tuple[str, int | None], ...] = (("reference_velocity", 2), ("progress", 1))
#: The fields ``goal_features=True`` appends, after the path fields of a path-following task.
GOAL_FEATURE_FIELDS: tuple[tuple[str, int | None], ...] = (
    ("goal_direction", 2),
    ("goal_direction_platform", 2),
    ("goal_log_distance", 1),
)
#: The fields the goal-conditioned ``observation`` entry leaves out (``desired_goal`` holds the set-point).
GOAL_FIELDS = ("goal", "error", "error_platform")


def _flat_slices(n: int, path: bool, goal_features: bool = False) -> dict[str, slice]:
    """Each field's slice of the flat observation for ``n`` joints (with the path fields, the goal features)."""
    slices, at = {}, 0
    for name, width in FIELDS + (PATH_FIELDS if path else ()) + (GOAL_FEATURE_FIELDS if goal_features else ()):
        width = n if width is None else width
        slices[name] = slice(at, at + width)
        at += width
    return slices


# With no joints, the fields after q start at their offsets from n.
_START = {name: field.start for name, field in _flat_slices(0, True).items()}
# The same offsets as plain integers for the kernels (numba reads module integers as constants); the
# fields after q add n.
HEADING_AT, Q_AT = _START["heading"], _START["q"]
EE_AT, GOAL_AT, ERROR_AT, ERROR_PLATFORM_AT = (_START[k] for k in ("ee_pos", "goal", "error", "error_platform"))
JPINV_AT, MARGIN_AT, VELOCITY_AT, PROGRESS_AT = (
    _START[k] for k in ("jpinv_norm", "joint_margin", "reference_velocity", "progress")
)


class ObservationLayout(Mapping):
    """Names to slices of an observation vector: ``observation[..., layout["q"]]`` is the joint vector.

    Parameters
    ----------
    n:
        Number of joints.
    path:
        With the path-following fields (:data:`PATH_FIELDS`).
    goal_conditioned:
        The layout of the goal-conditioned ``Dict``'s ``observation`` entry
        (the flat fields without :data:`GOAL_FIELDS`).
    goal_features:
        With the goal's direction and log-distance (:data:`GOAL_FEATURE_FIELDS`).

    ``layout.size`` is the vector's length; ``layout.flat_indices`` the
    indices of the flat observation each entry comes from.  Every env and
    vector env has one (``env.unwrapped.observation_layout``).
    """

    def __init__(self, n: int, path: bool = False, goal_conditioned: bool = False, goal_features: bool = False) -> None:
        if goal_conditioned and path:
            raise ValueError("path following has no goal-conditioned observation")
        if goal_conditioned and goal_features:
            raise ValueError(
                "goal_features=True cannot be used with goal_conditioned=True: the goal-conditioned observation "
                "leaves everything that depends on the set-point out (HER relabels it)"
            )
        self.n, self.path, self.goal_conditioned = int(n), bool(path), bool(goal_conditioned)
        self.goal_features = bool(goal_features)
        flat = _flat_slices(self.n, self.path, self.goal_features)
        kept = [name for name in flat if not (goal_conditioned and name in GOAL_FIELDS)]
        self.flat_indices = np.concatenate([np.arange(flat[name].start, flat[name].stop) for name in kept])
        self._slices: dict[str, slice] = {}
        at = 0
        for name in kept:
            width = flat[name].stop - flat[name].start
            self._slices[name] = slice(at, at + width)
            at += width
        self.size = at

    def __getitem__(self, name: str) -> slice:
        try:
            return self._slices[name]
        except KeyError:
            raise KeyError(f"the observation has no field {name!r}; it has {list(self._slices)}") from None

    def __iter__(self):
        return iter(self._slices)

    def __len__(self) -> int:
        return len(self._slices)

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={s.start}:{s.stop}" for name, s in self._slices.items())
        return f"ObservationLayout(n={self.n}, size={self.size}: {fields})"


def observation_layout(
    n: int, path: bool = False, goal_conditioned: bool = False, goal_features: bool = False
) -> ObservationLayout:
    """The :class:`ObservationLayout` of ``n`` joints (one shared, read-only instance per combination)."""
    return _shared_layout(int(n), bool(path), bool(goal_conditioned), bool(goal_features))


@functools.lru_cache(maxsize=256)
def _shared_layout(n: int, path: bool, goal_conditioned: bool, goal_features: bool) -> ObservationLayout:
    return ObservationLayout(n, path, goal_conditioned, goal_features)


def flat_size(n: int, path: bool = False, goal_features: bool = False) -> int:
    """Length of the flat observation for ``n`` joints (with the path-following entries, the goal features)."""
    return observation_layout(n, path, goal_features=goal_features).size


def flat_layouts(n: int) -> dict[int, ObservationLayout]:
    """Every flat layout of ``n`` joints by its length: a flat observation's length says which it is.

    Plain ``14 + n``, path following ``17 + n``, with the goal features
    ``19 + n`` and ``22 + n`` (all different for every ``n``).
    """
    layouts = [observation_layout(n, path, goal_features=extra) for extra in (False, True) for path in (False, True)]
    return {layout.size: layout for layout in layouts}


def flat_shapes(n: int) -> str:
    """The flat observation shapes of ``n`` joints, for error messages: ``(17,), (20,), (22,) or (25,)``."""
    shapes = [f"({size},)" for size in flat_layouts(n)]
    return ", ".join(shapes[:-1]) + " or " + shapes[-1]


def goal_conditioned_size(n: int) -> int:
    """Length of the ``observation`` entry of the goal-conditioned Dict."""
    return observation_layout(n, goal_conditioned=True).size


def goal_conditioned_indices(n: int) -> np.ndarray:
    """Indices of the flat vector kept in the goal-conditioned ``observation``."""
    return observation_layout(n, goal_conditioned=True).flat_indices.copy()


def bounds(robot, stop_margin: float, path: bool = False, goal_features: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Finite ``(low, high)`` of the flat observation for a robot whose stops sit ``stop_margin`` outside ``F``."""
    layout = observation_layout(robot.n, path, goal_features=goal_features)
    low = np.full(layout.size, -POSITION_BOUND)
    high = np.full(layout.size, POSITION_BOUND)
    if path:
        low[layout["progress"]], high[layout["progress"]] = 0.0, 1.0
    low[layout["heading"]], high[layout["heading"]] = -1.0, 1.0
    q = layout["q"].start
    for i, joint in enumerate(robot.joints):
        if joint.is_revolute:
            low[q + i], high[q + i] = -math.pi, math.pi
        else:
            low[q + i], high[q + i] = joint.lower - stop_margin, joint.upper + stop_margin
    low[layout["jpinv_norm"]], high[layout["jpinv_norm"]] = 0.0, JPINV_NORM_CLIP
    if goal_features:
        for name in ("goal_direction", "goal_direction_platform"):
            low[layout[name]], high[layout[name]] = -1.0, 1.0
        # the error stays within POSITION_BOUND (see the module's bounds above)
        distance = layout["goal_log_distance"]
        low[distance], high[distance] = math.log(GOAL_DISTANCE_FLOOR), math.log(POSITION_BOUND)
    return low.astype(np.float32), high.astype(np.float32)


def write_observation(out, x, y, theta, q, ex, ey, gx, gy, jpinv, margin) -> None:
    """Write the flat observation's first ``14 + n`` entries into ``out`` (a list or an array row).

    The one place the layout above is computed: the single env writes a
    list, the vector env (:mod:`mobman.envs.batched`) compiles this same
    function and writes each row of its batch.
    """
    n = len(q)
    c, s = math.cos(theta), math.sin(theta)
    out[0], out[1], out[HEADING_AT], out[HEADING_AT + 1] = x, y, c, s
    for i in range(n):
        out[Q_AT + i] = q[i]
    dx, dy = gx - ex, gy - ey
    out[EE_AT + n], out[EE_AT + 1 + n], out[GOAL_AT + n], out[GOAL_AT + 1 + n] = ex, ey, gx, gy
    out[ERROR_AT + n], out[ERROR_AT + 1 + n] = dx, dy
    out[ERROR_PLATFORM_AT + n], out[ERROR_PLATFORM_AT + 1 + n] = c * dx + s * dy, -s * dx + c * dy
    out[JPINV_AT + n] = jpinv if jpinv < JPINV_NORM_CLIP else JPINV_NORM_CLIP
    if not -MARGIN_CLIP <= margin <= MARGIN_CLIP:  # inf for an arm without limits
        margin = MARGIN_CLIP if margin > 0.0 else -MARGIN_CLIP
    out[MARGIN_AT + n] = margin


def write_goal_features(out, at, theta, ex, ey, gx, gy) -> None:
    """Write the goal features (:data:`GOAL_FEATURE_FIELDS`) into ``out`` from index ``at`` on.

    A kernel, as :func:`write_observation` (the vector env compiles it): from
    the same numbers that function reads, so the single and the vector env
    write the same entries.
    """
    dx, dy = gx - ex, gy - ey
    distance = math.sqrt(dx * dx + dy * dy)
    ux, uy = (dx / distance, dy / distance) if distance > 0.0 else (0.0, 0.0)
    c, s = math.cos(theta), math.sin(theta)
    out[at], out[at + 1], out[at + 2], out[at + 3] = ux, uy, c * ux + s * uy, -s * ux + c * uy
    out[at + 4] = math.log(distance + GOAL_DISTANCE_FLOOR)


def write_path_entries(out, n: int, tangent_x, tangent_y, path_speed, progress) -> None:
    """Write the path-following entries (``14 + n`` on) into ``out``: ``r'(s) * path_speed`` and ``s / L``."""
    out[VELOCITY_AT + n], out[VELOCITY_AT + 1 + n] = tangent_x * path_speed, tangent_y * path_speed
    out[PROGRESS_AT + n] = progress


class DecodedObservation(NamedTuple):
    """The state a model-based policy recovers from one observation (tuples of floats)."""

    base_pose: tuple[float, float, float]  # x, y, theta [m, m, rad]
    q: tuple[float, ...]  # (n,)
    ee_pos: tuple[float, float]  # [m]
    goal: tuple[float, float]  # set-point or reference point r(s) [m]
    reference_velocity: tuple[float, float] | None = None  # path following: r'(s) * path_speed [m/s]
    progress: float | None = None  # path following: s / L


def batch_rows(observations, index, copy: bool = False):
    """Rows ``index`` (one row, or an index array) of a batch of flat observations or of a dict of batched entries.

    Each entry is a view for one row unless ``copy``; an index array always copies.
    """
    if isinstance(observations, Mapping):
        return {key: value[index].copy() if copy else value[index] for key, value in observations.items()}
    return observations[index].copy() if copy else observations[index]


def not_numbers(observation) -> ValueError:
    """The error for an observation that cannot be read as numbers (raised by :func:`decode` and the policies)."""
    return ValueError(f"observation must be an array of numbers or a goal-conditioned dict, got {observation!r}")


def decode(observation, n: int) -> DecodedObservation:
    """Recover pose, ``q``, end effector and set-point from a flat or Dict observation.

    Parameters
    ----------
    observation:
        A flat observation of shape ``(14 + n,)`` (``(17 + n,)`` when following
        a path, 5 more with the goal features: :func:`flat_layouts`) or a
        goal-conditioned dict.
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
            layout = observation_layout(n, goal_conditioned=True)
        else:
            vector = np.asarray(observation, dtype=float).tolist()
            layout = flat_layouts(n).get(len(vector), observation_layout(n))
            goal = tuple(vector[layout["goal"]]) if len(vector) == layout.size else ()
    except (TypeError, ValueError, KeyError):
        raise not_numbers(observation) from None
    if len(vector) != layout.size or len(goal) != 2 or not isinstance(vector[0], float):
        raise ValueError(f"observation must have shape {flat_shapes(n)} for n={n} joints, got {np.shape(observation)}")
    if not (all(map(math.isfinite, vector)) and all(map(math.isfinite, goal))):
        raise ValueError(f"observation must be finite, got {vector}")
    cos_theta, sin_theta = vector[layout["heading"]]
    x, y = vector[layout["base_position"]]
    decoded = DecodedObservation(
        (x, y, math.atan2(sin_theta, cos_theta)), tuple(vector[layout["q"]]), tuple(vector[layout["ee_pos"]]), goal
    )
    if layout.path:
        return decoded._replace(
            reference_velocity=tuple(vector[layout["reference_velocity"]]), progress=vector[layout["progress"]][0]
        )
    return decoded
