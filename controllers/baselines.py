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
"""

from __future__ import annotations

from mobman.controllers.base import ScriptedPolicy, scale_to_bounds
from mobman.controllers.laws import PLATFORM_LAWS, body_offset, geometry, resolved_rate, task_space_command
from mobman.envs.robot import RobotDescription, check_flag, check_number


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

    def control(self, obs, row, episode_start: bool) -> list[float]:
        geo = geometry(self.kinematics, obs.base_pose, obs.q)
        u_v, u_omega, w, rate = task_space_command(
            geo,
            obs.goal,
            obs.reference_velocity if self.path_following else None,
            self.b_star,
            self.ee_gain,
            self.ee_speed,
            self.platform_law,
            self.platform_gain,
            self.platform_speed,
            self.w_max,
        )
        u_q = self.joint_rates(geo, obs.q, w)
        extra = [rate] if self.path_following else []
        if u_q is None:
            return [0.0] * (2 + self.n + len(extra))
        return scale_to_bounds([u_v, u_omega, *u_q, *extra], self.bounds)

    def joint_rates(self, geo, q, w) -> list[float] | None:
        raise NotImplementedError


class PseudoInverseController(ResolvedRateController):
    """Plain pseudo-inverse resolved-rate control (equation 13, never switching)."""

    name = "pinv"

    def joint_rates(self, geo, q, w):
        st = geo.state
        return resolved_rate(st.jx, st.jy, st.gram_xx, st.gram_xy, st.gram_yy, w)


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
        if not self.adaptive:
            return self.damping * self.damping
        if manipulability >= self.manipulability_threshold:
            return 0.0
        ratio = 1.0 - manipulability / self.manipulability_threshold
        return self.damping * self.damping * ratio * ratio

    def joint_rates(self, geo, q, w):
        st = geo.state
        damping = self.damping_squared(st.manipulability)
        return resolved_rate(st.jx, st.jy, st.gram_xx + damping, st.gram_xy, st.gram_yy + damping, w)


class WeightedLeastNormController(ResolvedRateController):
    """Chan & Dubey's weighted least-norm joint-limit avoidance."""

    name = "wln"

    def __init__(self, robot: RobotDescription, dt: float, **kwargs) -> None:
        super().__init__(robot, dt, **kwargs)
        self._limits = tuple((i, float(j.lower), float(j.upper)) for i, j in enumerate(robot.joints) if j.is_limited)

    def limit_gradient(self, q) -> list[float]:
        """``dH/dq``, shape ``(n,)``; infinite outside the limits is avoided by clamping inside."""
        gradient = [0.0] * self.n
        for i, lower, upper in self._limits:
            span = upper - lower
            value = min(max(float(q[i]), lower + 1e-6 * span), upper - 1e-6 * span)
            gradient[i] = (
                span * span * (2.0 * value - upper - lower) / (4.0 * (upper - value) ** 2 * (value - lower) ** 2)
            )
        return gradient

    def joint_rates(self, geo, q, w):
        st = geo.state
        plain = resolved_rate(st.jx, st.jy, st.gram_xx, st.gram_xy, st.gram_yy, w)
        if plain is None:
            return None
        gradient = self.limit_gradient(q)
        # weight joints whose |dH/dq| grows under the unweighted motion (moving toward a limit)
        inverse_weight = [1.0 / (1.0 + abs(g)) if g * rate > 0.0 else 1.0 for g, rate in zip(gradient, plain)]
        jx = [a * v for a, v in zip(st.jx, inverse_weight)]  # J W^{-1}
        jy = [a * v for a, v in zip(st.jy, inverse_weight)]
        gram_xx = sum(a * b for a, b in zip(jx, st.jx))  # J W^{-1} J^T
        gram_xy = sum(a * b for a, b in zip(jx, st.jy))
        gram_yy = sum(a * b for a, b in zip(jy, st.jy))
        return resolved_rate(jx, jy, gram_xx, gram_xy, gram_yy, w)
