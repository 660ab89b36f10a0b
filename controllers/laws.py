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

Each formula is written once, as a kernel over plain numbers and sequences
(:func:`frame_into`, :func:`platform_velocity`, :func:`residual`,
:func:`task_space_kernel`, :func:`resolved_rate_into`, :func:`held_inputs`,
:func:`body_offset_into`), in the subset of Python that
:mod:`mobman.controllers.batched` compiles with numba; the functions above are
their tuple-and-``None`` faces for one env.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from mobman.envs.kinematics import KinematicState, gram_of, measure, tree_jacobian_into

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


# ------------------------------------------------------------------ kernels
# Plain numbers, sequences and tuples only (see mobman.envs.kinematics): the batched
# controllers compile these very functions.


def planar_norm(x: float, y: float) -> float:
    """``sqrt(x^2 + y^2)``, the same to the last bit in Python and compiled code.

    ``math.hypot`` is CPython's own algorithm in Python and the C library's
    in numba, and the two differ in the last bit now and then; every norm of
    the laws is a few metres or metres per second, far from overflow.
    """
    return math.sqrt(x * x + y * y)


def frame_into(x: float, y: float, theta: float, q, geometry, axle_offset: float, jx, jy, scratch) -> tuple:
    """Everything the laws read at ``(x, y, theta, q)``; fills the rows ``jx``, ``jy`` of ``J``.

    Returns ``(f_x, f_y, c, s, p_em_x, p_em_y, p_e_x, p_e_y, gram_xx, gram_xy,
    gram_yy, gram_det)``: ``f`` [m], the heading ``R e1 = (c, s)``, ``p_em = d R e2 + f``
    and ``p_e = p_m + p_em`` [m], and ``J J^T`` (:func:`~mobman.envs.kinematics.gram_of`).
    ``scratch``: five rows of ``n`` numbers.
    """
    fx, fy = tree_jacobian_into(q, theta, geometry, jx, jy, scratch)
    gram_xx, gram_xy, gram_yy, gram_det = gram_of(jx, jy)
    c, s = math.cos(theta), math.sin(theta)
    p_em_x = -axle_offset * s + fx
    p_em_y = axle_offset * c + fy
    return fx, fy, c, s, p_em_x, p_em_y, x + p_em_x, y + p_em_y, gram_xx, gram_xy, gram_yy, gram_det


def body_offset_into(q, geometry, axle_offset: float, jx, jy, scratch) -> tuple[float, float]:
    """``b(q) = R^T p_em = d e2 + f(q)|_{theta=0}`` [m]; fills ``jx``, ``jy`` with ``J = db/dq`` at ``theta = 0``."""
    fx, fy = tree_jacobian_into(q, 0.0, geometry, jx, jy, scratch)
    return fx, axle_offset + fy


def body_offset_of(q, geometry, axle_offset: float, scratch) -> tuple[float, float]:
    """``b(q)`` [m] without ``J`` (one pass on a serial chain); ``scratch``: seven rows of ``n`` numbers."""
    fx, fy, _ = measure(q, 0.0, geometry, scratch)
    return fx, axle_offset + fy


def end_effector_velocity(p_e, goal, gain: float, speed: float) -> tuple[float, float]:
    """``u_e = gain (p* - p_e)``, scaled to norm at most ``speed`` [m/s] (Lipschitz, bounded)."""
    ex, ey = goal[0] - p_e[0], goal[1] - p_e[1]
    norm = planar_norm(ex, ey)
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
    norm = planar_norm(ux, uy)
    factor = speed / norm if norm > speed else 1.0
    return (factor * ux, factor * uy), factor


