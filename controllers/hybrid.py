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
    after (23), ``g`` Lipschitz with ``g(0) = 1``, ``g(Delta tau^t) = 0``,
    ``g(2 Delta tau^t) = 1``: ``1 - s / Delta tau^t`` down, and up an eased
    ``y + c (y - y^3) / 2`` of ``y = s / Delta tau^t - 1``
    (:func:`~mobman.controllers.parameters.transition_gain`).  Leaving e, the
    ramp scales the e-law's scale at the switch (see the rate bound below).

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
The normalised action ``a = u / U`` changes by at most ``L_a dt = 0.3`` per
step at ``dt = 0.05 s`` (``L_a = 6 /s``), in every mode and across switches.
Within a mode that is the law's own change; in t, with ``|a| <= 1``,
``|g' a' - g a| <= |g' - g| + g |a' - a|``, so the ramp must step least where
the law it scales moves most:

* the ramp down is linear, ``1 / K = 0.2`` a step (``K = Delta tau^t / dt``),
  as the exposure time of :mod:`.parameters` assumes;
* the ramp up is eased, ``c = RAMP_EASE = 0.6``: steps 0.26, 0.24, 0.21,
  0.17, 0.11 at ``K = 5``, largest from ``g = 0``, where nothing of the law's
  change adds, and smallest into the target mode, where all of it does
  (linear, ``t -> m`` was 0.2 plus the m-law's 0.15);
* leaving e, the output is ``min(s, g s_0) v``: ``v`` the uncapped command,
  ``s`` the e-law's own scale on it (the cap's factor times the bounds'),
  ``s_0`` that scale at the switch.  Near the guards the cap is small and
  ``||w||`` grows against it, so ``s`` can drop by a third in one step; a
  ramp on the e-law's output added that to its own 0.2 (0.36), a ramp on
  ``s_0`` steps by the larger of the two alone.  The residual never exceeds
  the cap at its own state, so the argument of :mod:`.parameters` holds, and
  the path rate keeps the ramp it had in e.

The laws themselves: in e the saturated proportional law and the cap on
``w`` (:mod:`.parameters`); in p a constant turn rate, continued linearly
within ``p_error_width`` of ``beta*`` (half the distance of the nearest
point of the p region, so p itself turns at the full rate, while the ramp
down of ``p -> t -> m``, which can turn past ``beta*``, does not reverse
with a jump); in m the linear law toward ``q*`` (gain ``joint_gain``) with
shapings of the joint rates that keep the platform inputs of (18), which
divide by ``cos beta``, Lipschitz:
``max(min_stretch_factor, stretch_jpinv / ||J^dagger||)`` toward stretched
shapes, where the radial speed of the end effector changes sign within a
step, and ``max(min_fold_factor, ||b|| / (fold_fraction reach))`` on folded
shapes, where ``p_e`` lies near ``p_m`` and the joints turn its bearing
fast, so q1's bearing law, which undoes that, stays Lipschitz (a start in m
with a folded arm); then the rates are brought within the joints' bounds
and scaled by ``(cos beta / shaping_cosine)^2`` below ``shaping_cosine``, so
they vanish continuously where ``cos beta`` crosses 0 (m begun inside the p
region by ``e -> t -> m`` hands over to p through (17) without a jump) and
that factor, whose relative rate ``2 |d cos beta| / |cos beta|`` is large
there, scales bounded rates, never an unbounded law whose size the hold's
saturation hides.  In t toward e while following a path the reference
holds and nothing of its velocity is fed forward, so e begins its
feed-forward ramp from zero.  The bound is sampled (tests and
``benchmarks/guarantee_sweep.py`` measure it), not a proof; a smaller ``dt``
or a longer ``Delta tau^t`` lowers the per-step change.

.. warning::
   The guarantees hold for the kinematic model at the env's ``dt``; the
   margin conditions use sampled (not proven) worst-case rates of
   ``||J^dagger||``.  On the physics backend the motors track the commands
   only approximately.

What the controller reads: the observation (platform pose, ``q``, set-point)
and the robot description (kinematics, ``F``, ``q*``, input bounds).

