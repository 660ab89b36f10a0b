"""Exact kinematic simulator of System 1 (equations 5-7 of the paper).

Under zero-order-hold controls ``u = (u_v, u_omega, u_q)`` held for ``dt`` the
system integrates in closed form:

* ``q(t + dt) = q + u_q dt`` (equation 6),
* ``theta(t + dt) = theta + u_omega dt`` and the unicycle of equation (7)
  moves along a circular arc of radius ``u_v / u_omega`` (a straight line when
  ``u_omega = 0``; a series expansion is used for tiny ``|u_omega dt|``).

No physics error enters, so a controller's guarantees can be checked exactly.
Box-limited joints meet a hard stop ``stop_margin`` outside ``F`` (the same
stops as the physics backend), so a policy can leave ``F`` and be measured
doing so, but no joint runs away without bound.
Pure Python floats and ``math``: no numpy in the step, no pymunk import.
:func:`integrate_unicycle` and :func:`advance` are kernels: the vector env
(:mod:`mobman.envs.batched`) compiles the same functions for a batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from mobman.envs.robot import RobotDescription, check_number, wrap_angle_scalar

_SERIES_THRESHOLD = 1e-6


def integrate_unicycle(x: float, y: float, theta: float, u_v: float, u_omega: float, dt: float):
    """Exact solution of ``p_m' = u_v R e1, theta' = u_omega`` over ``dt``.

    Returns
    -------
    (x, y, theta) : tuple of float
        The pose after ``dt`` (``theta`` not wrapped).
    """
    turn = u_omega * dt
    c, s = math.cos(theta), math.sin(theta)
    if abs(turn) > _SERIES_THRESHOLD:
        c1, s1 = math.cos(theta + turn), math.sin(theta + turn)
        radius = u_v / u_omega
        return x + radius * (s1 - s), y - radius * (c1 - c), theta + turn
    # sin/cos differences divided by u_omega, to second order in the turn
    distance = u_v * dt
    half = 0.5 * turn
    return x + distance * (c - half * s), y + distance * (s + half * c), theta + turn


def limit_joint(value: float, stop_lower: float, stop_upper: float, revolute: bool) -> float:
    """``value`` held between the hard stops (``-inf``/``inf`` for none), revolute joints wrapped to ``(-pi, pi]``."""
    value = stop_lower if value < stop_lower else stop_upper if value > stop_upper else value
    return wrap_angle_scalar(value) if revolute else value


def advance(pose, q, u, dt: float, stop_lower, stop_upper, revolute) -> None:
    """One step of System 1 in place: ``pose = [x, y, theta]`` and ``q`` under ``u = [u_v, u_omega, u_q..]``."""
    x, y, theta = integrate_unicycle(pose[0], pose[1], pose[2], u[0], u[1], dt)
    pose[0], pose[1], pose[2] = x, y, wrap_angle_scalar(theta)
    for i in range(len(q)):
        q[i] = limit_joint(q[i] + u[2 + i] * dt, stop_lower[i], stop_upper[i], revolute[i])


def place(pose, q, stop_lower, stop_upper, revolute) -> None:
    """A start in place: the heading wrapped, each joint held by its stops and wrapped (a kernel)."""
    pose[2] = wrap_angle_scalar(pose[2])
    for i in range(len(q)):
        q[i] = limit_joint(q[i], stop_lower[i], stop_upper[i], revolute[i])


def stops(robot: RobotDescription, stop_margin: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(lower, upper)`` hard stops per joint, ``stop_margin`` outside each box limit (``-inf``/``inf``: none)."""
    lower = tuple(j.lower - stop_margin if j.lower is not None and j.is_limited else -math.inf for j in robot.joints)
    upper = tuple(j.upper + stop_margin if j.upper is not None and j.is_limited else math.inf for j in robot.joints)
    return lower, upper


class KinematicSimulator:
    """Integrates System 1 exactly for one robot.

    Parameters
    ----------
    robot:
        The validated robot description.
    stop_margin:
        Distance of the hard stops outside each box limit [rad or m].
    """

    name = "kinematic"

    def __init__(self, robot: RobotDescription, stop_margin: float = 0.1) -> None:
        self.robot = robot
        self.stop_margin = check_number("stop_margin", stop_margin, positive=False)
        self._revolute = tuple(j.is_revolute for j in robot.joints)
        self._stop_lower, self._stop_upper = stops(robot, self.stop_margin)
        self._pose = [0.0, 0.0, 0.0]
        self._q = [0.0] * robot.n
        self.physics_error: str | None = None

    def reset(self, base_pose: Sequence[float], q: Sequence[float]) -> None:
        """Place the platform at ``base_pose = (x, y, theta)`` and the arm at ``q``."""
        self._pose = [float(v) for v in base_pose]
        self._q = [float(v) for v in q]
        place(self._pose, self._q, self._stop_lower, self._stop_upper, self._revolute)
        self.physics_error = None

    def snapshot(self) -> tuple:
        """The state :meth:`reset` and :meth:`step` change, for :meth:`restore`."""
        return tuple(self._pose), tuple(self._q), self.physics_error

    def restore(self, state: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        pose, q, self.physics_error = state
        self._pose, self._q = list(pose), list(q)

    def step(self, u: Sequence[float], dt: float) -> None:
        """Advance by ``dt`` [s] with ``u = [u_v, u_omega, u_q1 .. u_qn]`` held constant."""
        advance(self._pose, self._q, u, dt, self._stop_lower, self._stop_upper, self._revolute)

    @property
    def base_pose(self) -> tuple[float, float, float]:
        """``(x, y, theta)`` of the axle midpoint ``p_m`` [m, m, rad]."""
        x, y, theta = self._pose
        return (x, y, theta)

    @property
    def q(self) -> tuple[float, ...]:
        """Joint vector, revolute entries wrapped to ``(-pi, pi]``."""
        return tuple(self._q)

    def close(self) -> None:
        """Nothing to release."""
