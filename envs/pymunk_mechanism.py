"""The robot as a pymunk mechanism: where its joints sit, what its bodies weigh, and the Space built from them.

The plant is a set of dynamic bodies with mass and inertia:

* the **platform** (chassis box, ``Platform.mass``) whose body origin and
  centre of gravity is the axle midpoint ``p_m``;
* one **link** per joint (a rod of ``Joint.length`` and ``Joint.mass``,
  centre of gravity at its middle); a revolute link's body origin is its
  joint, a prismatic link's body origin is the inner end of its sliding rod.

Drive.  A kinematic control body drags the platform through a pivot joint at
``p_m`` and a gear joint, both velocity-only constraints whose force bounds
(``drive_force``, ``drive_torque``) are the wheels' grip (the stepping is
:class:`~mobman.envs.pymunk_simulator.PymunkSimulator`'s).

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

What does not depend on the state (:class:`MechanismLayout`) is computed once
per simulator; :func:`build_mechanism` builds a Space from it at every reset.
Everything is validated before the first pymunk object exists: Chipmunk
aborts the process on a non-positive or non-finite mass instead of raising.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar, NamedTuple

import pymunk

from mobman.envs.robot import RobotDescription, check_finite, check_integer, check_number

#: Largest speed at which the drive pivot pulls p_m back onto the commanded arc [m/s]; explicit
#: sub-steps along the tangent drift outwards by (u_v h)^2 / (2 r) each.
DRIVE_CORRECTION_SPEED = 0.05
#: Fraction of a stop's penetration left uncorrected after one second [-] (Chipmunk's error_bias).
STOP_ERROR_BIAS = 1.0e-6


@dataclass(frozen=True)
class PymunkOptions:
    """Validated options of :class:`~mobman.envs.pymunk_simulator.PymunkSimulator` (its ``**options``).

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
class JointPlan:
    """Where joint ``i`` sits: carrier body (``-1`` = platform), anchor and axis in the carrier's body frame."""

    index: int
    revolute: bool
    carrier: int
    anchor: tuple[float, float]
    axis: tuple[float, float]
    stops: tuple[float, float] | None


@dataclass(frozen=True)
class LinkGeometry:
    """A link body as thin rods in its body frame: its own rod plus rods out to joints mounted off its end.

    The link's mass is spread over the rods in proportion to their lengths,
    so a torso whose arms are mounted off its axis (the dual-arm preset)
    carries the inertia of the structure that reaches the shoulders.
    """

    segments: tuple[tuple[tuple[float, float], tuple[float, float]], ...]
    mass: float
    center_of_gravity: tuple[float, float]
    moment: float


@dataclass(frozen=True)
class MechanismLayout:
    """The mechanism apart from its state: where every joint sits and what every body weighs.

    Attributes
    ----------
    plans:
        Per joint, its carrier, anchor, axis and hard stops.
    links:
        Per joint, the body of its link.
    platform_moment:
        The chassis' moment of inertia about ``p_m`` [kg m^2].
    """

    plans: tuple[JointPlan, ...]
    links: tuple[LinkGeometry, ...]
    platform_moment: float

    @classmethod
    def of(cls, robot: RobotDescription, stop_margin: float) -> MechanismLayout:
        """The layout of ``robot`` with its hard stops ``stop_margin`` outside each box limit [rad or m].

        Raises
        ------
        ValueError
            For a mass, centre of gravity or moment of inertia that Chipmunk would not take.
        """
        revolute = tuple(j.is_revolute for j in robot.joints)
        stops = tuple(
            (j.lower - stop_margin, j.upper + stop_margin) if j.lower is not None and j.upper is not None else None
            for j in robot.joints
        )
        plans = _plan_joints(robot, revolute, stops)
        links = tuple(_link_geometry(robot, plans, i) for i in range(robot.n))
        platform = robot.platform
        platform_moment = check_number(
            "platform moment of inertia",
            platform.mass * (platform.length * platform.length + platform.width * platform.width) / 12.0,
        )
        return cls(plans, links, platform_moment)


def _carrier(robot: RobotDescription, revolute: tuple[bool, ...], i: int) -> int:
    """Body that physically carries joint ``i``'s origin (``-1`` = platform).

    A joint mounted by an explicit ``mount`` on a prismatic parent is fixed
    to the body that carries that parent's origin: the mount is measured
    from the parent's joint origin, which does not slide.
    """
    parents = robot.kinematics.geometry.parent
    parent = parents[i]
    while parent >= 0 and robot.joints[i].mount is not None and not revolute[parent]:
        i, parent = parent, parents[parent]
    return parent


def body_poses(robot: RobotDescription, x: float, y: float, theta: float, q) -> list[tuple[float, float, float]]:
    """World pose ``(x, y, angle)`` of every link body's origin from the shared kinematic model."""
    kinematics = robot.kinematics
    _, angles, ends = kinematics.frames(q, theta)
    jx, jy = kinematics.joint_position(x, y, theta)
    poses = []
    for i, joint in enumerate(robot.joints):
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


