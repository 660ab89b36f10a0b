"""Classical resolved-rate baselines: no switching, same interface and platform inputs.

Each computes ``u_q = J^# w`` with ``w = u_e - u_v R e1 - u_omega S p_em`` --
the right side of equation (13) -- for a different right inverse ``J^#``:

* :class:`PseudoInverseController`: the Moore-Penrose inverse ``J^T (J J^T)^{-1}``
  (what the hybrid controller does in mode e, without ever leaving it);
* :class:`DampedLeastSquaresController`: ``J^T (J J^T + lambda^2 I)^{-1}``
  (Wampler 1986; Nakamura & Hanafusa 1986), with a fixed ``lambda`` or the
  manipulability-adaptive ``lambda^2 = lambda_0^2 (1 - w / w_0)^2`` below
  ``w_0`` (zero above);
* :class:`WeightedLeastNormController`: ``W^{-1} J^T (J W^{-1} J^T)^{-1}``
  with ``W = diag(1 + |dH/dq_i|)`` for joints moving toward a limit and 1
  otherwise (Chan & Dubey 1995), ``H = sum (u - l)^2 / (4 (u - q)(q - l))``
  over box-limited joints.

The end-effector law ``u_e``, the cap on ``||w||`` and the platform inputs are
those of the hybrid controller (:mod:`mobman.controllers.laws`) with the same
parameters, so a comparison isolates what the switching buys.

The laws are kernels over plain numbers and a :class:`ResolvedRateLaws` tuple
(:func:`resolved_rate_control`), which :mod:`mobman.controllers.batched`
compiles for batches of observations.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mobman.controllers.base import ScriptedPolicy, scale_into
from mobman.controllers.laws import PLATFORM_LAWS, body_offset, frame_into, resolved_rate_into, task_space_kernel
from mobman.envs.robot import RobotDescription, check_flag, check_number

#: Right inverses of ``J``: the codes of :attr:`ResolvedRateLaws.inverse`.
PSEUDO_INVERSE, DAMPED_LEAST_SQUARES, WEIGHTED_LEAST_NORM = range(3)

#: Rows of ``n`` numbers :func:`resolved_rate_control` works in.
WORK_ROWS = 10


class ResolvedRateLaws(NamedTuple):
    """Everything a baseline's kernels read, built once per controller.

    Attributes
    ----------
    bounds:
        ``U``, one per input (the path rate last, bound 1, when following a path).
    path_following:
        The inputs end with the path rate.
    axle_offset:
        ``d`` [m].
    b_star:
        ``b(q*)`` [m] (:func:`~mobman.controllers.laws.body_offset`).
    ee_gain, ee_speed, w_max, track, platform_gain, platform_speed:
        The mode-e command (``track``: ``platform_law == "track"``).
    inverse:
        :data:`PSEUDO_INVERSE`, :data:`DAMPED_LEAST_SQUARES` or :data:`WEIGHTED_LEAST_NORM`.
    damping, adaptive, manipulability_threshold:
        Damped least squares: ``lambda`` or ``lambda_0`` [m], adaptive, ``w_0`` [m^2].
    limit_index, limit_lower, limit_upper:
        Weighted least norm: the box-limited joints and their limits.
    """

    bounds: tuple | np.ndarray
    path_following: bool
    axle_offset: float
    b_star: tuple
    ee_gain: float
    ee_speed: float
    w_max: float
    track: bool
    platform_gain: float
    platform_speed: float
    inverse: int
    damping: float
    adaptive: bool
    manipulability_threshold: float
    limit_index: tuple | np.ndarray
    limit_lower: tuple | np.ndarray
    limit_upper: tuple | np.ndarray

    def arrays(self) -> ResolvedRateLaws:
        """The same laws with numpy arrays for the sequences (one compiled signature for every robot)."""
        return self._replace(
            bounds=np.array(self.bounds, dtype=np.float64),
            limit_index=np.array(self.limit_index, dtype=np.int64),
            limit_lower=np.array(self.limit_lower, dtype=np.float64),
            limit_upper=np.array(self.limit_upper, dtype=np.float64),
        )


# ------------------------------------------------------------------ kernels


def adaptive_damping_squared(manipulability: float, damping: float, adaptive: bool, threshold: float) -> float:
    """``lambda^2``: ``damping^2``, or Nakamura's ``damping^2 (1 - w / w_0)^2`` below ``w_0`` if ``adaptive`` [m^2]."""
    if not adaptive:
        return damping * damping
    if manipulability >= threshold:
        return 0.0
    ratio = 1.0 - manipulability / threshold
    return damping * damping * ratio * ratio


def limit_gradient_into(gradient, q, index, lower, upper) -> None:
    """``dH/dq`` into ``gradient`` (one entry per joint); outside the limits it is taken just inside them."""
    for i in range(len(gradient)):
        gradient[i] = 0.0
    for k in range(len(index)):
        i, low, high = index[k], lower[k], upper[k]
        span = high - low
        value = float(q[i])
        edge = low + 1e-6 * span
        value = edge if edge > value else value
        edge = high - 1e-6 * span
        value = edge if edge < value else value
        above, below = high - value, value - low
        gradient[i] = span * span * (2.0 * value - high - low) / (4.0 * (above * above) * (below * below))


