"""Rigid-body physics backend of System 1 on pymunk (Chipmunk 2D), top-down, zero gravity.

The robot is a mechanism of bodies, joints, motors and hard stops
(:mod:`mobman.envs.pymunk_mechanism`); this module steps it, and its loop
calls Chipmunk through the C functions behind pymunk's properties
(:mod:`mobman.envs.pymunk_access`).

Drive.  The unicycle of equation (7) is imposed the way pymunk's top-down
``tank`` example drives a vehicle: a kinematic control body drags the
platform through a pivot joint at ``p_m`` and a gear joint, both with their
position correction off (``max_bias = 0``) and a bounded ``max_force``.  The
pivot's force bound is the grip of the wheels on the ground: it carries the
traction along the heading *and* the lateral friction that keeps the wheels
from slipping sideways, so ``<p_m', R e2> = 0`` holds while the arm's reaction
stays below it (:attr:`PymunkSimulator.lateral_slip_speed` measures it).
For each control step the control body is placed at the instantaneous centre
of curvature ``p_m + (u_v / u_omega) R e2`` and spun at ``u_omega``: its
velocity at the pivot anchor is then ``u_v R e1`` for the platform's heading at
every instant of the step, not only at its start (a nearly straight step,
radius above :attr:`PymunkSimulator.STRAIGHT_RADIUS`, translates the control
body along the mid-step heading instead).

Joints.  Each joint's motor is driven at the commanded rate of a set-point
that integrates ``u_q`` and halts at the joint's hard stops; a prismatic
joint's servo adds a position loop that takes out the drift of a
velocity-level constraint in a turning frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import pymunk

from mobman.envs.pymunk_access import NATIVE_ACCESS as _NATIVE_ACCESS
from mobman.envs.pymunk_access import PUBLIC_ACCESS as _PUBLIC_ACCESS
from mobman.envs.pymunk_access import Handles, bind_handles
from mobman.envs.pymunk_mechanism import (
    JointPlan,
    MechanismLayout,
    PymunkOptions,
    build_mechanism,
    validate_physical,
)
from mobman.envs.robot import RobotDescription, check_number, wrap_angle_scalar


class _Servo(NamedTuple):
    """One joint as the servo loop reads it (unpacked in that order)."""

    joint: int
    revolute: bool
    lower: float  # the hard stops, -inf / inf where there are none [rad or m]
    upper: float
    bound: float  # |u_q| bound [rad/s or m/s]


class _Reader(NamedTuple):
    """One joint as the read-back of ``q`` reads it (unpacked in that order)."""

    slot: int  # the joint's body among the bodies read (0 = platform)
    carrier: int  # the body that carries the joint
    revolute: bool
    anchor_x: float  # a prismatic joint's anchor and axis in the carrier's frame [m]
    anchor_y: float
    axis_x: float
    axis_y: float
    cog_x: float  # the carrier's centre of gravity in its frame [m]
    cog_y: float


class PymunkSimulator:
    """Physics backend: the robot as rigid bodies, motors and stops in a pymunk Space.

    Parameters
    ----------
    robot:
        The validated robot description.
    stop_margin:
        Distance of the hard stops outside each box limit [rad or m].
    **options:
        Fields of :class:`PymunkOptions` (``substeps``, ``iterations``,
        ``drive_force``, ``drive_torque``, ``joint_torque``, ``joint_force``).

    Notes
    -----
    ``base_pose`` and ``q`` are read back from the bodies by one function
    (:meth:`_read_raw`) after every step.  Stops are hard: a reading that the
    solver lets overshoot a stop by its slop is put on the stop, the range the
    kinematic backend allows.
    """

    name = "pymunk"

    #: A rate above this multiple of its input bound (equation 8) is a blow-up [-].
    BLOW_UP_FACTOR = 100.0
    #: Target extension of the prismatic servo pin, far beyond any stroke [m].
    SERVO_REACH = 1.0e3
    #: Turning radius above which a control step is driven as a straight line [m].
    STRAIGHT_RADIUS = 100.0
    #: Gain of the prismatic servos' position loop on the integral of u_q [1/s].
    FOLLOWING_GAIN = 5.0

    def __init__(self, robot: RobotDescription, stop_margin: float = 0.1, **options) -> None:
        if not isinstance(robot, RobotDescription):
            raise ValueError(f"robot must be a RobotDescription, got {robot!r}")
        self.options = PymunkOptions.from_kwargs(options)
        validate_physical(robot)
        self.robot = robot
        self.stop_margin = check_number("stop_margin", stop_margin, positive=False)
        self._layout = MechanismLayout.of(robot, self.stop_margin)
        self._input_size = 2 + robot.n
        self._rate_limits = tuple(self.BLOW_UP_FACTOR * float(b) for b in robot.input_bounds)
        joint_bounds = tuple(float(b) for b in robot.input_bounds[2:])
        self._servos = tuple(
            _Servo(plan.index, plan.revolute, *(plan.stops if plan.stops is not None else (-math.inf, math.inf)), bound)
            for plan, bound in zip(self._plans, joint_bounds, strict=True)
        )
        links = self._layout.links
        self._readers = tuple(
            _Reader(
                plan.index + 1,
                plan.carrier + 1,
                plan.revolute,
                *plan.anchor,
                *plan.axis,
                *((0.0, 0.0) if plan.carrier < 0 else links[plan.carrier].center_of_gravity),
            )
            for plan in self._plans
        )
        self._set_points: list[float] = []
        self._space: pymunk.Space | None = None
        self._control: pymunk.Body | None = None
        self._platform: pymunk.Body | None = None
        self._drive: pymunk.PivotJoint | None = None
        self._links: tuple[pymunk.Body, ...] = ()
        self._motors: tuple[pymunk.Constraint, ...] = ()
        self._access = _NATIVE_ACCESS or _PUBLIC_ACCESS
        self._handles: Handles | tuple = ()
        self._pose = (0.0, 0.0, 0.0)
        self._q: tuple[float, ...] = (0.0,) * robot.n
        self._raw: tuple[float, ...] = (0.0,) * (3 + robot.n)
        self.physics_error: str | None = None

    @property
    def _plans(self) -> tuple[JointPlan, ...]:
        """Carrier, anchor, axis and stops of every joint (:class:`~mobman.envs.pymunk_mechanism.JointPlan`)."""
        return self._layout.plans

    # ------------------------------------------------------------- building
    def reset(self, base_pose: Sequence[float], q: Sequence[float]) -> None:
        """Rebuild the Space with the platform at ``base_pose = (x, y, theta)`` and the arm at ``q``, at rest.

        Parameters
        ----------
        base_pose:
            ``(x, y, theta)`` of ``p_m`` [m, m, rad], finite.
        q:
            Joint vector, shape ``(n,)``; values beyond a hard stop are put on the stop.
        """
        pose = [float(v) for v in base_pose]
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ValueError(f"base_pose must be three finite numbers (x, y, theta), got {list(base_pose)!r}")
        q_array = self.robot.validate_q(q)
        q_start = [self._clip_to_stop(i, float(v)) for i, v in enumerate(q_array)]
        for i, (value, plan) in enumerate(zip(q_start, self._plans, strict=True)):
            if plan.revolute and plan.stops is None:
                q_start[i] = wrap_angle_scalar(value)
        self.close()
        self._build(pose[0], pose[1], pose[2], q_start)
        self.physics_error = None
        self._raw, _ = self._read_raw(0.0)
        self._pose, self._q = self._to_model(self._raw)
        self._set_points = list(self._raw[3:])

    #: What :meth:`reset` replaces (it builds a new Space rather than changing the old one).
    _RESET_STATE = (
        "_space", "_control", "_platform", "_drive", "_links", "_motors", "_handles",
        "physics_error", "_raw", "_pose", "_q", "_set_points",
    )  # fmt: skip

    def snapshot(self) -> tuple:
        """The objects :meth:`reset` replaces, for :meth:`restore` after a reset that must be undone.

        Not a copy of the Space: :meth:`step` changes it in place, so a
        snapshot restores the state before a :meth:`reset`, not before a step.
        """
        return tuple(getattr(self, name) for name in self._RESET_STATE)

    def restore(self, state: tuple) -> None:
        """Go back to the state of a :meth:`snapshot` taken before :meth:`reset`."""
        for name, value in zip(self._RESET_STATE, state, strict=True):
            setattr(self, name, value)

    def _clip_to_stop(self, i: int, value: float) -> float:
        stop = self._plans[i].stops
        if stop is None:
            return value
        return stop[0] if value < stop[0] else stop[1] if value > stop[1] else value

    def _build(self, x: float, y: float, theta: float, q: list[float]) -> None:
        mechanism = build_mechanism(self.robot, self._layout, self.options, x, y, theta, q)
        self._space = mechanism.space
        self._control = mechanism.control
        self._platform = mechanism.platform
        self._drive = mechanism.drive
        self._links = mechanism.links
        self._motors = mechanism.motors
        self._handles = self._bind_handles()

    def _bind_handles(self) -> Handles:
        """Chipmunk handles of the Space, the drive and every body and motor, for :attr:`_access`."""
        return bind_handles(
            self._access, self._space, self._control, self._drive, (self._platform, *self._links), self._motors
        )

    def __getstate__(self) -> dict:
        # C accessors and raw handles do not pickle; the bodies and the Space do (pymunk copies them)
        state = self.__dict__.copy()
        state.pop("_access", None)
        state.pop("_handles", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._access = _NATIVE_ACCESS or _PUBLIC_ACCESS
        self._handles = self._bind_handles() if self._space is not None else ()

    # ------------------------------------------------------------- stepping
    def step(self, u: Sequence[float], dt: float) -> None:
        """Advance by ``dt`` [s] with ``u = [u_v, u_omega, u_q1 .. u_qn]`` held for ``options.substeps`` sub-steps.

        Parameters
        ----------
        u:
            Inputs in physical units ([m/s], [rad/s], [rad/s] or [m/s]), length ``2 + n``.
        dt:
            Control period [s], > 0.

        After a blow-up (:attr:`physics_error` set) the state stays at its
        last good reading until :meth:`reset`.
        """
        if self._space is None:
            raise ValueError("reset() must be called before step()")
        if len(u) != self._input_size:
            raise ValueError(f"u must have {self._input_size} entries, got {len(u)}")
        if not math.isfinite(sum(u)):
            raise ValueError(f"u must be finite, got {list(u)!r}")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if self.physics_error is not None:
            return
        access = self._access
        space, control, drive, bodies, motors = self._handles
        raw = self._raw
        set_points = self._set_points
        gain = self.FOLLOWING_GAIN
        reach = self.SERVO_REACH
        set_motor_rate, set_max_bias, set_pin_distance = (
            access.set_motor_rate,
            access.set_max_bias,
            access.set_pin_distance,
        )
        for (i, revolute, lower, upper, bound), motor in zip(self._servos, motors):
            # the set-point integrates u_q, trails the joint by at most one step at full speed
            # (anti-windup) and halts at the hard stops, so no motor drives into its stop
            value = raw[3 + i]
            window = bound * dt
            start = set_points[i]
            start = value - window if start < value - window else value + window if start > value + window else start
            end = start + u[2 + i] * dt
            end = lower if end < lower else upper if end > upper else end
            set_points[i] = end
            rate = (end - start) / dt
            if revolute:
                set_motor_rate(motor, -rate)  # Chipmunk's SimpleMotor drives w_b - w_a = -rate
            else:
                # a velocity-level constraint in a turning frame drifts outwards (second order in the
                # sub-step); the position loop takes the drift out
                rate += gain * (start - value)
                if rate > 0.0:
                    set_max_bias(motor, rate)
                    set_pin_distance(motor, reach)
                else:
                    set_max_bias(motor, -rate)
                    set_pin_distance(motor, -reach)
        u_v, u_omega = u[0], u[1]
        substeps = self.options.substeps
        substep = dt / substeps
        # raw holds the platform where the first sub-step's solve sees it; the control body turns
        # by one sub-step before that solve, so it starts one sub-step back
        x, y, theta = raw[0], raw[1], raw[2]
        access.set_angle(control, -u_omega * substep)
        access.set_angular_velocity(control, u_omega)
        if abs(u_v) < self.STRAIGHT_RADIUS * abs(u_omega):
            # spin about the centre of curvature: velocity u_v R e1 at p_m all along the arc
            radius = u_v / u_omega
            offset_x, offset_y = radius * math.sin(theta), -radius * math.cos(theta)  # p_m - centre
            access.set_position(control, (x - offset_x, y - offset_y))
            access.set_velocity(control, (0.0, 0.0))
            access.set_pivot_anchor_a(drive, (offset_x, offset_y))
        else:
            heading = theta + 0.5 * u_omega * dt
            vx, vy = u_v * math.cos(heading), u_v * math.sin(heading)
            access.set_position(control, (x - substep * vx, y - substep * vy))
            access.set_velocity(control, (vx, vy))
            access.set_pivot_anchor_a(drive, (0.0, 0.0))
        step = access.step
        for _ in range(substeps):
            step(space, substep)
        raw, rates = self._read_raw(substep)
        error = self._check(raw, rates)
        if error is not None:
            self.physics_error = error
            return
        self._raw = raw
        self._pose, self._q = self._to_model(raw)

    # -------------------------------------------------------------- reading
    def _read_raw(self, substep: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The one map from pymunk state to model coordinates, unwrapped and unclipped.

        Parameters
        ----------
        substep:
            The last sub-step [s].  Chipmunk integrates positions *before* it
            solves a step's velocities, so the bodies' positions trail their
            solved velocities by one sub-step; the read-out adds ``substep``
            times the velocity (the velocity-first Euler update), so that lag
            does not show as a delay of one sub-step after every change of ``u``.

        Returns
        -------
        coordinates : tuple of float, length ``3 + n``
            ``(x, y, theta, q_1 .. q_n)``: ``p_m`` [m], the platform angle
            [rad] and, per joint, the link's angle relative to its carrier
            (revolute) [rad] or the rod's travel along the groove from the
            joint origin (prismatic) [m].
        rates : tuple of float, length ``3 + n``
            ``(x', y', theta', q_1' .. q_n')`` in the same units per second.
        """
        access = self._access
        get_position, get_velocity = access.get_position, access.get_velocity
        get_angle, get_angular_velocity = access.get_angle, access.get_angular_velocity
        bodies = self._handles[3]
        # slot 0 is the platform, slot i + 1 the link of joint i
        angles = [get_angle(body) for body in bodies]
        spins = [get_angular_velocity(body) for body in bodies]
        position, velocity = get_position(bodies[0]), get_velocity(bodies[0])
        x, y, vx, vy = position.x, position.y, velocity.x, velocity.y
        theta, omega = angles[0], spins[0]
        values = [x + substep * vx, y + substep * vy, theta + substep * omega]
        rates = [vx, vy, omega]
        for slot, carrier, revolute, anchor_x, anchor_y, axis_x, axis_y, cog_x, cog_y in self._readers:
            if revolute:
                value = angles[slot] - angles[carrier]
                rate = spins[slot] - spins[carrier]
            else:
                # the rod's origin in the carrier's frame, and its velocity relative to the carrier's
                # material point there (the carrier's velocity is that of its centre of gravity)
                position, velocity = get_position(bodies[slot]), get_velocity(bodies[slot])
                origin, carrier_velocity = get_position(bodies[carrier]), get_velocity(bodies[carrier])
                c, s = math.cos(angles[carrier]), math.sin(angles[carrier])
                dx, dy = position.x - origin.x, position.y - origin.y
                local_x, local_y = c * dx + s * dy, -s * dx + c * dy
                value = (local_x - anchor_x) * axis_x + (local_y - anchor_y) * axis_y
                spin = spins[carrier]
                arm_x, arm_y = dx - (c * cog_x - s * cog_y), dy - (s * cog_x + c * cog_y)
                relative_x = velocity.x - carrier_velocity.x + spin * arm_y
                relative_y = velocity.y - carrier_velocity.y - spin * arm_x
                rate = (c * axis_x - s * axis_y) * relative_x + (s * axis_x + c * axis_y) * relative_y
            values.append(value + substep * rate)
            rates.append(rate)
        return tuple(values), tuple(rates)

    def _to_model(self, raw: tuple[float, ...]) -> tuple[tuple[float, float, float], tuple[float, ...]]:
        """``(base_pose, q)`` from :meth:`_read_raw`'s coordinates: stops applied, angles wrapped."""
        pi = math.pi
        q = []
        for i, revolute, lower, upper, _ in self._servos:
            value = raw[3 + i]
            value = lower if value < lower else upper if value > upper else value
            q.append(value if not revolute or -pi < value <= pi else wrap_angle_scalar(value))
        theta = raw[2]
        return (raw[0], raw[1], theta if -pi < theta <= pi else wrap_angle_scalar(theta)), tuple(q)

    def _check(self, raw: tuple[float, ...], rates: tuple[float, ...]) -> str | None:
        """What blew up (a non-finite or absurdly fast state), or ``None``."""
        if not math.isfinite(sum(raw) + sum(rates)):
            return f"non-finite physics state: (x, y, theta, q) = {raw}, rates = {rates}"
        limits = self._rate_limits
        speed = math.hypot(rates[0], rates[1])
        if speed > limits[0]:
            return f"platform speed {speed:.4g} m/s exceeds {limits[0]:.4g} m/s"
        for k, (rate, limit) in enumerate(zip(rates[2:], limits[1:]), start=2):
            if rate > limit or -rate > limit:
                rate = abs(rate)
                if k == 2:
                    return f"platform turn rate {rate:.4g} rad/s exceeds {limit:.4g} rad/s"
                joint = self.robot.joints[k - 3]
                unit = "rad/s" if joint.is_revolute else "m/s"
                label = joint.name or joint.kind
                return f"joint {k - 3} ({label}) rate {rate:.4g} {unit} exceeds {limit:.4g} {unit}"
        return None

    @property
    def base_pose(self) -> tuple[float, float, float]:
        """``(x, y, theta)`` of the axle midpoint ``p_m`` [m, m, rad], ``theta`` in ``(-pi, pi]``."""
        return self._pose

    @property
    def q(self) -> tuple[float, ...]:
        """Joint vector read from the bodies, revolute entries wrapped to ``(-pi, pi]``."""
        return self._q

    @property
    def lateral_slip_speed(self) -> float:
        """``|<p_m', R e2>|``: side-slip speed of the axle midpoint now [m/s]; 0 for the unicycle of equation (7)."""
        platform = self._require_space()
        vx, vy = platform.velocity
        theta = platform.angle
        return abs(-math.sin(theta) * vx + math.cos(theta) * vy)

    def constraint_errors(self) -> dict[str, float]:
        """How far the solver lets the mechanism violate its joints now.

        Returns
        -------
        dict
            ``joint_separation`` [m]: largest distance between a joint's anchor
            on its carrier and its link (off the groove line for a prismatic
            joint); ``prismatic_twist`` [rad]: largest relative rotation of a
            prismatic link; ``stop_overshoot`` [rad or m]: largest travel past
            a hard stop (0 when none is passed).
        """
        platform = self._require_space()
        links = self._links
        raw, _ = self._read_raw(0.0)
        separation = twist = overshoot = 0.0
        for plan, value in zip(self._plans, raw[3:], strict=True):
            carrier = platform if plan.carrier < 0 else links[plan.carrier]
            body = links[plan.index]
            local_x, local_y = carrier.world_to_local(body.position)
            dx, dy = local_x - plan.anchor[0], local_y - plan.anchor[1]
            if plan.revolute:
                separation = max(separation, math.hypot(dx, dy))
            else:
                separation = max(separation, abs(-plan.axis[1] * dx + plan.axis[0] * dy))
                lock = math.atan2(plan.axis[1], plan.axis[0])
                twist = max(twist, abs(wrap_angle_scalar(body.angle - carrier.angle - lock)))
            if plan.stops is not None:
                overshoot = max(overshoot, plan.stops[0] - value, value - plan.stops[1])
        return {"joint_separation": separation, "prismatic_twist": twist, "stop_overshoot": overshoot}

    def _require_space(self) -> pymunk.Body:
        if self._space is None or self._platform is None:
            raise ValueError("reset() must be called first")
        return self._platform

    def close(self) -> None:
        """Drop the Space and its bodies (the next :meth:`reset` builds new ones)."""
        self._space = None
        self._control = self._platform = self._drive = None
        self._links = self._motors = self._handles = ()
