"""The pymunk operations of the simulator's step loop, bound to Chipmunk's C functions where they can be.

A control step is Python around ``substeps`` Chipmunk steps, so the loop calls
the few operations it needs through an :class:`Access` binding:
:data:`NATIVE_ACCESS` (the C functions, checked at import) where this pymunk
exposes them, else :data:`PUBLIC_ACCESS`.  :func:`bind_handles` takes the
handles a binding is called with from a built mechanism.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import pymunk


class Access(NamedTuple):
    """The pymunk operations of the step loop, each called as ``function(handle, *values)``.

    Two bindings exist: :data:`PUBLIC_ACCESS`, the property getters and
    setters of pymunk's classes called with the pymunk objects themselves,
    and :data:`NATIVE_ACCESS`, the Chipmunk C functions those properties
    wrap, called with the C pointers they hold.  The native binding skips a
    Python frame (two for setters, which pass through pymunk's typing
    ``__setattr__``) and a ``Vec2d`` per call; it is used only after
    :func:`native_access` has checked it against the public one.  Vector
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


def _getter(attribute: Any) -> Callable[[Any], Any]:
    """The getter of a property read off its class (pymunk's typing presents its properties as their methods)."""
    return attribute.fget


def _setter(attribute: Any) -> Callable[[Any, Any], None]:
    """The setter of a property read off its class."""
    return attribute.fset


PUBLIC_ACCESS = Access(
    step=pymunk.Space.step,
    get_position=_getter(pymunk.Body.position),
    get_velocity=_getter(pymunk.Body.velocity),
    get_angle=_getter(pymunk.Body.angle),
    get_angular_velocity=_getter(pymunk.Body.angular_velocity),
    set_position=_setter(pymunk.Body.position),
    set_velocity=_setter(pymunk.Body.velocity),
    set_angle=_setter(pymunk.Body.angle),
    set_angular_velocity=_setter(pymunk.Body.angular_velocity),
    set_motor_rate=_setter(pymunk.SimpleMotor.rate),
    set_max_bias=_setter(pymunk.Constraint.max_bias),
    set_pin_distance=_setter(pymunk.PinJoint.distance),
    set_pivot_anchor_a=_setter(pymunk.PivotJoint.anchor_a),
    handle=lambda item: item,
)


def native_handle(item: Any) -> Any:
    """The Chipmunk pointer a pymunk Space, Body or Constraint wraps."""
    if isinstance(item, pymunk.Space):
        return item._space
    if isinstance(item, pymunk.Body):
        return item._body
    return item._constraint


def native_access() -> Access | None:
    """Chipmunk's C functions behind the properties of :data:`PUBLIC_ACCESS`, or ``None``.

    ``None`` when this pymunk does not expose them as its 7.x releases do, or
    when a probe Space read and written through them disagrees with the
    public properties.
    """
    try:
        from pymunk._chipmunk_cffi import lib

        access = Access(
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
            handle=native_handle,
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


NATIVE_ACCESS = native_access()


class Handles(NamedTuple):
    """What an :class:`Access` binding is called with for one built mechanism (see :func:`bind_handles`)."""

    space: Any
    control: Any  # the kinematic body that drags the platform
    drive: Any  # the pivot joint between the control body and the platform
    bodies: tuple  # the platform, then the link of each joint
    motors: tuple  # the motor of each joint


def bind_handles(access: Access, space, control, drive, bodies, motors) -> Handles:
    """The handles of ``access`` for a Space, its control body and drive, its bodies and its joint motors."""
    handle = access.handle
    return Handles(
        handle(space),
        handle(control),
        handle(drive),
        tuple(handle(b) for b in bodies),
        tuple(handle(m) for m in motors),
    )