def platform_velocity(
    track: bool,
    c: float,
    s: float,
    p_m,
    goal,
    b_star,
    gain: float,
    speed: float,
    feedforward: bool,
    velocity,
) -> tuple[float, float]:
    """Kernel of :func:`platform_inputs`: ``(u_v^e, u_omega^e)`` for the heading ``(c, s)``.

    ``track`` false is the law ``"none"``; ``feedforward`` says whether the
    path velocity ``velocity`` is fed forward.
    """
    if not track:
        return 0.0, 0.0
    bx, by = b_star[0], b_star[1]
    cx = p_m[0] + c * bx - s * by
    cy = p_m[1] + s * bx + c * by
    if feedforward:
        (vx, vy), _ = tracking_velocity((cx, cy), goal, velocity, gain, speed)
    else:
        vx, vy = end_effector_velocity((cx, cy), goal, gain, speed)
    # in the platform frame: c'_b = (u_v - u_omega b*_y, u_omega b*_x)
    body_x = c * vx + s * vy
    body_y = -s * vx + c * vy
    u_omega = body_y / bx
    return body_x + u_omega * by, u_omega


def residual(c: float, s: float, p_em_x: float, p_em_y: float, u_e, u_v: float, u_omega: float) -> tuple[float, float]:
    """``u_e - u_v R e1 - u_omega S p_em`` (right side of equation 13) for the heading ``(c, s)`` [m/s]."""
    return u_e[0] - u_v * c + u_omega * p_em_y, u_e[1] - u_v * s - u_omega * p_em_x


def task_space_kernel(
    c: float,
    s: float,
    p_em_x: float,
    p_em_y: float,
    p_e,
    p_m,
    goal,
    feedforward: bool,
    velocity,
    b_star,
    ee_gain: float,
    ee_speed: float,
    track: bool,
    platform_gain: float,
    platform_speed: float,
    cap: float,
) -> tuple[float, float, float, float, float, float]:
    """Kernel of :func:`task_space_command`: ``(u_v, u_omega, w_x, w_y, rate, factor)``.

    ``factor`` in ``(0, 1]`` is the one by which the cap ``cap`` on ``||w||`` scaled all of them.
    """
    rate = 1.0
    if feedforward:
        u_e, rate = tracking_velocity(p_e, goal, velocity, ee_gain, ee_speed)
    else:
        u_e = end_effector_velocity(p_e, goal, ee_gain, ee_speed)
    u_v, u_omega = platform_velocity(
        track, c, s, p_m, goal, b_star, platform_gain, platform_speed, feedforward, velocity
    )
    w_x, w_y = residual(c, s, p_em_x, p_em_y, u_e, u_v, u_omega)
    norm = planar_norm(w_x, w_y)
    factor = 1.0
    if norm > cap:
        factor = cap / norm
        u_v, u_omega, w_x, w_y, rate = factor * u_v, factor * u_omega, factor * w_x, factor * w_y, factor * rate
    return u_v, u_omega, w_x, w_y, rate, factor


def resolved_rate_into(
    out, offset: int, jx, jy, gram_xx: float, gram_xy: float, gram_yy: float, w_x: float, w_y: float
) -> bool:
    """``out[offset + i] = (J^T G^{-1} w)_i`` for a 2x2 ``G``; false (``out`` untouched) when ``G`` is singular."""
    det = gram_xx * gram_yy - gram_xy * gram_xy
    if not det > 0.0:
        return False
    ax = (gram_yy * w_x - gram_xy * w_y) / det
    ay = (-gram_xy * w_x + gram_xx * w_y) / det
    for i in range(len(jx)):
        out[offset + i] = jx[i] * ax + jy[i] * ay
    return True


def held_inputs(bx: float, by: float, nx: float, ny: float, dt: float) -> tuple[bool, float, float]:
    """Kernel of :func:`held_platform_inputs`: ``(found, u_v, u_omega)`` for ``b = (bx, by)``, ``b_next = (nx, ny)``."""
    along = bx + nx  # 2 <R e1, p_em> to first order, bounded away from 0 in m
    if along == 0.0:
        return False, 0.0, 0.0
    half = math.atan((by - ny) / along)  # phi / 2, (-pi/2, pi/2)
    sinc = math.sin(half) / half if abs(half) > 1e-8 else 1.0 - half * half / 6.0
    u_v = ((bx - nx) * math.cos(half) + (by + ny) * math.sin(half)) / (dt * sinc)
    return True, u_v, 2.0 * half / dt