def joint_rates_into(
    out, offset: int, q, jx, jy, gram_xx, gram_xy, gram_yy, gram_det, w_x, w_y, laws: ResolvedRateLaws, work
) -> bool:
    """``out[offset + i] = (J^# w)_i`` for the right inverse ``laws.inverse``; false when it is singular.

    ``work``: at least ten rows of ``n`` numbers (rows 7 to 9 are used here).
    """
    if laws.inverse == DAMPED_LEAST_SQUARES:
        damping = adaptive_damping_squared(
            math.sqrt(gram_det), laws.damping, laws.adaptive, laws.manipulability_threshold
        )
        return resolved_rate_into(out, offset, jx, jy, gram_xx + damping, gram_xy, gram_yy + damping, w_x, w_y)
    if not resolved_rate_into(out, offset, jx, jy, gram_xx, gram_xy, gram_yy, w_x, w_y):
        return False
    if laws.inverse != WEIGHTED_LEAST_NORM:
        return True
    gradient, weighted_x, weighted_y = work[7], work[8], work[9]
    limit_gradient_into(gradient, q, laws.limit_index, laws.limit_lower, laws.limit_upper)
    # weight joints whose |dH/dq| grows under the unweighted motion (moving toward a limit)
    weighted_xx = weighted_xy = weighted_yy = 0.0
    for i in range(len(jx)):
        g = gradient[i]
        inverse_weight = 1.0 / (1.0 + abs(g)) if g * out[offset + i] > 0.0 else 1.0
        weighted_x[i] = jx[i] * inverse_weight  # J W^{-1}
        weighted_y[i] = jy[i] * inverse_weight
        weighted_xx += weighted_x[i] * jx[i]  # J W^{-1} J^T
        weighted_xy += weighted_x[i] * jy[i]
        weighted_yy += weighted_y[i] * jy[i]
    return resolved_rate_into(out, offset, weighted_x, weighted_y, weighted_xx, weighted_xy, weighted_yy, w_x, w_y)


def resolved_rate_control(
    x, y, theta, q, goal, feedforward: bool, velocity, geometry, laws: ResolvedRateLaws, u, work
) -> None:
    """A baseline's physical inputs ``[u_v, u_omega, u_q1 .. u_qn(, path rate)]`` into ``u``, within the bounds.

    ``goal``, ``velocity``: the set-point (or reference point) and, when
    ``feedforward``, the path velocity fed forward.  ``work``: :data:`WORK_ROWS`
    rows of ``n`` numbers.
    """
    n = len(q)
    jx, jy = work[5], work[6]
    _, _, c, s, p_em_x, p_em_y, p_e_x, p_e_y, gram_xx, gram_xy, gram_yy, gram_det = frame_into(
        x, y, theta, q, geometry, laws.axle_offset, jx, jy, work
    )
    u_v, u_omega, w_x, w_y, rate, _ = task_space_kernel(
        c, s, p_em_x, p_em_y, (p_e_x, p_e_y), (x, y), goal, feedforward, velocity, laws.b_star,
        laws.ee_gain, laws.ee_speed, laws.track, laws.platform_gain, laws.platform_speed, laws.w_max,
    )  # fmt: skip
    count = len(laws.bounds)
    if not joint_rates_into(u, 2, q, jx, jy, gram_xx, gram_xy, gram_yy, gram_det, w_x, w_y, laws, work):
        for i in range(count):
            u[i] = 0.0
        return
    u[0], u[1] = u_v, u_omega
    if laws.path_following:
        u[2 + n] = rate
    scale_into(u, count, laws.bounds)


# ----------------------------------------------------------------- policies


