"""The hybrid switched controller of Markdahl & Hu (Section IV), as a scripted policy.

Modes and laws
--------------
e (end effector)
    ``u_q^e = J^dagger (u_e - u_v^e R e1 - u_omega^e S p_em)`` (equation 13),
    so ``p_e' = u_e`` (14) with ``u_e`` a saturated proportional law and
    ``(u_v^e, u_omega^e)`` zero (``platform_law="none"``, the paper's
    Section V) or steering the platform so the arm stays near ``q*``
    (``"track"``).  ``||u_e - ...||`` is capped by a state-dependent bound
    that slows the arm near ``rho`` and ``eps^e`` (see :mod:`.parameters`).
m (manipulator)
    ``q -> q*`` with the end effector still: ``u_v, u_omega`` from equation
    (18) -- with the sign that makes ``p_e' = 0``:
    ``u_v = -<p_em, J u_q> / <R e1, p_em>``, ``u_omega = -<R e2, J u_q> / <R e1, p_em>``
    (the printed (18) lacks the minus sign; a test checks ``p_e' = 0``).
    Under the zero-order hold the inputs are the sampled-data form of (18)
    (:func:`~mobman.controllers.laws.held_platform_inputs`): solved on the
    exact unicycle arc so that ``p_e`` is back in place at the end of every
    period, to round-off on the kinematic backend, rather than ``p_e' = 0``
    only at the sample instants (which drifts by ``O(dt)`` per step).
p (platform)
    the arm frozen in the inertial frame while the platform turns:
    ``u_v = d u_omega``, ``u_q = -u_omega e1``, ``q2..qn`` still (19-22).
t (transition)
    ``u^t = g(s) u^sigma`` for ``s <= Delta tau^t`` and ``g(s) u^varsigma``
    after, ``g(s) = |1 - s / Delta tau^t|`` (23): Lipschitz, ``g(0) = 1``,
    ``g(Delta tau^t) = 0``, ``g(2 Delta tau^t) = 1``.

Switches: only ``e -> t -> m``, ``m -> t -> e``, ``m -> t -> p``,
``p -> t -> m``, with the guards (12), (16), (17) and (21).  Guards (12) and
(17) are predictive: they also test the state one step ahead.

The designed variant (default)
------------------------------
The paper leaves the path of m to ``q*`` and the sense of rotation of p open,
and a literal reading can cycle ``m <-> p`` for ever.  The designed variant
fixes both with one quantity, the bearing ``beta(q)`` of the end effector in
the platform frame, ``b(q) = R^T p_em = d e2 + f(q)|_{theta=0}`` -- a function
of ``q`` alone, with ``<R e1, p_em> = ||b|| cos beta``:

* m drives ``q2..qn`` linearly to ``q*`` and uses ``q1`` to move ``beta``
  monotonically along the short arc to ``beta* = beta(q*)``, at rate
  ``min(bearing_gain |beta - beta*|, bearing_rate)``;
* p turns the platform in the sense that moves ``beta`` toward ``beta*``;
* guards (17) and (21) test the cosine ``|cos beta| = |<R e1, p_em>| / ||p_em||``
  rather than the length, so p ends whatever ``||f||`` is (fixed lengths
  leave p stuck when ``||f|| < delta^p``).

Why it returns to e: the short arc from ``beta`` to ``beta*`` crosses
``cos beta = 0`` at most once.  If it does, m gives way to p at
``|cos beta| = eps^m'``, p keeps turning the same way until
``|cos beta| = delta^p`` on the side of ``beta*`` (it cannot stop earlier,
and it reaches that value before ``beta*`` because ``|cos beta*| > delta^p``
is a checked parameter condition), and from there the remaining arc lies in
the open half circle that holds ``beta*``, on which
``|cos beta| >= min(delta^p, |cos beta*|) > eps^m'``: guard (17) cannot fire
again.  Meanwhile ``q2..qn`` converge exponentially and ``beta -> beta*``, so
``q -> q*`` (``q1`` is fixed by ``beta`` and the shape) and (16) ends m in
finite time.  The linear path of ``q2..qn`` stays in a convex ``F``, and the
distance to ``F^c`` is concave there, so it never drops below its value at the
start of m.  Back in e, ``q`` starts within ``delta^m'`` of ``q*``, whose
neighbourhood is inside the e region: a dwell time follows, and the end
effector advances by a fixed amount per cycle.

Rate bound (designed variant)
-----------------------------
The normalised action ``a = u / U`` is Lipschitz in time with constant

    L_a = 1 / Delta tau^t + L_law = 4 + 2 = 6 /s  (default Delta tau^t = 0.25 s),

so ``|a(t + dt) - a(t)| <= L_a dt = 0.3`` per step at ``dt = 0.05 s``, in
every mode and across switches.  The ramp (23) contributes
``|g(s + dt) - g(s)| |a| <= dt / Delta tau^t``; ``L_law = 2 /s`` bounds the
laws themselves: in e the saturated proportional law and the cap on ``w``
(:mod:`.parameters`); in p a constant turn rate; in m the linear law toward
``q*`` (gain ``joint_gain``) with two shapings of the joint rates that keep
the platform inputs of (18), which divide by ``cos beta``, Lipschitz --
``(cos beta / shaping_cosine)^2`` below ``shaping_cosine`` (so they vanish
continuously where ``cos beta`` crosses 0: m begun inside the p region by
``e -> t -> m`` hands over to p through (17) without a jump) and
``max(min_stretch_factor, stretch_jpinv / ||J^dagger||)`` toward stretched
shapes, where the radial speed of the end effector changes sign within a
step.  ``L_law`` is a sampled bound (tests and
``benchmarks/guarantee_sweep.py`` measure it), not a proof; a smaller ``dt``
or a longer ``Delta tau^t`` lowers the per-step change.

.. warning::
   The guarantees hold for the kinematic model at the env's ``dt``; the
   margin conditions use sampled (not proven) worst-case rates of
   ``||J^dagger||``.  On the physics backend the motors track the commands
   only approximately.

What the controller reads: the observation (platform pose, ``q``, set-point)
and the robot description (kinematics, ``F``, ``q*``, input bounds).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mobman.controllers.base import ScriptedPolicy, scale_to_bounds
from mobman.controllers.laws import (
    body_offset,
    geometry,
    held_platform_inputs,
    resolved_rate,
    task_space_command,
)
from mobman.controllers.parameters import HybridParameters, derive_parameters, estimate_rates
from mobman.envs.robot import RobotDescription, wrap_angle_scalar

MODES = ("e", "m", "p", "t")
E, M, P, T = range(4)
#: Allowed (from, to) pairs through t.
ALLOWED_SWITCHES = frozenset({(E, M), (M, E), (M, P), (P, M)})

# columns of one env's state row
_MODE, _STEPS, _FROM, _TO, _TIME = range(5)


class HybridController(ScriptedPolicy):
    """The switched controller with modes e, m, p, t.

    Parameters
    ----------
    robot:
        Robot description (kinematics, ``F``, ``q*``, input bounds).
    dt:
        Control period of the env [s].
    params:
        A :class:`HybridParameters`; ``None`` derives a consistent set with
        :func:`derive_parameters`.
    **overrides:
        Passed to :func:`derive_parameters` when ``params`` is ``None``.

    The state row of one env is ``[mode, steps in mode, from, to, time]``
    (``from``/``to`` are ``-1`` outside t); see :meth:`describe`.
    """

    STATE_SIZE = 5
    name = "hybrid"

    def __init__(
        self,
        robot: RobotDescription,
        dt: float,
        params: HybridParameters | None = None,
        path_following: bool = False,
        **overrides: Any,
    ) -> None:
        super().__init__(robot, dt, path_following)
        if params is None:
            params = derive_parameters(robot, dt, **overrides)
        elif overrides:
            raise ValueError(f"pass either params or keyword overrides, got both ({sorted(overrides)})")
        else:
            params.validate_for(robot, dt)
        self.params = params
        self.rates = estimate_rates(robot, params)
        self._cap_coefficients = params.cap_coefficients(self.rates, dt)
        self.name = "hybrid" if params.variant == "designed" else "hybrid-paper"
        self.half_steps = params.steps_in_half_transition(dt)
        self.q_star = tuple(robot.q_star)
        self.b_star = body_offset(self.kinematics, robot.q_star)
        self.beta_star = math.atan2(self.b_star[1], self.b_star[0])
        # only free revolute joints wrap: the short way round a limited joint leaves F
        self._wraps = tuple(j.is_revolute and not j.is_limited for j in robot.joints)
        self._m_bearings = ((0.0, 0.0), (0.0, 0.0))  # (b(q), b(q + u_q dt)) of the last m-law, for guard (17)

    # ------------------------------------------------------------ protocol
    def initial_state(self) -> np.ndarray:
        return np.array((E, 0.0, -1.0, -1.0, 0.0))

    def describe_one(self, row) -> dict[str, Any]:
        mode = int(row[_MODE])
        if mode == T:
            source, target = int(row[_FROM]), int(row[_TO])
            law = source if row[_STEPS] < self.half_steps else target
            return {"mode": "t", "task_space": law == E, "transition": (MODES[source], MODES[target])}
        return {"mode": MODES[mode], "task_space": mode == E, "transition": None}

    def control(self, obs, row: np.ndarray, episode_start: bool) -> list[float]:
        base_pose, q, goal = obs.base_pose, obs.q, obs.goal
        geo = geometry(self.kinematics, base_pose, q)
        if episode_start:
            row[:] = self.initial_state()
            row[_MODE] = self._initial_mode(geo, q, goal)
        else:
            row[_TIME] += self.dt
        mode = int(row[_MODE])
        steps = int(row[_STEPS])
        if mode == T:
            source, target = int(row[_FROM]), int(row[_TO])
            if steps >= 2 * self.half_steps:
                mode, steps = target, 0
                row[_MODE], row[_STEPS], row[_FROM], row[_TO] = target, 0, -1, -1
            else:
                law = source if steps < self.half_steps else target
                gain = abs(1.0 - steps / self.half_steps)
                u = self._law(law, geo, q, goal, obs.reference_velocity, gain)
                if self.path_following and law == target:
                    u[-1] = 0.0  # Remark 3: the path parameter moves only in e and the first half of e -> t -> m
                row[_STEPS] = steps + 1
                return u
        # the path parameter (Remark 3) ramps in over Delta tau^t once in e, as the other inputs do in t
        ramp = min(1.0, (steps + 1) / self.half_steps) if self.path_following and mode == E else 1.0
        u = self._law(mode, geo, q, goal, obs.reference_velocity, path_ramp=ramp)
        target = self._guard(mode, geo, q, goal, u)
        if target is not None:
            row[_MODE], row[_STEPS], row[_FROM], row[_TO] = T, 1, mode, target
            return u  # g(0) = 1: the outgoing law still acts in full at the switch
        row[_STEPS] = steps + 1
        return u

    # --------------------------------------------------------------- guards
    def _initial_mode(self, geo, q, goal) -> int:
        if self._leave_e(geo, q, self._law(E, geo, q, goal, None)) is None:
            return E
        return P if self._p_region(q, self.params.eps_m_prime) else M

    def _guard(self, mode: int, geo, q, goal, u: list[float]) -> int | None:
        if mode == E:
            return self._leave_e(geo, q, u)
        if mode == M:
            if self._distance_to_q_star(q) <= self.params.delta_m_prime:  # (16)
                return E
            b, b_next = self._m_bearings  # b(q) and b(q + u_q dt), left by the m-law of this step
            eps = self.params.eps_m_prime
            if self._offset_in_p_region(b, eps) or self._offset_in_p_region(b_next, eps):
                return P  # (17)
            return None
        if mode == P and not self._p_region(q, self.params.delta_p):  # (21)
            return M
        return None

    def _leave_e(self, geo, q, u: list[float]) -> int | None:
        """Guard (12), tested now and one step ahead under the e-law."""
        params = self.params
        if geo.state.jpinv_norm >= params.rho_prime or geo.margin <= params.eps_e_prime:
            return M
        predicted = self._predict(q, u)
        if (
            self.kinematics.jpinv_norm(predicted) >= params.rho_prime
            or self.feasible_set.margin(predicted) <= params.eps_e_prime
        ):
            return M
        return None

    def _p_region(self, q, threshold: float) -> bool:
        """``|<R e1, p_em>| <= threshold`` (paper) or ``|cos beta| <= threshold`` (designed)."""
        return self._offset_in_p_region(body_offset(self.kinematics, q), threshold)

    def _offset_in_p_region(self, b, threshold: float) -> bool:
        bx, by = b
        value = abs(bx) / math.hypot(bx, by) if self.params.relative_thresholds else abs(bx)
        return value <= threshold

    def _distance_to_q_star(self, q) -> float:
        total = 0.0
        for value, target, wraps in zip(q, self.q_star, self._wraps):
            delta = wrap_angle_scalar(float(value) - target) if wraps else float(value) - target
            total += delta * delta
        return math.sqrt(total)

    def _predict(self, q, u: list[float]) -> list[float]:
        # u comes from a law that already scaled it to the bounds
        dt = self.dt
        return [value + dt * rate for value, rate in zip(q, u[2:])]

    # ----------------------------------------------------------------- laws
    def _law(
        self, mode: int, geo, q, goal, reference_velocity, gain: float = 1.0, path_ramp: float = 1.0
    ) -> list[float]:
        """The inputs of ``mode``'s law scaled by the ramp ``gain`` of (23).

        ``path_ramp`` in ``(0, 1]`` scales the path rate of e and its feed-forward.

        The e- and p-laws scale as a whole (they are linear in their inputs);
        the m-law scales its joint rates and solves for the platform inputs
        that hold the end effector over the period at that scale.
        """
        if mode == E:
            u = self._law_e(geo, q, goal, reference_velocity, path_ramp)
            return u if gain == 1.0 else [gain * value for value in u]
        if mode == M:
            u = self._law_m(geo, q, gain)
        else:
            u = self._law_p(geo, q)
            if gain != 1.0:
                u = [gain * value for value in u]
        return u + [0.0] if self.path_following else u  # the path parameter holds in m and p

    def _law_e(self, geo, q, goal, reference_velocity, path_ramp: float = 1.0) -> list[float]:
        params = self.params
        st = geo.state
        if not self.path_following:
            reference_velocity = None
        elif path_ramp != 1.0:
            # the reference moves at path_ramp times its speed: feed forward that much (e' = -gain e still)
            reference_velocity = (path_ramp * reference_velocity[0], path_ramp * reference_velocity[1])
        u_v, u_omega, w, rate = task_space_command(
            geo,
            goal,
            reference_velocity,
            self.b_star,
            params.ee_gain,
            params.ee_speed,
            params.platform_law,
            params.platform_gain,
            params.platform_speed,
            params.w_cap(st.jpinv_norm, geo.margin, self._cap_coefficients),
        )
        extra = [path_ramp * rate] if self.path_following else []
        u_q = resolved_rate(st.jx, st.jy, st.gram_xx, st.gram_xy, st.gram_yy, w)
        if u_q is None:  # singular: only reachable from a start outside the e region
            return [0.0] * (2 + self.n + len(extra))
        return scale_to_bounds([u_v, u_omega, *u_q, *extra], self.bounds)

    def _law_m(self, geo, q, gain: float = 1.0) -> list[float]:
        """Mode m: ``q -> q*`` with the platform inputs that hold ``p_e`` over the period (15, 18).

        ``u_q`` is the linear law (designed: ``q1`` steers the bearing);
        ``(u_v, u_omega)`` come from :func:`held_platform_inputs`, so the end
        effector returns to where it was at the end of every period.  An input
        over its bound shrinks ``u_q`` until the largest reaches its bound
        (:meth:`_hold_end_effector`); the ramp ``gain`` of t then scales the
        bounded ``u_q`` and the platform inputs are solved again.
        """
        params = self.params
        u_q = [0.0] * self.n
        for i in range(self.n):
            delta = float(q[i]) - self.q_star[i]
            if self._wraps[i]:
                delta = wrap_angle_scalar(delta)
            u_q[i] = -params.joint_gain * delta
        if params.variant == "designed":
            u_q[0], b = self._bearing_rate_q1(q, u_q)
            # shaping: (18) divides by cos beta, so the joints slow as (cos beta / c_s)^2 below c_s
            bx, by = b
            squared = bx * bx + by * by
            factor = min(1.0, bx * bx / (squared * params.shaping_cosine**2)) if squared > 0.0 else 0.0
            # and near stretched shapes, where the radial speed of p_e turns fast, as rho' / ||J^dagger||
            jpinv_norm = geo.state.jpinv_norm
            if jpinv_norm > params.stretch_jpinv:
                factor *= max(params.min_stretch_factor, params.stretch_jpinv / jpinv_norm)
            if factor < 1.0:
                u_q = [factor * rate for rate in u_q]
        else:
            b = body_offset(self.kinematics, q)
        u = self._hold_end_effector(q, b, u_q)
        if gain == 1.0:
            return u
        # the ramp of (23) scales the saturated joint rates, so t starts from and ends at the full m-law
        u, ratio = self._held_inputs(q, b, [gain * rate for rate in u[2:]])
        return u if ratio <= 1.0 else self._hold_end_effector(q, b, u[2:])

    def _hold_end_effector(self, q, b, u_q: list[float]) -> list[float]:
        """``[u_v, u_omega, *u_q]`` within the bounds, with ``p_e`` back in place after ``dt``.

        When an input would exceed its bound, ``u_q`` is scaled by the ``lam``
        in ``(0, 1)`` at which the largest ratio ``|u_i| / U_i`` is within 1 % below 1 (a secant
        search: the ratio is nearly linear in ``lam``), so saturation keeps the
        hold exact.
        """
        u, ratio = self._held_inputs(q, b, u_q)
        if ratio <= 1.0:
            return u
        best, best_scale, best_bearings = None, 0.0, self._m_bearings  # the largest scale within the bounds
        previous_scale, previous_ratio = 0.0, 0.0
        scale = 1.0
        for _ in range(6):
            # secant through the last two (scale, ratio) pairs toward ratio = 1
            scale, previous_scale, previous_ratio = (
                scale + (1.0 - ratio) * (scale - previous_scale) / (ratio - previous_ratio),
                scale,
                ratio,
            )
            scale = min(max(scale, 0.0), 1.0)
            u, ratio = self._held_inputs(q, b, [scale * rate for rate in u_q])
            if ratio <= 1.0 and scale > best_scale:
                best, best_scale, best_bearings = u, scale, self._m_bearings
                if ratio >= 0.99:
                    break
            if ratio == previous_ratio:
                break
        if best is None:
            return scale_to_bounds(u, self.bounds)  # not met on the presets: the hold is then approximate
        self._m_bearings = best_bearings
        return best

    def _held_inputs(self, q, b, u_q: list[float]) -> tuple[list[float], float]:
        """``[u_v, u_omega, *u_q]`` from :func:`held_platform_inputs` and the largest ``|u_i| / U_i``."""
        dt = self.dt
        b_next = body_offset(self.kinematics, [value + dt * rate for value, rate in zip(q, u_q)])
        held = held_platform_inputs(b, b_next, dt)
        if held is None:  # abeam of the platform: only reachable from a start in the p region
            self._m_bearings = (b, b)
            return [0.0] * (2 + self.n), 0.0
        self._m_bearings = (b, b_next)
        u = [held[0], held[1], *u_q]
        ratio = 0.0
        for value, bound in zip(u, self.bounds):
            magnitude = abs(value) / bound
            if magnitude > ratio:
                ratio = magnitude
        return u, ratio

    def _bearing_rate_q1(self, q, u_q: list[float]) -> tuple[float, tuple[float, float]]:
        """``(u_q1, b(q))``: ``u_q1`` gives ``beta' = -min(k |beta - beta*|, rate) sgn(beta - beta*)``."""
        params = self.params
        st0 = self.kinematics.evaluate(q, 0.0)  # db/dq = J at theta = 0
        bx, by = st0.fx, st0.fy + self.robot.axle_offset
        squared = bx * bx + by * by
        if squared == 0.0:
            return 0.0, (bx, by)
        gradient = [(bx * jy - by * jx) / squared for jx, jy in zip(st0.jx, st0.jy)]
        error = wrap_angle_scalar(math.atan2(by, bx) - self.beta_star)
        target = -math.copysign(min(params.bearing_gain * abs(error), params.bearing_rate), error)
        rest = sum(g * u for g, u in zip(gradient[1:], u_q[1:]))
        if abs(gradient[0]) < 1e-9:
            return 0.0, (bx, by)
        return (target - rest) / gradient[0], (bx, by)

    def _law_p(self, geo, q) -> list[float]:
        params = self.params
        if params.variant == "designed":
            st0 = self.kinematics.evaluate(q, 0.0)  # f in the platform frame, for b and the slope
            bx, by = body_offset(self.kinematics, q, st0)
            # dbeta/dq1 = <b, f> / ||b||^2 ; beta' = -dbeta/dq1 * u_omega
            slope = bx * st0.fx + by * st0.fy
            error = wrap_angle_scalar(math.atan2(by, bx) - self.beta_star)
            u_omega = params.platform_turn_rate * math.copysign(1.0, error) * math.copysign(1.0, slope)
        else:
            c, s = geo.heading
            lateral = -s * geo.p_em[0] + c * geo.p_em[1]  # <p_em, R e2>
            u_omega = params.platform_turn_rate * abs(lateral)
        u_v = self.robot.axle_offset * u_omega  # sgn(<p_jm, R e2>) ||p_jm|| = d
        u_q = [0.0] * self.n
        u_q[0] = -u_omega
        return scale_to_bounds([u_v, u_omega, *u_q], self.bounds)