The laws and guards are kernels over plain numbers and a :class:`HybridLaws`
tuple (:func:`hybrid_control` is one env's step), which
:mod:`mobman.controllers.batched` compiles for batches of observations.
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import Any, NamedTuple

import numpy as np

from mobman.controllers.base import ModeCodes, ScriptedPolicy, bound_factor, scale_into
from mobman.controllers.laws import (
    body_offset,
    body_offset_into,
    body_offset_of,
    frame_into,
    held_inputs,
    joint_margin,
    planar_norm,
    resolved_rate_into,
    task_space_kernel,
)
from mobman.controllers.parameters import (
    HybridParameters,
    derive_parameters,
    estimate_rates,
    residual_cap,
    transition_gain,
)
from mobman.envs.kinematics import jpinv_norm_from_gram, measure
from mobman.envs.robot import RobotDescription, wrap_angle_scalar

MODES = ("e", "m", "p", "t")
E, M, P, T = range(4)
#: Allowed (from, to) pairs through t.
ALLOWED_SWITCHES = frozenset({(E, M), (M, E), (M, P), (P, M)})

# columns of one env's state row
_MODE, _STEPS, _FROM, _TO, _TIME, _SCALE, _RAMP = range(7)

#: Rows of ``n`` numbers the kernels work in: 0-4 the kinematic scratch, 5-6 its Jacobian rows, 7-8 ``J`` at
#: ``theta``, 9-10 ``J`` at ``theta = 0``, 11 ``u_q`` of m, 12 ``q + u_q dt``, 13 scaled ``u_q``.
WORK_ROWS = 14
#: Rows of one input vector the kernels work in: 0 the best hold of m, 1 the e-law of the initial mode.
INPUT_ROWS = 2


class HybridLaws(NamedTuple):
    """Everything the hybrid kernels read, built once per controller from its parameters.

    Attributes
    ----------
    bounds:
        ``U``, one per input (the path rate last, bound 1, when following a path).
    path_following:
        The inputs end with the path rate.
    axle_offset, dt, half_steps:
        ``d`` [m], the control period [s] and ``K = Delta tau^t / dt``.
    q_star, wraps:
        ``q*`` and, per joint, whether its error wraps (free revolute joints).
    b_star, beta_star:
        ``b(q*)`` [m] and its bearing ``beta*`` [rad].
    designed, relative_thresholds:
        The designed variant; guards (17) and (21) on the cosine.
    shaping_cosine_squared:
        ``shaping_cosine^2``.
    fold_radius:
        ``fold_fraction`` times the arm's reach [m].
    p_error_width:
        Designed p: within this distance of ``beta*`` the turn rate falls
        linearly to 0 (:func:`p_error_width`) [rad].
    track:
        ``platform_law == "track"``.
    per_jpinv, per_margin:
        :meth:`HybridParameters.cap_coefficients`.

    The other fields are those of :class:`HybridParameters`.
    """

    bounds: tuple | np.ndarray  # a tuple, or an array once arrays() made one
    path_following: bool
    axle_offset: float
    dt: float
    half_steps: int
    q_star: tuple | np.ndarray
    wraps: tuple | np.ndarray
    b_star: tuple
    beta_star: float
    designed: bool
    relative_thresholds: bool
    rho: float
    rho_prime: float
    eps_e: float
    eps_e_prime: float
    delta_m_prime: float
    eps_m_prime: float
    delta_p: float
    ee_gain: float
    ee_speed: float
    w_max: float
    joint_gain: float
    bearing_gain: float
    bearing_rate: float
    platform_turn_rate: float
    p_error_width: float
    shaping_cosine_squared: float
    min_stretch_factor: float
    stretch_jpinv: float
    fold_radius: float
    min_fold_factor: float
    track: bool
    platform_gain: float
    platform_speed: float
    per_jpinv: float
    per_margin: float

    def arrays(self) -> HybridLaws:
        """The same laws with numpy arrays for the sequences (one compiled signature for every robot)."""
        return self._replace(
            bounds=np.array(self.bounds, dtype=np.float64),
            q_star=np.array(self.q_star, dtype=np.float64),
            wraps=np.array(self.wraps, dtype=np.bool_),
        )


# ------------------------------------------------------------------ kernels


def offset_in_p_region(bx: float, by: float, threshold: float, relative: bool) -> bool:
    """``|b_x| / ||b|| <= threshold`` (``relative``, designed) or ``|b_x| <= threshold`` (paper)."""
    value = abs(bx) / planar_norm(bx, by) if relative else abs(bx)
    return value <= threshold


def p_error_width(beta_star: float, delta_p: float) -> float:
    """Half the smallest ``|beta - beta*|`` over the p region ``|cos beta| <= delta^p`` [rad] (designed p-law)."""
    edge = math.acos(delta_p)
    nearest = min(abs(wrap_angle_scalar(angle - beta_star)) for angle in (edge, -edge, math.pi - edge, edge - math.pi))
    return 0.5 * nearest


def distance_to_q_star(q, q_star, wraps) -> float:
    """``||q - q*||`` with the free revolute joints' errors wrapped [rad or m]."""
    total = 0.0
    for i in range(len(q_star)):
        delta = q[i] - q_star[i]
        if wraps[i]:
            delta = wrap_angle_scalar(delta)
        total += delta * delta
    return math.sqrt(total)


def hybrid_law_e(
    u, x, y, q, frame, jpinv_norm, margin, goal, feedforward, velocity, path_ramp, scale_limit, laws, jx, jy
) -> float:  # fmt: skip
    """Mode e (13, 14) into ``u``: the task-space command under the state-dependent cap, within the bounds.

    ``path_ramp`` in ``[0, 1]`` scales the path rate and its feed-forward.
    The command is the uncapped, unbounded one times a scale in ``[0, 1]``
    (the cap's factor times the bounds'); a scale above ``scale_limit`` is
    lowered to it.  Returns the scale before that limit.
    """
    _, _, c, s, p_em_x, p_em_y, p_e_x, p_e_y, gram_xx, gram_xy, gram_yy, _ = frame
    if feedforward and path_ramp != 1.0:
        # the reference moves at path_ramp times its speed: feed forward that much (e' = -gain e still)
        velocity = (path_ramp * velocity[0], path_ramp * velocity[1])
    cap = residual_cap(jpinv_norm, margin, laws.w_max, laws.rho, laws.eps_e, laws.per_jpinv, laws.per_margin)
    u_v, u_omega, w_x, w_y, rate, factor = task_space_kernel(
        c, s, p_em_x, p_em_y, (p_e_x, p_e_y), (x, y), goal, feedforward, velocity, laws.b_star,
        laws.ee_gain, laws.ee_speed, laws.track, laws.platform_gain, laws.platform_speed, cap,
    )  # fmt: skip
    count = len(laws.bounds)
    if not resolved_rate_into(u, 2, jx, jy, gram_xx, gram_xy, gram_yy, w_x, w_y):
        for i in range(count):  # singular: only reachable from a start outside the e region
            u[i] = 0.0
        return 0.0
    u[0], u[1] = u_v, u_omega
    if laws.path_following:
        u[2 + len(q)] = path_ramp * rate
    within = bound_factor(u, count, laws.bounds)
    scale = factor * within
    if scale > scale_limit:
        within *= scale_limit / scale
    if within < 1.0:
        for i in range(count):
            u[i] = within * u[i]
    return scale


def bearing_rate_q1(q, u_q, laws, geometry, work) -> tuple[float, float, float]:
    """``(u_q1, b_x, b_y)``: ``u_q1`` gives ``beta' = -min(k |beta - beta*|, rate) sgn(beta - beta*)``."""
    jx0, jy0 = work[9], work[10]  # db/dq = J at theta = 0
    bx, by = body_offset_into(q, geometry, laws.axle_offset, jx0, jy0, work)
    squared = bx * bx + by * by
    if squared == 0.0:
        return 0.0, bx, by
    error = wrap_angle_scalar(math.atan2(by, bx) - laws.beta_star)
    turn = laws.bearing_gain * abs(error)
    target = -math.copysign(laws.bearing_rate if laws.bearing_rate < turn else turn, error)
    rest = 0.0
    for i in range(1, len(laws.q_star)):
        rest += (bx * jy0[i] - by * jx0[i]) / squared * u_q[i]
    gradient = (bx * jy0[0] - by * jx0[0]) / squared
    if abs(gradient) < 1e-9:
        return 0.0, bx, by
    return (target - rest) / gradient, bx, by


def held_into(u, q, bx, by, u_q, laws, geometry, work) -> tuple[float, float, float]:
    """``u = [u_v, u_omega, *u_q]`` from :func:`~mobman.controllers.laws.held_inputs`.

    Returns ``(largest |u_i| / U_i, b(q + u_q dt))``.
    """
    n = len(laws.q_star)
    q_next = work[12]
    for i in range(n):
        q_next[i] = q[i] + laws.dt * u_q[i]
    nx, ny = body_offset_of(q_next, geometry, laws.axle_offset, work)
    found, u_v, u_omega = held_inputs(bx, by, nx, ny, laws.dt)
    if not found:  # abeam of the platform: only reachable from a start in the p region
        for i in range(2 + n):
            u[i] = 0.0
        return 0.0, bx, by
    u[0], u[1] = u_v, u_omega
    for i in range(n):
        u[2 + i] = u_q[i]
    ratio = 0.0
    for i in range(2 + n):
        magnitude = abs(u[i]) / laws.bounds[i]
        if magnitude > ratio:
            ratio = magnitude
    return ratio, nx, ny


def hold_end_effector(u, q, bx, by, u_q, laws, geometry, work, inputs) -> tuple[float, float, float, float]:
    """``u = [u_v, u_omega, *u_q]`` within the bounds, with ``p_e`` back in place after ``dt``; ``(b, b_next)``.

    When an input would exceed its bound, ``u_q`` is scaled by the ``lam``
    in ``(0, 1)`` at which the largest ratio ``|u_i| / U_i`` is within 1 % below 1 (a secant
    search: the ratio is nearly linear in ``lam``), so saturation keeps the
    hold exact.
    """
    ratio, nx, ny = held_into(u, q, bx, by, u_q, laws, geometry, work)
    if ratio <= 1.0:
        return bx, by, nx, ny
    n = len(laws.q_star)
    scaled, best = work[13], inputs[0]
    found, best_scale, best_x, best_y = False, 0.0, nx, ny  # the largest scale within the bounds
    previous_scale, previous_ratio = 0.0, 0.0
    scale = 1.0
    for _ in range(6):
        # secant through the last two (scale, ratio) pairs toward ratio = 1
        scale, previous_scale, previous_ratio = (
            scale + (1.0 - ratio) * (scale - previous_scale) / (ratio - previous_ratio),
            scale,
            ratio,
        )
        scale = 0.0 if 0.0 > scale else scale
        scale = 1.0 if 1.0 < scale else scale
        for i in range(n):
            scaled[i] = scale * u_q[i]
        ratio, nx, ny = held_into(u, q, bx, by, scaled, laws, geometry, work)
        if ratio <= 1.0 and scale > best_scale:
            found, best_scale, best_x, best_y = True, scale, nx, ny
            for i in range(2 + n):
                best[i] = u[i]
            if ratio >= 0.99:
                break
        if ratio == previous_ratio:
            break
    if not found:
        scale_into(u, 2 + n, laws.bounds)  # not met on the presets: the hold is then approximate
        return bx, by, nx, ny
    for i in range(2 + n):
        u[i] = best[i]
    return bx, by, best_x, best_y


def hybrid_law_m(u, q, jpinv_norm, gain, laws, geometry, work, inputs) -> tuple[float, float, float, float]:
    """Mode m into ``u[:2 + n]``: ``q -> q*`` with the platform inputs that hold ``p_e`` over the period (15, 18).

    ``u_q`` is the linear law (designed: ``q1`` steers the bearing);
    ``(u_v, u_omega)`` come from :func:`~mobman.controllers.laws.held_inputs`, so the end
    effector returns to where it was at the end of every period.  An input
    over its bound shrinks ``u_q`` until the largest reaches its bound
    (:func:`hold_end_effector`); the ramp ``gain`` of t then scales the
    bounded ``u_q`` and the platform inputs are solved again.  Returns
    ``(b(q), b(q + u_q dt))`` for guard (17).
    """
    n = len(laws.q_star)
    u_q = work[11]
    for i in range(n):
        delta = q[i] - laws.q_star[i]
        if laws.wraps[i]:
            delta = wrap_angle_scalar(delta)
        u_q[i] = -laws.joint_gain * delta
    if laws.designed:
        u_q[0], bx, by = bearing_rate_q1(q, u_q, laws, geometry, work)
        squared = bx * bx + by * by
        # near stretched shapes, where the radial speed of p_e turns fast, the joints slow as rho' / ||J^dagger||
        factor = 1.0
        if jpinv_norm > laws.stretch_jpinv:
            stretch = laws.stretch_jpinv / jpinv_norm
            factor = stretch if stretch > laws.min_stretch_factor else laws.min_stretch_factor
        # and on folded shapes (p_e near p_m), whose bearing the joints turn fast, as ||b|| / fold_radius
        fold = math.sqrt(squared) / laws.fold_radius
        if fold < 1.0:
            factor *= fold if fold > laws.min_fold_factor else laws.min_fold_factor
        # then within the joints' bounds, so that the shaping below scales rates no larger than the bounds:
        # an unbounded law shaped by (cos beta / c_s)^2 changes at that factor's relative rate, large near
        # cos beta = 0, and the hold's saturation hides it only while it saturates (RPR: u_v 0.89 -> 0.58)
        largest = 0.0
        for i in range(n):
            ratio = abs(factor * u_q[i]) / laws.bounds[2 + i]
            largest = ratio if ratio > largest else largest
        if largest > 1.0:
            factor /= largest
        # shaping: (18) divides by cos beta, so the joints slow as (cos beta / c_s)^2 below c_s
        if squared > 0.0:
            shaping = bx * bx / (squared * laws.shaping_cosine_squared)
            factor *= shaping if shaping < 1.0 else 1.0
        else:
            factor = 0.0
        if factor < 1.0:
            for i in range(n):
                u_q[i] = factor * u_q[i]
    else:
        bx, by = body_offset_into(q, geometry, laws.axle_offset, work[9], work[10], work)
    bearings = hold_end_effector(u, q, bx, by, u_q, laws, geometry, work, inputs)
    if gain == 1.0:
        return bearings
    # the ramp of (23) scales the saturated joint rates, so t starts from and ends at the full m-law
    for i in range(n):
        u_q[i] = gain * u[2 + i]
    ratio, nx, ny = held_into(u, q, bx, by, u_q, laws, geometry, work)
    if ratio <= 1.0:
        return bx, by, nx, ny
    return hold_end_effector(u, q, bx, by, u_q, laws, geometry, work, inputs)


def hybrid_law_p(u, q, c, s, p_em_x, p_em_y, laws, geometry, work) -> None:
    """Mode p (19-22) into ``u[:2 + n]``: the platform turns under the arm, frozen in the inertial frame."""
    n = len(laws.q_star)
    if laws.designed:
        fx, fy, _ = measure(q, 0.0, geometry, work)  # f in the platform frame
        bx, by = fx, laws.axle_offset + fy  # b(q) = d e2 + f
        # dbeta/dq1 = <b, f> / ||b||^2 ; beta' = -dbeta/dq1 * u_omega
        slope = bx * fx + by * fy
        error = wrap_angle_scalar(math.atan2(by, bx) - laws.beta_star)
        # sgn(error), continued linearly within p_error_width of beta*: p itself never comes that close (the
        # whole p region lies at least twice as far), but the ramp-down of p -> t -> m may turn past beta*
        turn = error / laws.p_error_width
        turn = 1.0 if turn > 1.0 else (-1.0 if turn < -1.0 else turn)
        u_omega = laws.platform_turn_rate * turn * math.copysign(1.0, slope)
    else:
        lateral = -s * p_em_x + c * p_em_y  # <p_em, R e2>
        u_omega = laws.platform_turn_rate * abs(lateral)
    u[0] = laws.axle_offset * u_omega  # sgn(<p_jm, R e2>) ||p_jm|| = d
    u[1] = u_omega
    for i in range(n):
        u[2 + i] = 0.0
    u[2] = -u_omega
    scale_into(u, 2 + n, laws.bounds)


def hybrid_law(
    mode, u, x, y, q, frame, jpinv_norm, margin, goal, feedforward, velocity, gain, path_ramp, scale_limit,
    laws, geometry, work, inputs,
) -> tuple[float, float, float, float, float]:  # fmt: skip
    """The inputs of ``mode``'s law into ``u``, scaled by the ramp ``gain`` of (23).

    Returns ``(b, b_next)`` of m and the e-law's own scale (:func:`hybrid_law_e`), 1 in m and p.
    The e- and p-laws scale as a whole (they are linear in their inputs);
    the m-law scales its joint rates and solves for the platform inputs
    that hold the end effector over the period at that scale.
    """
    if mode == E:
        scale = hybrid_law_e(u, x, y, q, frame, jpinv_norm, margin, goal, feedforward, velocity, path_ramp,
                             scale_limit, laws, work[7], work[8])  # fmt: skip
        if gain != 1.0:
            for i in range(len(laws.bounds)):
                u[i] = gain * u[i]
        return 0.0, 0.0, 0.0, 0.0, scale
    bx, by, nx, ny = 0.0, 0.0, 0.0, 0.0
    if mode == M:
        bx, by, nx, ny = hybrid_law_m(u, q, jpinv_norm, gain, laws, geometry, work, inputs)
    else:
        hybrid_law_p(u, q, frame[2], frame[3], frame[4], frame[5], laws, geometry, work)
        if gain != 1.0:
            for i in range(2 + len(laws.q_star)):
                u[i] = gain * u[i]
    if laws.path_following:
        u[2 + len(laws.q_star)] = 0.0  # the path parameter holds in m and p
    return bx, by, nx, ny, 1.0


def leave_e(q, jpinv_norm, margin, u, laws, geometry, feasible_set, work) -> bool:
    """Guard (12), tested now and one step ahead under the e-law ``u`` (already within the bounds)."""
    if jpinv_norm >= laws.rho_prime or margin <= laws.eps_e_prime:
        return True
    predicted = work[12]
    for i in range(len(laws.q_star)):
        predicted[i] = q[i] + laws.dt * u[2 + i]
    _, _, predicted_norm = measure(predicted, 0.0, geometry, work)
    return predicted_norm >= laws.rho_prime or joint_margin(predicted, feasible_set) <= laws.eps_e_prime


def hybrid_guard(mode, q, jpinv_norm, margin, u, bearings, laws, geometry, feasible_set, work) -> int:
    """The mode ``mode`` hands over to (through t), or ``-1``: guards (12), (16), (17), (21)."""
    if mode == E:
        return M if leave_e(q, jpinv_norm, margin, u, laws, geometry, feasible_set, work) else -1
    if mode == M:
        if distance_to_q_star(q, laws.q_star, laws.wraps) <= laws.delta_m_prime:  # (16)
            return E
        bx, by, nx, ny, _ = bearings  # b(q) and b(q + u_q dt), left by the m-law of this step
        eps = laws.eps_m_prime
        relative = laws.relative_thresholds
        if offset_in_p_region(bx, by, eps, relative) or offset_in_p_region(nx, ny, eps, relative):
            return P  # (17)
        return -1
    if mode == P:
        bx, by = body_offset_of(q, geometry, laws.axle_offset, work)
        if not offset_in_p_region(bx, by, laws.delta_p, laws.relative_thresholds):  # (21)
            return M
    return -1


def hybrid_control(
    row, fresh, x, y, theta, q, goal, feedforward, velocity, geometry, feasible_set, laws, u, work, inputs
) -> None:
    """One env's step: the inputs into ``u`` (physical units, within the bounds); updates the state ``row``.

    ``row`` is ``[mode, steps in mode, from, to, time, scale, path ramp]``
    (the last two: the e-law's scale and path ramp at the last switch out of
    e, which the first half of ``e -> t -> m`` ramps down); ``fresh`` starts an
    episode.  ``goal``: the set-point (or reference point); ``velocity``: the
    path velocity, fed forward when ``feedforward``.  ``work``:
    :data:`WORK_ROWS` rows of ``n`` numbers; ``inputs``: :data:`INPUT_ROWS`
    rows of one input vector.
    """
    frame = frame_into(x, y, theta, q, geometry, laws.axle_offset, work[7], work[8], work)
    jpinv_norm = jpinv_norm_from_gram(frame[8], frame[9], frame[10], frame[11])
    margin = joint_margin(q, feasible_set)
    half = laws.half_steps
    if fresh:
        row[_MODE], row[_STEPS], row[_FROM], row[_TO], row[_TIME] = E, 0.0, -1.0, -1.0, 0.0
        row[_SCALE], row[_RAMP] = 1.0, 1.0
        initial = inputs[1]
        hybrid_law_e(initial, x, y, q, frame, jpinv_norm, margin, goal, False, (0.0, 0.0), 1.0, 1.0, laws,
                     work[7], work[8])  # fmt: skip
        if leave_e(q, jpinv_norm, margin, initial, laws, geometry, feasible_set, work):
            bx, by = body_offset_of(q, geometry, laws.axle_offset, work)
            row[_MODE] = P if offset_in_p_region(bx, by, laws.eps_m_prime, laws.relative_thresholds) else M
    else:
        row[_TIME] += laws.dt
    mode = int(row[_MODE])
    steps = int(row[_STEPS])
    if mode == T:
        source, target = int(row[_FROM]), int(row[_TO])
        if steps >= 2 * half:
            mode, steps = target, 0
            row[_MODE], row[_STEPS], row[_FROM], row[_TO] = target, 0, -1, -1
        else:
            law = source if steps < half else target
            gain = transition_gain(steps, half)
            path_ramp, scale_limit = 1.0, 1.0
            if law == E and source == E:
                # the ramp acts on the scale e had at the switch (the e-law's own, capped scale when lower), and
                # the path rate keeps e's ramp: the e-law's cap factor can fall by a third in one step near
                # the guard, which a ramp on the e-law's output would add to its own step
                path_ramp, scale_limit, gain = row[_RAMP], gain * row[_SCALE], 1.0
            elif laws.path_following and law == target:
                path_ramp = 0.0  # Remark 3: the reference holds in the second half: e -> t's e-law feeds none
            hybrid_law(law, u, x, y, q, frame, jpinv_norm, margin, goal, feedforward, velocity, gain, path_ramp,
                       scale_limit, laws, geometry, work, inputs)  # fmt: skip
            if laws.path_following and law == target:
                # Remark 3: the path parameter moves only in e and the first half of e -> t -> m
                u[len(laws.bounds) - 1] = 0.0
            row[_STEPS] = steps + 1
            return
    # the path parameter (Remark 3) ramps in over Delta tau^t once in e, as the other inputs do in t
    ramp = 1.0
    if laws.path_following and mode == E:
        ramp = (steps + 1) / half
        ramp = ramp if ramp < 1.0 else 1.0
    bearings = hybrid_law(mode, u, x, y, q, frame, jpinv_norm, margin, goal, feedforward, velocity, 1.0, ramp, 1.0,
                          laws, geometry, work, inputs)  # fmt: skip
    target = hybrid_guard(mode, q, jpinv_norm, margin, u, bearings, laws, geometry, feasible_set, work)
    if target >= 0:
        row[_MODE], row[_STEPS], row[_FROM], row[_TO] = T, 1, mode, target
        row[_SCALE], row[_RAMP] = bearings[4], ramp  # what the first half of e -> t -> m ramps down from
        return  # g(0) = 1: the outgoing law still acts in full at the switch
    row[_STEPS] = steps + 1


# ----------------------------------------------------------------- policy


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

    The state row of one env is ``[mode, steps in mode, from, to, time, scale,
    path ramp]`` (``from``/``to`` are ``-1`` outside t; the last two are what
    the first half of ``e -> t -> m`` ramps down, see :func:`hybrid_control`);
    see :meth:`describe`.
    """

    STATE_SIZE = 7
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
        self.q_star = tuple(float(value) for value in robot.q_star)
        self.b_star = body_offset(self.kinematics, robot.q_star)
        self.beta_star = math.atan2(self.b_star[1], self.b_star[0])
        # only free revolute joints wrap: the short way round a limited joint leaves F
        self._wraps = tuple(j.is_revolute and not j.is_limited for j in robot.joints)
        per_jpinv, per_margin = self._cap_coefficients
        self.laws = HybridLaws(
            bounds=self.bounds,
            path_following=self.path_following,
            axle_offset=float(robot.axle_offset),
            dt=self.dt,
            half_steps=self.half_steps,
            q_star=self.q_star,
            wraps=self._wraps,
            b_star=(float(self.b_star[0]), float(self.b_star[1])),
            beta_star=self.beta_star,
            designed=params.variant == "designed",
            relative_thresholds=params.relative_thresholds,
            rho=params.rho,
            rho_prime=params.rho_prime,
            eps_e=params.eps_e,
            eps_e_prime=params.eps_e_prime,
            delta_m_prime=params.delta_m_prime,
            eps_m_prime=params.eps_m_prime,
            delta_p=params.delta_p,
            ee_gain=params.ee_gain,
            ee_speed=params.ee_speed,
            w_max=params.w_max,
            joint_gain=params.joint_gain,
            bearing_gain=params.bearing_gain,
            bearing_rate=params.bearing_rate,
            platform_turn_rate=params.platform_turn_rate,
            # the paper's p-law turns by |<p_em, R e2>|, and its delta^p is a length
            p_error_width=p_error_width(self.beta_star, params.delta_p) if params.relative_thresholds else math.inf,
            shaping_cosine_squared=params.shaping_cosine**2,
            min_stretch_factor=params.min_stretch_factor,
            stretch_jpinv=params.stretch_jpinv,
            fold_radius=params.fold_fraction * robot.reach,
            min_fold_factor=params.min_fold_factor,
            track=params.platform_law == "track",
            platform_gain=params.platform_gain,
            platform_speed=params.platform_speed,
            per_jpinv=float(per_jpinv),
            per_margin=float(per_margin),
        )
        self._work = [[0.0] * self.n for _ in range(WORK_ROWS)]
        self._inputs = [[0.0] * len(self.bounds) for _ in range(INPUT_ROWS)]

    # ------------------------------------------------------------ protocol
    def initial_state(self) -> np.ndarray:
        return np.array((E, 0.0, -1.0, -1.0, 0.0, 1.0, 1.0))

    def describe_one(self, row) -> dict[str, Any]:
        mode = int(row[_MODE])
        if mode == T:
            source, target = int(row[_FROM]), int(row[_TO])
            law = source if row[_STEPS] < self.half_steps else target
            return {"mode": "t", "task_space": law == E, "transition": (MODES[source], MODES[target])}
        return {"mode": MODES[mode], "task_space": mode == E, "transition": None}

    def mode_codes(self, state: np.ndarray | None) -> ModeCodes:
        """:meth:`describe` of a batch as codes into one fixed table of reports.

        e, m and p are codes 0-2; a row in t is ``3 + 8 source + 2 target + 1``
        once its second half (the target's law) has begun.
        """
        if state is None:
            return super().mode_codes(state)
        rows = np.asarray(state, dtype=float).reshape(-1, self.STATE_SIZE)
        codes = rows[:, _MODE].astype(np.intp)
        inside = codes == T
        if inside.any():
            t = rows[inside]
            later = t[:, _STEPS] >= self.half_steps
            codes[inside] = 3 + 8 * t[:, _FROM].astype(np.intp) + 2 * t[:, _TO].astype(np.intp) + later
        return ModeCodes(codes, self._report_table)

    @functools.cached_property
    def _report_table(self) -> tuple[dict[str, Any], ...]:
        """The reports of the codes of :meth:`mode_codes`, each :meth:`describe_one` of a row with that code."""
        table = [self.describe_one((mode, 0.0, -1.0, -1.0, 0.0)) for mode in (E, M, P)]
        for source, target, later in itertools.product(range(4), range(4), (0, 1)):
            steps = self.half_steps if later else self.half_steps - 1
            table.append(self.describe_one((T, steps, source, target, 0.0)))
        return tuple(table)

    def control(self, obs, row: np.ndarray, episode_start: bool) -> list[float]:
        x, y, theta = obs.base_pose
        feedforward = self.path_following and obs.reference_velocity is not None
        velocity = obs.reference_velocity if feedforward else (0.0, 0.0)
        u = [0.0] * len(self.bounds)
        hybrid_control(row, episode_start, x, y, theta, obs.q, obs.goal, feedforward, velocity,
                       self.kinematics.geometry, self.feasible_set, self.laws, u, self._work, self._inputs)  # fmt: skip
        return u

    # ------------------------------------------------- laws at one state
    def _p_region(self, q, threshold: float) -> bool:
        """``|<R e1, p_em>| <= threshold`` (paper) or ``|cos beta| <= threshold`` (designed)."""
        bx, by = body_offset(self.kinematics, q)
        return offset_in_p_region(bx, by, threshold, self.params.relative_thresholds)

    def _law_m(self, geo, q, gain: float = 1.0) -> list[float]:
        """Mode m's ``[u_v, u_omega, *u_q]`` at the state of ``geo`` (:func:`hybrid_law_m`)."""
        u = [0.0] * (2 + self.n)
        q = [float(value) for value in q]
        hybrid_law_m(u, q, geo.state.jpinv_norm, gain, self.laws, self.kinematics.geometry, self._work, self._inputs)
        return u

    def _law_p(self, geo, q) -> list[float]:
        """Mode p's ``[u_v, u_omega, *u_q]`` at the state of ``geo`` (:func:`hybrid_law_p`)."""
        u = [0.0] * (2 + self.n)
        c, s = geo.heading
        q = [float(value) for value in q]
        hybrid_law_p(u, q, c, s, geo.p_em[0], geo.p_em[1], self.laws, self.kinematics.geometry, self._work)
        return u
