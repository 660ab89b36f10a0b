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
        self._stops = tuple(
            (j.lower - stop_margin, j.upper + stop_margin) if j.is_limited else None for j in robot.joints
        )
        self._pose = (0.0, 0.0, 0.0)
        self._q = [0.0] * robot.n
        self.physics_error: str | None = None

    def reset(self, base_pose: Sequence[float], q: Sequence[float]) -> None:
        """Place the platform at ``base_pose = (x, y, theta)`` and the arm at ``q``."""
        x, y, theta = (float(v) for v in base_pose)
        self._pose = (x, y, wrap_angle_scalar(theta))
        self._q = [self._limit(i, float(v)) for i, v in enumerate(q)]
        self.physics_error = None

    def snapshot(self) -> tuple:
        """The state :meth:`reset` and :meth:`step` change, for :meth:`restore`."""
        return self._pose, tuple(self._q), self.physics_error

    def restore(self, state: tuple) -> None:
        """Go back to a :meth:`snapshot`."""
        self._pose, q, self.physics_error = state
        self._q = list(q)

    def _limit(self, i: int, value: float) -> float:
        stop = self._stops[i]
        if stop is not None:
            value = stop[0] if value < stop[0] else stop[1] if value > stop[1] else value
        return wrap_angle_scalar(value) if self._revolute[i] else value

    def step(self, u: Sequence[float], dt: float) -> None:
        """Advance by ``dt`` [s] with ``u = [u_v, u_omega, u_q1 .. u_qn]`` held constant."""
        x, y, theta = integrate_unicycle(*self._pose, u[0], u[1], dt)
        self._pose = (x, y, wrap_angle_scalar(theta))
        q = self._q
        for i in range(len(q)):
            q[i] = self._limit(i, q[i] + u[2 + i] * dt)

    @property
    def base_pose(self) -> tuple[float, float, float]:
        """``(x, y, theta)`` of the axle midpoint ``p_m`` [m, m, rad]."""
        return self._pose

    @property
    def q(self) -> tuple[float, ...]:
        """Joint vector, revolute entries wrapped to ``(-pi, pi]``."""
        return tuple(self._q)

    def close(self) -> None:
        """Nothing to release."""
