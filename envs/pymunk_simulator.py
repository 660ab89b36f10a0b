"""Rigid-body physics backend of System 1 on pymunk (Chipmunk 2D), top-down, zero gravity.

The plant is a set of dynamic bodies with mass and inertia:

* the **platform** (chassis box, ``Platform.mass``) whose body origin and
  centre of gravity is the axle midpoint ``p_m``;
* one **link** per joint (a rod of ``Joint.length`` and ``Joint.mass``,
  centre of gravity at its middle); a revolute link's body origin is its
  joint, a prismatic link's body origin is the inner end of its sliding rod.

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

Joints.  A revolute joint is a pivot joint driven by a ``SimpleMotor`` at the
commanded rate; a prismatic joint is a groove joint plus a gear joint that
locks the relative rotation, driven along the groove by a pin joint used as a
linear velocity servo (its bias, clamped to ``|u_q|`` by ``max_bias``, is the
target relative speed).  Every motor has a finite ``max_force``.  A box-limited
joint meets a hard stop ``stop_margin`` outside ``F``: a ``RotaryLimitJoint``
for a revolute joint, a ``SlideJoint`` along the groove for a prismatic one.
The bodies carry explicit masses and moments and no collision shapes: nothing
in the Space collides with the robot and the robot does not collide with
itself, so shapes would only cost collision detection every sub-step.

Speed.  A control step is Python around ``substeps`` Chipmunk steps, so the
loop talks to Chipmunk through :class:`_Access`: the C functions behind the
pymunk properties it sets and reads (the public properties where this pymunk
does not expose them), bound once per Space, on floats rather than ``Vec2d``.

Everything is validated before the first pymunk object exists: Chipmunk
aborts the process on a non-positive or non-finite mass instead of raising.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar, NamedTuple

import pymunk

from mobman.envs.robot import RobotDescription, check_finite, check_integer, check_number, wrap_angle_scalar


@dataclass(frozen=True)
class PymunkOptions:
    """Validated options of :class:`PymunkSimulator` (its ``**options``).

    Attributes
    ----------
    substeps:
        Physics sub-steps per control step (``dt / substeps`` each); 1 to :attr:`MAX_SUBSTEPS`.
    iterations:
        Chipmunk solver iterations per sub-step; 1 to :attr:`MAX_ITERATIONS`.
    drive_force:
        Largest force the wheels transmit to the ground [N]: traction along
        the heading and lateral friction against side slip.
    drive_torque:
        Largest torque the differential drive applies about ``p_m`` [N m].
    joint_torque:
        Torque bound of every revolute joint motor [N m].
    joint_force:
        Force bound of every prismatic joint motor [N].
    """

    substeps: int = 4
    iterations: int = 20
    drive_force: float = 5000.0
    drive_torque: float = 2000.0
    joint_torque: float = 500.0
    joint_force: float = 1000.0

    #: Most sub-steps per control step accepted (each costs a Chipmunk step) [-].
    MAX_SUBSTEPS: ClassVar[int] = 1000
    #: Most solver iterations per sub-step accepted (Chipmunk stores them in a C int) [-].
    MAX_ITERATIONS: ClassVar[int] = 10_000

    def __post_init__(self) -> None:
        object.__setattr__(self, "substeps", check_integer("substeps", self.substeps, 1, self.MAX_SUBSTEPS))
        object.__setattr__(self, "iterations", check_integer("iterations", self.iterations, 1, self.MAX_ITERATIONS))
        for name in ("drive_force", "drive_torque", "joint_torque", "joint_force"):
            object.__setattr__(self, name, check_number(name, getattr(self, name)))

    @classmethod
    def from_kwargs(cls, options: dict) -> PymunkOptions:
        """Build from keyword options, naming unknown keys in a ``ValueError``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(str(key) for key in options if key not in known)
        if unknown:
            raise ValueError(f"unknown pymunk backend options {unknown}; known: {sorted(known)}")
        return cls(**options)