class ResolvedRateController(ScriptedPolicy):
    """Shared structure of the baselines.

    Parameters
    ----------
    robot, dt:
        Robot description and control period [s].
    ee_gain, ee_speed:
        ``u_e = ee_gain (p* - p_e)`` capped at ``ee_speed`` [1/s, m/s].
    w_max:
        Cap on ``||w||`` [m/s].
    platform_law, platform_gain, platform_speed:
        Platform inputs (see :func:`mobman.controllers.laws.platform_inputs`).
    """

    name = "resolved-rate"
    #: The right inverse of ``J`` (a code of :attr:`ResolvedRateLaws.inverse`).
    INVERSE = PSEUDO_INVERSE

    def __init__(
        self,
        robot: RobotDescription,
        dt: float,
        ee_gain: float = 1.0,
        ee_speed: float = 0.8,
        w_max: float = 1.0,
        platform_law: str = "track",
        platform_gain: float = 1.0,
        platform_speed: float = 0.8,
        path_following: bool = False,
    ) -> None:
        super().__init__(robot, dt, path_following)
        self.ee_gain = check_number("ee_gain", ee_gain)
        self.ee_speed = check_number("ee_speed", ee_speed)
        self.w_max = check_number("w_max", w_max)
        self.platform_gain = check_number("platform_gain", platform_gain)
        self.platform_speed = check_number("platform_speed", platform_speed)
        if platform_law not in PLATFORM_LAWS:
            raise ValueError(f"platform_law must be one of {PLATFORM_LAWS}, got {platform_law!r}")
        self.platform_law = platform_law
        self.b_star = body_offset(self.kinematics, robot.q_star)
        self.damping, self.adaptive, self.manipulability_threshold = 0.0, False, 1.0
        self._work = [[0.0] * self.n for _ in range(WORK_ROWS)]

    @property
    def laws(self) -> ResolvedRateLaws:
        """The :class:`ResolvedRateLaws` of this controller (built once)."""
        laws = self.__dict__.get("_laws")
        if laws is None:
            limited = [
                (i, float(j.lower), float(j.upper))
                for i, j in enumerate(self.robot.joints)
                if j.lower is not None and j.upper is not None  # is_limited, once valid
            ]
            laws = self._laws = ResolvedRateLaws(
                bounds=self.bounds,
                path_following=self.path_following,
                axle_offset=float(self.robot.axle_offset),
                b_star=(float(self.b_star[0]), float(self.b_star[1])),
                ee_gain=self.ee_gain,
                ee_speed=self.ee_speed,
                w_max=self.w_max,
                track=self.platform_law == "track",
                platform_gain=self.platform_gain,
                platform_speed=self.platform_speed,
                inverse=self.INVERSE,
                damping=self.damping,
                adaptive=self.adaptive,
                manipulability_threshold=self.manipulability_threshold,
                limit_index=tuple(i for i, _, _ in limited),
                limit_lower=tuple(lower for _, lower, _ in limited),
                limit_upper=tuple(upper for _, _, upper in limited),
            )
        return laws

    def control(self, obs, row, episode_start: bool) -> list[float]:
        x, y, theta = obs.base_pose
        feedforward = self.path_following and obs.reference_velocity is not None
        velocity = obs.reference_velocity if feedforward else (0.0, 0.0)
        u = [0.0] * len(self.bounds)
        resolved_rate_control(x, y, theta, obs.q, obs.goal, feedforward, velocity, self.kinematics.geometry,
                              self.laws, u, self._work)  # fmt: skip
        return u

    def joint_rates(self, geo, q, w) -> list[float] | None:
        """``J^# w`` at the state of ``geo`` (a :class:`~mobman.controllers.laws.Geometry`), or ``None`` if singular."""
        st = geo.state
        out = [0.0] * self.n
        q = [float(value) for value in q]
        found = joint_rates_into(out, 0, q, st.jx, st.jy, st.gram_xx, st.gram_xy, st.gram_yy, st.gram_det,
                                 float(w[0]), float(w[1]), self.laws, self._work)  # fmt: skip
        return out if found else None


class PseudoInverseController(ResolvedRateController):
    """Plain pseudo-inverse resolved-rate control (equation 13, never switching)."""

    name = "pinv"
    INVERSE = PSEUDO_INVERSE


class DampedLeastSquaresController(ResolvedRateController):
    """Damped least squares, fixed or manipulability-adaptive damping.

    Parameters
    ----------
    damping:
        ``lambda`` (fixed) or ``lambda_0`` (adaptive) [m].
    adaptive:
        Use Nakamura's ``lambda^2 = lambda_0^2 (1 - w / w_0)^2`` for ``w < w_0``.
    manipulability_threshold:
        ``w_0`` [m^2].
    """

    name = "dls"
    INVERSE = DAMPED_LEAST_SQUARES

    def __init__(
        self,
        robot: RobotDescription,
        dt: float,
        damping: float = 0.1,
        adaptive: bool = True,
        manipulability_threshold: float = 0.1,
        **kwargs,
    ) -> None:
        super().__init__(robot, dt, **kwargs)
        self.damping = check_number("damping", damping)
        self.manipulability_threshold = check_number("manipulability_threshold", manipulability_threshold)
        self.adaptive = check_flag("adaptive", adaptive)

    def damping_squared(self, manipulability: float) -> float:
        """``lambda^2`` at manipulability ``w`` [m^2]."""
        return adaptive_damping_squared(manipulability, self.damping, self.adaptive, self.manipulability_threshold)


class WeightedLeastNormController(ResolvedRateController):
    """Chan & Dubey's weighted least-norm joint-limit avoidance."""

    name = "wln"
    INVERSE = WEIGHTED_LEAST_NORM

    def limit_gradient(self, q) -> list[float]:
        """``dH/dq``, shape ``(n,)``; infinite outside the limits is avoided by clamping inside."""
        gradient = [0.0] * self.n
        laws = self.laws
        limit_gradient_into(gradient, q, laws.limit_index, laws.limit_lower, laws.limit_upper)
        return gradient
