"""Control laws shared by the hybrid controller and the baselines.

* :func:`end_effector_velocity` -- the bounded, continuous virtual input
  ``u_e`` of mode e (equation 14): a saturated proportional law.
* :func:`platform_inputs` -- the optional non-zero platform inputs
  ``(u_v^e, u_omega^e)`` of mode e, the same for every controller so
  comparisons are fair.
* :func:`task_space_command` -- everything of mode e but the right inverse:
  ``u_e``, the platform inputs, the residual ``w`` the arm must produce and
  the path rate, capped together.
* :func:`resolved_rate` -- ``u_q^e`` of equation (13) for any right inverse
  of ``J`` (pseudo-inverse, damped, weighted).
* :func:`held_platform_inputs` -- ``(u_v^m, u_omega^m)`` of mode m for a
  zero-order hold: equation (15) over a whole control period, not only at
  the sample.
* :class:`Geometry` -- the vectors every law needs at one state, computed
  once from the shared kinematic model.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mobman.envs.kinematics import KinematicState

PLATFORM_LAWS = ("none", "track")


class Geometry(NamedTuple):
    """Inertial-frame quantities at one state (all from the shared kinematic model).

    Attributes
    ----------
    state:
        ``f``, ``J``, ``J J^T`` at ``(q, theta)``.
    heading:
        ``R e1`` as ``(cos theta, sin theta)``.
    p_em:
        ``p_e - p_m = d R e2 + f`` [m].
    p_e:
        End effector [m].
    p_m:
        Axle midpoint [m].
    margin:
        ``d(q, F^c)``.
    """

    state: KinematicState
    heading: tuple[float, float]
    p_em: tuple[float, float]
    p_e: tuple[float, float]
    p_m: tuple[float, float]
    margin: float


def geometry(kinematics, base_pose, q) -> Geometry:
    """Evaluate the shared model at ``base_pose = (x, y, theta)`` and ``q``."""
    x, y, theta = base_pose
    state = kinematics.evaluate(q, theta)
    c, s = math.cos(theta), math.sin(theta)
    robot = kinematics.robot
    d = robot.axle_offset
    p_em = (-d * s + state.fx, d * c + state.fy)
    return Geometry(state, (c, s), p_em, (x + p_em[0], y + p_em[1]), (x, y), robot.feasible_set.margin(q))


def body_offset(kinematics, q, state=None) -> tuple[float, float]:
    """``b(q) = R^T p_em = d e2 + f(q)|_{theta=0}``: the end effector in the platform frame [m].

    It depends on ``q`` only: ``<R e1, p_em> = b_x``.  ``state`` is
    ``kinematics.evaluate(q, 0.0)`` when the caller has it already.
    """
    if state is None:
        state = kinematics.evaluate(q, 0.0)
    return state.fx, kinematics.robot.axle_offset + state.fy


def end_effector_velocity(p_e, goal, gain: float, speed: float) -> tuple[float, float]:
    """``u_e = gain (p* - p_e)``, scaled to norm at most ``speed`` [m/s] (Lipschitz, bounded)."""
    ex, ey = goal[0] - p_e[0], goal[1] - p_e[1]
    norm = math.hypot(ex, ey)
    factor = gain
    if gain * norm > speed:
        factor = speed / norm
    return factor * ex, factor * ey


def tracking_velocity(p_e, reference, velocity, gain: float, speed: float) -> tuple[tuple[float, float], float]:
    """Path following: ``u_e = r' + gain (r - p_e)`` and the factor that caps its norm at ``speed``.

    Returns ``(u_e, factor)``; the caller slows the path parameter by the same
    ``factor``, so the error obeys ``e' = -factor gain e`` whatever the cap.
    """
    ux = velocity[0] + gain * (reference[0] - p_e[0])
    uy = velocity[1] + gain * (reference[1] - p_e[1])
    norm = math.hypot(ux, uy)
    factor = speed / norm if norm > speed else 1.0
    return (factor * ux, factor * uy), factor


def platform_inputs(
    law: str, geo: Geometry, goal, b_star: tuple[float, float], gain: float, speed: float, feedforward=None
) -> tuple[float, float]:
    """Platform inputs ``(u_v^e, u_omega^e)`` of mode e.

    ``"none"``: zero, the choice of the paper's Section V.  ``"track"``: the
    platform steers the point ``c = p_m + R b(q*)`` -- where the end effector
    would be with the arm at ``q*`` -- toward the set-point.  ``c`` moves as
    ``c' = u_v R e1 + u_omega S R b*``, a map of determinant ``b*_x`` that
    is invertible because ``q*`` lies outside the platform-mode region; the
    commanded ``c'`` is ``gain (p* - c)`` (plus ``feedforward``, the path
    velocity, when following a path) capped at ``speed``.
    """
    if law == "none":
        return 0.0, 0.0
    c, s = geo.heading
    bx, by = b_star
    cx = geo.p_m[0] + c * bx - s * by
    cy = geo.p_m[1] + s * bx + c * by
    if feedforward is None:
        vx, vy = end_effector_velocity((cx, cy), goal, gain, speed)
    else:
        (vx, vy), _ = tracking_velocity((cx, cy), goal, feedforward, gain, speed)
    # in the platform frame: c'_b = (u_v - u_omega b*_y, u_omega b*_x)
    body_x = c * vx + s * vy
    body_y = -s * vx + c * vy
    u_omega = body_y / bx
    return body_x + u_omega * by, u_omega


def task_residual(geo: Geometry, u_e, u_v: float, u_omega: float) -> tuple[float, float]:
    """``u_e - u_v R e1 - u_omega S p_em``: what the arm must produce (right side of equation 13)."""
    c, s = geo.heading
    return (u_e[0] - u_v * c + u_omega * geo.p_em[1], u_e[1] - u_v * s - u_omega * geo.p_em[0])


def resolved_rate(jx, jy, gram_xx: float, gram_xy: float, gram_yy: float, w) -> list[float] | None:
    """``J^T G^{-1} w`` for a 2x2 ``G`` (``J J^T`` gives the pseudo-inverse of equation 13).

    Returns ``None`` when ``G`` is singular.
    """
    det = gram_xx * gram_yy - gram_xy * gram_xy
    if not det > 0.0:
        return None
    ax = (gram_yy * w[0] - gram_xy * w[1]) / det
    ay = (-gram_xy * w[0] + gram_xx * w[1]) / det
    return [jx_i * ax + jy_i * ay for jx_i, jy_i in zip(jx, jy)]


def held_platform_inputs(b, b_next, dt: float) -> tuple[float, float] | None:
    """Held ``(u_v, u_omega)`` that return ``p_e`` to where it was after one period ``dt`` [m/s, rad/s].

    Sampled-data form of equation (15): the joints step from ``q`` to
    ``q + u_q dt`` while the platform follows the exact arc that
    :func:`mobman.envs.kinematic_simulator.integrate_unicycle` integrates.
    In the platform frame at the start of the period the arc moves ``p_m`` by
    ``u_v dt sinc(phi / 2) (cos(phi / 2), sin(phi / 2))`` and turns the frame
    by ``phi = u_omega dt``, so ``p_e`` returns exactly when

        b = u_v dt sinc(phi / 2) e(phi / 2) + Rot(phi) b_next,

    with ``b = b(q)`` and ``b_next = b(q + u_q dt)`` the end effector in the
    platform frame (:func:`body_offset`).  The component normal to
    ``e(phi / 2)`` fixes the turn and the tangential one the speed:

        tan(phi / 2) = (b_y - b'_y) / (b_x + b'_x),
        u_v = ((b_x - b'_x) cos(phi / 2) + (b_y + b'_y) sin(phi / 2)) / (dt sinc(phi / 2)).

    As ``dt -> 0`` this is equation (18) with the sign that makes ``p_e' = 0``.
    Returns ``None`` when ``b_x + b'_x = 0`` (the end effector abeam of the
    platform: guard (17) keeps m away from it).
    """
    bx, by = b
    nx, ny = b_next
    along = bx + nx  # 2 <R e1, p_em> to first order, bounded away from 0 in m
    if along == 0.0:
        return None
    half = math.atan((by - ny) / along)  # phi / 2, (-pi/2, pi/2)
    sinc = math.sin(half) / half if abs(half) > 1e-8 else 1.0 - half * half / 6.0
    u_v = ((bx - nx) * math.cos(half) + (by + ny) * math.sin(half)) / (dt * sinc)
    return u_v, 2.0 * half / dt


def task_space_command(
    geo: Geometry,
    goal,
    reference_velocity,
    b_star: tuple[float, float],
    ee_gain: float,
    ee_speed: float,
    platform_law: str,
    platform_gain: float,
    platform_speed: float,
    cap: float,
) -> tuple[float, float, tuple[float, float], float]:
    """The mode-e command shared by the hybrid controller and the baselines.

    ``u_e`` drives the end effector to ``goal`` (with the path velocity
    ``reference_velocity`` fed forward when it is not ``None``), the platform
    inputs follow ``platform_law``, and ``w = u_e - u_v R e1 - u_omega S p_em``
    is what the arm must produce.  When ``||w|| > cap`` the platform inputs,
    ``w`` and the path rate shrink by one factor, so the end effector keeps
    its direction and the path slows with it.

    Returns
    -------
    (u_v, u_omega, w, rate) : the platform inputs [m/s, rad/s], the residual
        [m/s] and the path rate in ``[0, 1]``.
    """
    rate = 1.0
    if reference_velocity is not None:
        u_e, rate = tracking_velocity(geo.p_e, goal, reference_velocity, ee_gain, ee_speed)
    else:
        u_e = end_effector_velocity(geo.p_e, goal, ee_gain, ee_speed)
    u_v, u_omega = platform_inputs(platform_law, geo, goal, b_star, platform_gain, platform_speed, reference_velocity)
    w = task_residual(geo, u_e, u_v, u_omega)
    norm = math.hypot(*w)
    if norm > cap:
        factor = cap / norm
        u_v, u_omega, w, rate = factor * u_v, factor * u_omega, (factor * w[0], factor * w[1]), factor * rate
    return u_v, u_omega, w, rate