@dataclass(frozen=True)
class _JointPlan:
    """Where joint ``i`` sits: carrier body (``-1`` = platform), anchor and axis in the carrier's body frame."""

    index: int
    revolute: bool
    carrier: int
    anchor: tuple[float, float]
    axis: tuple[float, float]
    stops: tuple[float, float] | None


@dataclass(frozen=True)
class _LinkGeometry:
    """A link body as thin rods in its body frame: its own rod plus rods out to joints mounted off its end.

    The link's mass is spread over the rods in proportion to their lengths,
    so a torso whose arms are mounted off its axis (the dual-arm preset)
    carries the inertia of the structure that reaches the shoulders.
    """

    segments: tuple[tuple[tuple[float, float], tuple[float, float]], ...]
    mass: float
    center_of_gravity: tuple[float, float]
    moment: float


class _Servo(NamedTuple):
    """One joint as the servo loop reads it (unpacked in that order)."""

    index: int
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


class _Access(NamedTuple):
    """The pymunk operations of the step loop, each called as ``function(handle, *values)``.

    Two bindings exist: :data:`_PUBLIC_ACCESS`, the property getters and
    setters of pymunk's classes called with the pymunk objects themselves,
    and :data:`_NATIVE_ACCESS`, the Chipmunk C functions those properties
    wrap, called with the C pointers they hold.  The native binding skips a
    Python frame (two for setters, which pass through pymunk's typing
    ``__setattr__``) and a ``Vec2d`` per call; it is used only after
    :func:`_native_access` has checked it against the public one.  Vector
    getters return objects with ``.x`` and ``.y``; vector setters take
    ``(x, y)`` tuples.  ``step`` bypasses ``Space.step``'s Python bookkeeping
    (mass checks of newly added bodies, deferred additions and removals,
    post-step callbacks), none of which this simulator uses: every mass and
    moment is validated before it reaches pymunk and nothing is added,
    removed or called back during a step.
    """

    step: Callable[[Any, float], None]
    get_position: Callable[[Any], Any]
    get_velocity: Callable[[Any], Any]
    get_angle: Callable[[Any], float]
    get_angular_velocity: Callable[[Any], float]
    set_position: Callable[[Any, tuple[float, float]], None]
    set_velocity: Callable[[Any, tuple[float, float]], None]
    set_angle: Callable[[Any, float], None]
    set_angular_velocity: Callable[[Any, float], None]
    set_motor_rate: Callable[[Any, float], None]
    set_max_bias: Callable[[Any, float], None]
    set_pin_distance: Callable[[Any, float], None]
    set_pivot_anchor_a: Callable[[Any, tuple[float, float]], None]
    handle: Callable[[Any], Any]


_PUBLIC_ACCESS = _Access(
    step=pymunk.Space.step,
    get_position=pymunk.Body.position.fget,
    get_velocity=pymunk.Body.velocity.fget,
    get_angle=pymunk.Body.angle.fget,
    get_angular_velocity=pymunk.Body.angular_velocity.fget,
    set_position=pymunk.Body.position.fset,
    set_velocity=pymunk.Body.velocity.fset,
    set_angle=pymunk.Body.angle.fset,
    set_angular_velocity=pymunk.Body.angular_velocity.fset,
    set_motor_rate=pymunk.SimpleMotor.rate.fset,
    set_max_bias=pymunk.Constraint.max_bias.fset,
    set_pin_distance=pymunk.PinJoint.distance.fset,
    set_pivot_anchor_a=pymunk.PivotJoint.anchor_a.fset,
    handle=lambda item: item,
)


def _native_handle(item: Any) -> Any:
    """The Chipmunk pointer a pymunk Space, Body or Constraint wraps."""
    if isinstance(item, pymunk.Space):
        return item._space
    if isinstance(item, pymunk.Body):
        return item._body
    return item._constraint