def _plan_joints(
    robot: RobotDescription, revolute: tuple[bool, ...], stops: tuple[tuple[float, float] | None, ...]
) -> tuple[JointPlan, ...]:
    """Carrier, anchor and axis of every joint, in the carrier's body frame (they do not depend on ``q``)."""
    q = robot.q_star
    origins, angles, _ = robot.kinematics.frames(q, 0.0)
    jx, jy = robot.kinematics.joint_position(0.0, 0.0, 0.0)
    poses = body_poses(robot, 0.0, 0.0, 0.0, q)
    plans = []
    for i in range(robot.n):
        carrier = _carrier(robot, revolute, i)
        cx, cy, carrier_angle = (0.0, 0.0, 0.0) if carrier < 0 else poses[carrier]
        anchor = _rotate(jx + origins[i][0] - cx, jy + origins[i][1] - cy, -carrier_angle)
        axis = _rotate(math.cos(angles[i]), math.sin(angles[i]), -carrier_angle)
        plans.append(JointPlan(i, revolute[i], carrier, anchor, axis, stops[i]))
    return tuple(plans)


def _link_geometry(robot: RobotDescription, plans: tuple[JointPlan, ...], i: int) -> LinkGeometry:
    joint = robot.joints[i]
    end = (joint.length, 0.0)
    segments = [((0.0, 0.0), end)]
    for plan in plans:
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
    return LinkGeometry(
        tuple(segments),
        check_number(f"{label}.mass", mass),
        (check_finite(f"{label} centre of gravity", cog_x), check_finite(f"{label} centre of gravity", cog_y)),
        check_number(f"{label} moment of inertia", moment),
    )


class Mechanism(NamedTuple):
    """The pymunk objects of one built mechanism (see :func:`build_mechanism`)."""

    space: pymunk.Space
    control: pymunk.Body  # the kinematic body that drags the platform
    platform: pymunk.Body
    drive: pymunk.PivotJoint  # the pivot between the control body and the platform at p_m
    links: tuple[pymunk.Body, ...]  # the link of each joint
    motors: tuple[pymunk.Constraint, ...]  # the motor of each joint: a SimpleMotor, or a PinJoint servo


def build_mechanism(
    robot: RobotDescription,
    layout: MechanismLayout,
    options: PymunkOptions,
    x: float,
    y: float,
    theta: float,
    q: list[float],
) -> Mechanism:
    """A Space holding the robot at rest, the platform at ``(x, y, theta)`` and the arm at ``q``."""
    space = pymunk.Space(threaded=False)
    space.gravity = (0.0, 0.0)
    space.iterations = options.iterations

    control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
    control.position = (x, y)
    platform = pymunk.Body(robot.platform.mass, layout.platform_moment)
    platform.angle = theta
    platform.position = (x, y)
    space.add(control, platform)
    # the tank pattern: velocity-only constraints whose force bounds are the wheels' grip
    drive = pymunk.PivotJoint(control, platform, (0.0, 0.0), (0.0, 0.0))
    drive.max_bias = DRIVE_CORRECTION_SPEED
    drive.max_force = options.drive_force
    turn = pymunk.GearJoint(control, platform, 0.0, 1.0)
    turn.max_bias = 0.0
    turn.max_force = options.drive_torque
    space.add(drive, turn)

    links: list[pymunk.Body] = []
    motors: list[pymunk.Constraint] = []
    for plan, geometry, (bx, by, angle) in zip(
        layout.plans, layout.links, body_poses(robot, x, y, theta, q), strict=True
    ):
        body = pymunk.Body(geometry.mass, geometry.moment)
        # centre of gravity and angle first: Chipmunk turns a body about its centre of gravity
        body.center_of_gravity = geometry.center_of_gravity
        body.angle = angle
        body.position = (bx, by)
        space.add(body)
        links.append(body)
        carrier = platform if plan.carrier < 0 else links[plan.carrier]
        motor: pymunk.Constraint
        stop: pymunk.Constraint
        if plan.revolute:
            motor = pymunk.SimpleMotor(carrier, body, 0.0)
            motor.max_force = options.joint_torque
            constraints = [pymunk.PivotJoint(carrier, body, plan.anchor, (0.0, 0.0)), motor]
            if plan.stops is not None:
                stop = pymunk.RotaryLimitJoint(carrier, body, plan.stops[0], plan.stops[1])
                stop.error_bias = STOP_ERROR_BIAS
                constraints.append(stop)
        else:
            assert plan.stops is not None, "a prismatic joint is bounded"
            lower, upper = plan.stops
            ax, ay = plan.axis
            # motor and stop act along one line from a point behind the stroke, so their
            # lengths never reach zero; the groove keeps the rod on that line
            back = abs(lower) + abs(upper) + 1.0
            behind = (plan.anchor[0] - back * ax, plan.anchor[1] - back * ay)
            beyond = (plan.anchor[0] + (upper + back) * ax, plan.anchor[1] + (upper + back) * ay)
            stop = pymunk.SlideJoint(carrier, body, behind, (0.0, 0.0), back + lower, back + upper)
            stop.error_bias = STOP_ERROR_BIAS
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
    return Mechanism(space, control, platform, drive, tuple(links), tuple(motors))


def _rotate(x: float, y: float, angle: float) -> tuple[float, float]:
    c, s = math.cos(angle), math.sin(angle)
    return (c * x - s * y, s * x + c * y)


def validate_physical(robot: RobotDescription) -> None:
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