def joint_margin(q, feasible_set) -> float:
    """``d(q, F^c)`` of ``feasible_set`` (a :class:`~mobman.envs.feasible_set.FeasibleSet`).

    Compiled code passes the box ``(index, lower, upper)`` instead and gets
    :func:`~mobman.envs.feasible_set.box_margin` (see :mod:`mobman.controllers.batched`).
    """
    return feasible_set.margin(q)


# -------------------------------------------------------- one-env faces


def geometry(kinematics, base_pose, q) -> Geometry:
    """Evaluate the shared model at ``base_pose = (x, y, theta)`` and ``q``."""
    x, y, theta = base_pose
    robot = kinematics.robot
    n = kinematics.n
    jx, jy = [0.0] * n, [0.0] * n
    scratch = [[0.0] * n for _ in range(5)]
    q = [float(value) for value in q]
    fx, fy, c, s, p_em_x, p_em_y, p_e_x, p_e_y, gram_xx, gram_xy, gram_yy, gram_det = frame_into(
        x, y, theta, q, kinematics.geometry, robot.axle_offset, jx, jy, scratch
    )
    state = KinematicState(fx, fy, tuple(jx), tuple(jy), gram_xx, gram_xy, gram_yy, gram_det)
    return Geometry(state, (c, s), (p_em_x, p_em_y), (p_e_x, p_e_y), (x, y), robot.feasible_set.margin(q))


def body_offset(kinematics, q, state=None) -> tuple[float, float]:
    """``b(q) = R^T p_em = d e2 + f(q)|_{theta=0}``: the end effector in the platform frame [m].

    It depends on ``q`` only: ``<R e1, p_em> = b_x``.  ``state`` is
    ``kinematics.evaluate(q, 0.0)`` when the caller has it already.
    """
    if state is None:
        state = kinematics.evaluate(q, 0.0)
    return state.fx, kinematics.robot.axle_offset + state.fy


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
    c, s = geo.heading
    velocity = (0.0, 0.0) if feedforward is None else (feedforward[0], feedforward[1])
    track, fed = law == "track", feedforward is not None
    return platform_velocity(track, c, s, geo.p_m, goal, b_star, gain, speed, fed, velocity)


def task_residual(geo: Geometry, u_e, u_v: float, u_omega: float) -> tuple[float, float]:
    """``u_e - u_v R e1 - u_omega S p_em``: what the arm must produce (right side of equation 13)."""
    c, s = geo.heading
    return residual(c, s, geo.p_em[0], geo.p_em[1], u_e, u_v, u_omega)


def resolved_rate(jx, jy, gram_xx: float, gram_xy: float, gram_yy: float, w) -> list[float] | None:
    """``J^T G^{-1} w`` for a 2x2 ``G`` (``J J^T`` gives the pseudo-inverse of equation 13).

    Returns ``None`` when ``G`` is singular.
    """
    out = [0.0] * len(jx)
    return out if resolved_rate_into(out, 0, jx, jy, gram_xx, gram_xy, gram_yy, w[0], w[1]) else None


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
    found, u_v, u_omega = held_inputs(b[0], b[1], b_next[0], b_next[1], dt)
    return (u_v, u_omega) if found else None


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
    c, s = geo.heading
    feedforward = reference_velocity is not None
    velocity = (reference_velocity[0], reference_velocity[1]) if feedforward else (0.0, 0.0)
    u_v, u_omega, w_x, w_y, rate, _ = task_space_kernel(
        c, s, geo.p_em[0], geo.p_em[1], geo.p_e, geo.p_m, goal, feedforward, velocity, b_star,
        ee_gain, ee_speed, platform_law == "track", platform_gain, platform_speed, cap,
    )  # fmt: skip
    return u_v, u_omega, (w_x, w_y), rate