def _native_access() -> _Access | None:
    """Chipmunk's C functions behind the properties of :data:`_PUBLIC_ACCESS`, or ``None``.

    ``None`` when this pymunk does not expose them as its 7.x releases do, or
    when a probe Space read and written through them disagrees with the
    public properties.
    """
    try:
        from pymunk._chipmunk_cffi import lib

        access = _Access(
            step=lib.cpSpaceStep,
            get_position=lib.cpBodyGetPosition,
            get_velocity=lib.cpBodyGetVelocity,
            get_angle=lib.cpBodyGetAngle,
            get_angular_velocity=lib.cpBodyGetAngularVelocity,
            set_position=lib.cpBodySetPosition,
            set_velocity=lib.cpBodySetVelocity,
            set_angle=lib.cpBodySetAngle,
            set_angular_velocity=lib.cpBodySetAngularVelocity,
            set_motor_rate=lib.cpSimpleMotorSetRate,
            set_max_bias=lib.cpConstraintSetMaxBias,
            set_pin_distance=lib.cpPinJointSetDist,
            set_pivot_anchor_a=lib.cpPivotJointSetAnchorA,
            handle=_native_handle,
        )
        space = pymunk.Space()
        body = pymunk.Body(2.0, 3.0)
        body.center_of_gravity = (0.25, -0.5)
        anchor = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        motor = pymunk.SimpleMotor(anchor, body, 0.0)
        pin = pymunk.PinJoint(anchor, body)
        pivot = pymunk.PivotJoint(anchor, body, (0.0, 0.0), (0.0, 0.0))
        space.add(body, anchor, motor, pin, pivot)
        h = access.handle
        access.set_position(h(body), (1.5, -2.5))
        access.set_velocity(h(body), (0.75, 0.125))
        access.set_angle(h(body), 0.625)
        access.set_angular_velocity(h(body), -1.25)
        access.set_motor_rate(h(motor), 0.375)
        access.set_max_bias(h(pin), 4.5)
        access.set_pin_distance(h(pin), 2.25)
        access.set_pivot_anchor_a(h(pivot), (0.5, 0.25))
        access.step(h(space), 0.01)
        position, velocity = access.get_position(h(body)), access.get_velocity(h(body))
        native = (
            (position.x, position.y, velocity.x, velocity.y),
            (access.get_angle(h(body)), access.get_angular_velocity(h(body))),
        )
        public = (tuple(body.position) + tuple(body.velocity), (body.angle, body.angular_velocity))
        written = (motor.rate, pin.max_bias, pin.distance, tuple(pivot.anchor_a))
    except (ImportError, AttributeError, TypeError):
        return None
    if native != public or written != (0.375, 4.5, 2.25, (0.5, 0.25)):
        return None
    return access


_NATIVE_ACCESS = _native_access()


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
    #: Largest speed at which the drive pivot pulls p_m back onto the commanded arc [m/s]; explicit
    #: sub-steps along the tangent drift outwards by (u_v h)^2 / (2 r) each.
    DRIVE_CORRECTION_SPEED = 0.05
    #: Gain of the prismatic servos' position loop on the integral of u_q [1/s].
    FOLLOWING_GAIN = 5.0
    #: Fraction of a stop's penetration left uncorrected after one second [-] (Chipmunk's error_bias).
    STOP_ERROR_BIAS = 1.0e-6

    def __init__(self, robot: RobotDescription, stop_margin: float = 0.1, **options) -> None:
        if not isinstance(robot, RobotDescription):
            raise ValueError(f"robot must be a RobotDescription, got {robot!r}")
        self.options = PymunkOptions.from_kwargs(options)
        _validate_physical(robot)
        self.robot = robot
        self.stop_margin = check_number("stop_margin", stop_margin, positive=False)
        self._revolute = tuple(j.is_revolute for j in robot.joints)
        self._stops = tuple(
            (j.lower - self.stop_margin, j.upper + self.stop_margin) if j.is_limited else None for j in robot.joints
        )
        self._parent = tuple(
            -1 if i == 0 else (i - 1 if j.parent is None else j.parent) for i, j in enumerate(robot.joints)
        )
        self._plans = self._plan_joints()
        self._geometry = tuple(self._link_geometry(i) for i in range(robot.n))
        platform = robot.platform
        self._platform_moment = check_number(
            "platform moment of inertia",
            platform.mass * (platform.length * platform.length + platform.width * platform.width) / 12.0,
        )
        self._input_size = 2 + robot.n
        self._rate_limits = tuple(self.BLOW_UP_FACTOR * float(b) for b in robot.input_bounds)
        self._joint_bounds = tuple(float(b) for b in robot.input_bounds[2:])
        self._servos = tuple(
            _Servo(i, self._revolute[i], *(stops if stops is not None else (-math.inf, math.inf)), bound)
            for i, (stops, bound) in enumerate(zip(self._stops, self._joint_bounds, strict=True))
        )
        self._readers = tuple(
            _Reader(
                plan.index + 1,
                plan.carrier + 1,
                plan.revolute,
                *plan.anchor,
                *plan.axis,
                *((0.0, 0.0) if plan.carrier < 0 else self._geometry[plan.carrier].center_of_gravity),
            )
            for plan in self._plans
        )
        self._set_points: list[float] = []
        self._space: pymunk.Space | None = None
        self._control = self._platform = self._drive = None
        self._links: tuple[pymunk.Body, ...] = ()
        self._motors: tuple[pymunk.Constraint, ...] = ()
        self._access = _NATIVE_ACCESS or _PUBLIC_ACCESS
        self._handles: tuple = ()
        self._pose = (0.0, 0.0, 0.0)
        self._q: tuple[float, ...] = (0.0,) * robot.n
        self._raw: tuple[float, ...] = (0.0,) * (3 + robot.n)
        self.physics_error: str | None = None

    # ---------------------------------------------------------- mechanism
    def _carrier(self, i: int) -> int:
        """Body that physically carries joint ``i``'s origin (``-1`` = platform).

        A joint mounted by an explicit ``mount`` on a prismatic parent is fixed
        to the body that carries that parent's origin: the mount is measured
        from the parent's joint origin, which does not slide.
        """
        parent = self._parent[i]
        while parent >= 0 and self.robot.joints[i].mount is not None and not self._revolute[parent]:
            i, parent = parent, self._parent[parent]
        return parent

    def _body_poses(self, x: float, y: float, theta: float, q) -> list[tuple[float, float, float]]:
        """World pose ``(x, y, angle)`` of every link body's origin from the shared kinematic model."""
        kinematics = self.robot.kinematics
        _, angles, ends = kinematics.frames(q, theta)
        jx, jy = kinematics.joint_position(x, y, theta)
        poses = []
        for i, joint in enumerate(self.robot.joints):
            # the joint (revolute) or the inner end of the sliding rod (prismatic): `length` behind the link end
            angle = angles[i]
            poses.append(
                (
                    jx + ends[i][0] - joint.length * math.cos(angle),
                    jy + ends[i][1] - joint.length * math.sin(angle),
                    angle,
                )
            )
        return poses

    def _plan_joints(self) -> tuple[_JointPlan, ...]:
        """Carrier, anchor and axis of every joint, in the carrier's body frame (they do not depend on ``q``)."""
        robot = self.robot
        q = robot.q_star
        origins, angles, _ = robot.kinematics.frames(q, 0.0)
        jx, jy = robot.kinematics.joint_position(0.0, 0.0, 0.0)
        poses = self._body_poses(0.0, 0.0, 0.0, q)
        plans = []
        for i in range(robot.n):
            carrier = self._carrier(i)
            cx, cy, carrier_angle = (0.0, 0.0, 0.0) if carrier < 0 else poses[carrier]
            anchor = _rotate(jx + origins[i][0] - cx, jy + origins[i][1] - cy, -carrier_angle)
            axis = _rotate(math.cos(angles[i]), math.sin(angles[i]), -carrier_angle)
            plans.append(_JointPlan(i, self._revolute[i], carrier, anchor, axis, self._stops[i]))
        return tuple(plans)

    def _link_geometry(self, i: int) -> _LinkGeometry:
        joint = self.robot.joints[i]
        end = (joint.length, 0.0)
        segments = [((0.0, 0.0), end)]
        for plan in self._plans:
            if plan.carrier != i:
                continue
            ax, ay = plan.anchor
            off_end = math.hypot(ax - end[0], ay - end[1]) > 1e-9
            if off_end and math.hypot(ax, ay) > 1e-9:
                segments.append(((0.0, 0.0), (ax, ay)))
        lengths = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in segments]
        total = sum(lengths)
        mass = joint.mass
        cog_x = sum(w * 0.5 * (a[0] + b[0]) for w, (a, b) in zip(lengths, segments, strict=True)) / total
        cog_y = sum(w * 0.5 * (a[1] + b[1]) for w, (a, b) in zip(lengths, segments, strict=True)) / total
        moment = 0.0
        for length, (a, b) in zip(lengths, segments, strict=True):
            rod_mass = mass * length / total
            mid_x, mid_y = 0.5 * (a[0] + b[0]) - cog_x, 0.5 * (a[1] + b[1]) - cog_y
            # a thin rod about its middle, moved to the link's centre of gravity
            moment += rod_mass * (length * length / 12.0 + mid_x * mid_x + mid_y * mid_y)
        label = f"joints[{i}]"
        return _LinkGeometry(
            tuple(segments),
            check_number(f"{label}.mass", mass),
            (check_finite(f"{label} centre of gravity", cog_x), check_finite(f"{label} centre of gravity", cog_y)),
            check_number(f"{label} moment of inertia", moment),
        )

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
        for i, value in enumerate(q_start):
            if self._revolute[i] and self._stops[i] is None:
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
        stop = self._stops[i]
        if stop is None:
            return value
        return stop[0] if value < stop[0] else stop[1] if value > stop[1] else value

    def _build(self, x: float, y: float, theta: float, q: list[float]) -> None:
        robot, options = self.robot, self.options
        space = pymunk.Space(threaded=False)
        space.gravity = (0.0, 0.0)
        space.iterations = options.iterations

        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = (x, y)
        platform = pymunk.Body(robot.platform.mass, self._platform_moment)
        platform.angle = theta
        platform.position = (x, y)
        space.add(control, platform)
        # the tank pattern: velocity-only constraints whose force bounds are the wheels' grip
        drive = pymunk.PivotJoint(control, platform, (0.0, 0.0), (0.0, 0.0))
        drive.max_bias = self.DRIVE_CORRECTION_SPEED
        drive.max_force = options.drive_force
        turn = pymunk.GearJoint(control, platform, 0.0, 1.0)
        turn.max_bias = 0.0
        turn.max_force = options.drive_torque
        space.add(drive, turn)

        links: list[pymunk.Body] = []
        motors: list[pymunk.Constraint] = []
        for plan, geometry, (bx, by, angle) in zip(
            self._plans, self._geometry, self._body_poses(x, y, theta, q), strict=True
        ):
            body = pymunk.Body(geometry.mass, geometry.moment)
            # centre of gravity and angle first: Chipmunk turns a body about its centre of gravity
            body.center_of_gravity = geometry.center_of_gravity
            body.angle = angle
            body.position = (bx, by)
            space.add(body)
            links.append(body)
            carrier = platform if plan.carrier < 0 else links[plan.carrier]
            if plan.revolute:
                motor = pymunk.SimpleMotor(carrier, body, 0.0)
                motor.max_force = options.joint_torque
                constraints = [pymunk.PivotJoint(carrier, body, plan.anchor, (0.0, 0.0)), motor]
                if plan.stops is not None:
                    stop = pymunk.RotaryLimitJoint(carrier, body, plan.stops[0], plan.stops[1])
                    stop.error_bias = self.STOP_ERROR_BIAS
                    constraints.append(stop)
            else:
                lower, upper = plan.stops
                ax, ay = plan.axis
                # motor and stop act along one line from a point behind the stroke, so their
                # lengths never reach zero; the groove keeps the rod on that line
                back = abs(lower) + abs(upper) + 1.0
                behind = (plan.anchor[0] - back * ax, plan.anchor[1] - back * ay)
                beyond = (plan.anchor[0] + (upper + back) * ax, plan.anchor[1] + (upper + back) * ay)
                stop = pymunk.SlideJoint(carrier, body, behind, (0.0, 0.0), back + lower, back + upper)
                stop.error_bias = self.STOP_ERROR_BIAS
                # a linear motor: the pin's bias, clamped to the speed by max_bias, is its target speed
                motor = pymunk.PinJoint(carrier, body, behind, (0.0, 0.0))
                motor.max_bias = 0.0
                motor.max_force = options.joint_force
                constraints = [
                    pymunk.GrooveJoint(carrier, body, behind, beyond, (0.0, 0.0)),
                    pymunk.GearJoint(carrier, body, angle - carrier.angle, 1.0),
                    stop,
                    motor,
                ]
            for constraint in constraints:
                constraint.collide_bodies = False
                space.add(constraint)
            motors.append(motor)

        self._space = space
        self._control = control
        self._platform = platform
        self._drive = drive
        self._links = tuple(links)
        self._motors = tuple(motors)
        self._handles = self._bind_handles()

    def _bind_handles(self) -> tuple:
        """Chipmunk handles of the Space, the drive and every body and motor, for :attr:`_access`."""
        handle = self._access.handle
        return (
            handle(self._space),
            handle(self._control),
            handle(self._drive),
            tuple(handle(body) for body in (self._platform, *self._links)),
            tuple(handle(motor) for motor in self._motors),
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
        if self._space is None:
            raise ValueError("reset() must be called first")
        return self._platform

    def close(self) -> None:
        """Drop the Space and its bodies (the next :meth:`reset` builds new ones)."""
        self._space = None
        self._control = self._platform = self._drive = None
        self._links = self._motors = self._handles = ()


def _rotate(x: float, y: float, angle: float) -> tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    return (c * x - s * y, s * x + c * y)


def _validate_physical(robot: RobotDescription) -> None:
    """Re-check what Chipmunk needs: a description can be altered after its own validation.

    Chipmunk aborts the process (no Python exception) on a non-positive or
    non-finite mass or moment, so nothing reaches pymunk unchecked.
    """
    platform = robot.platform
    for name in ("mass", "length", "width", "max_speed", "max_turn_rate"):
        check_number(f"Platform.{name}", getattr(platform, name))
    check_finite("axle_offset", robot.axle_offset)
    for i, joint in enumerate(robot.joints):
        for name in ("mass", "length", "max_velocity"):
            check_number(f"joints[{i}].{name}", getattr(joint, name))
        if joint.is_limited:
            lower = check_finite(f"joints[{i}].lower", joint.lower)
            upper = check_finite(f"joints[{i}].upper", joint.upper)
            if not lower < upper:
                raise ValueError(f"joints[{i}] limits must satisfy lower < upper, got ({lower!r}, {upper!r})")
        elif not joint.is_revolute:
            raise ValueError(f"joints[{i}] is prismatic and must be bounded, got no limits")
        if joint.mount is not None:
            for value in joint.mount:
                check_finite(f"joints[{i}].mount", value)
