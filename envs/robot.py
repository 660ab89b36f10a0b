"""Validated, frozen description of a planar mobile manipulator.

A :class:`RobotDescription` is the single source of truth about a robot: the
unicycle platform, the kinematic tree of the arm, the feasible joint set
``F = {g(q) <= 0}`` (equation 4 of the paper), the desired operating
configuration ``q*``, the input bounds of equation (8) and the physical
parameters a physics backend needs.  Everything is checked at construction, so
nothing reaches a simulator before it is validated.

Conventions (see the paper's nomenclature):

* ``R = R(theta)`` rotates the inertial frame into the platform frame;
  ``R e1`` is the heading and ``R e2`` the platform's left.
* ``p_m`` is the midpoint of the drive-wheel axle, ``p_j`` the first joint,
  ``p_e`` the operational point (end effector).
* The first joint is revolute and sits on the axle line:
  ``p_jm = d R e2`` with ``d = axle_offset`` (Assumption 1, see the derivation
  in the docs for why the axle line is the line the paper means).
* Joint ``i`` rotates (revolute) or translates (prismatic) the frame of its
  link; the link extends ``length`` (plus ``q_i`` for a prismatic joint) along
  the link frame's x axis.  A joint is mounted at a point of its parent's link
  frame, by default the end of the parent's link, so chains and trees (the
  dual-arm torso) share one description.

The models built from a description, :mod:`mobman.envs.kinematics` and
:mod:`mobman.envs.feasible_set`, read only its fields and import nothing from
this module: the description builds them once (``kinematics``,
``feasible_set``) and checks ``q*`` with them, so the imports run one way.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np

from mobman.envs.feasible_set import FeasibleSet
from mobman.envs.kinematics import Kinematics

JointKind = Literal["revolute", "prismatic"]

#: Largest ||J^dagger(q*)|| accepted for the operating configuration q* [1/m].
Q_STAR_MAX_JPINV_NORM = 1.0e3


def format_value(value) -> str:
    """``repr(value)`` for an error message, with integers beyond the float range written as ``1e+400``.

    Python refuses to print an integer of more than 4300 digits, and one of
    400 digits says less than its order of magnitude, so such integers (also
    inside lists and tuples) are shown by their leading digits and exponent.
    """
    if isinstance(value, numbers.Integral) and not isinstance(value, bool):
        number = int(value)
        try:
            float(number)
        except OverflowError:
            exponent = math.floor(math.log10(abs(number)))
            mantissa = 10.0 ** (math.log10(abs(number)) - exponent)
            return f"{'-' if number < 0 else ''}{mantissa:.6g}e+{exponent}"
        return repr(value)
    if isinstance(value, (list, tuple)) and len(value) <= 64:
        items = ", ".join(format_value(item) for item in value)
        return f"[{items}]" if isinstance(value, list) else f"({items}{',' if len(value) == 1 else ''})"
    try:
        return repr(value)
    except ValueError:  # a container holding an integer too long to print
        return f"<{type(value).__name__} too large to print>"


def check_finite(label: str, value) -> float:
    """``value`` as a float; ``ValueError`` naming ``label`` unless it is a finite real number.

    Python and numpy numbers are accepted (``numbers.Real``); ``bool``, strings
    and ``None`` are not, so a misplaced flag or text never passes as ``1.0``.
    An integer beyond the float range (``10**400``) is refused like ``inf``,
    with ``ValueError`` rather than Python's ``OverflowError``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{label} must be a finite number, got {format_value(value)}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise ValueError(f"{label} must be a finite number, got {format_value(value)}")
    return number


def check_number(label: str, value, positive: bool = True) -> float:
    """:func:`check_finite`, and also > 0 (``positive``) or >= 0; the error names ``label`` and the value."""
    number = check_finite(label, value)
    if not (number > 0.0 if positive else number >= 0.0):
        raise ValueError(f"{label} must be {'> 0' if positive else '>= 0'}, got {format_value(value)}")
    return number


def check_at_most(label: str, value, bound: float, unit: str = "") -> float:
    """:func:`check_number` (>= 0) and also ``<= bound``; the error names ``label``, the bound and the value."""
    number = check_number(label, value, positive=False)
    if number > bound:
        raise ValueError(f"{label} must be <= {bound:g}{' ' + unit if unit else ''}, got {format_value(value)}")
    return number


def check_integer(label: str, value, lower: int, upper: int | None = None) -> int:
    """``value`` as an int in ``[lower, upper]``; ``ValueError`` naming ``label`` and the value otherwise.

    Python and numpy integers are accepted (``numbers.Integral``); ``bool``,
    floats (even ``2.0``), strings and ``None`` are not.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{label} must be an integer, got {format_value(value)}")
    number = int(value)
    if number < lower or (upper is not None and number > upper):
        bounds = f">= {lower}" if upper is None else f"in [{lower}, {upper}]"
        raise ValueError(f"{label} must be an integer {bounds}, got {format_value(value)}")
    return number


def check_flag(label: str, value) -> bool:
    """``value`` as a bool; ``ValueError`` naming ``label`` unless it is ``True`` or ``False``.

    numpy booleans are accepted; text such as ``"false"`` (truthy in Python),
    numbers and ``None`` are not.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{label} must be True or False, got {value!r}")
    return bool(value)


@dataclass(frozen=True)
class Joint:
    """One joint of the arm and the link it moves.

    Parameters
    ----------
    kind:
        ``"revolute"`` (q in [rad]) or ``"prismatic"`` (q in [m]).
    length:
        Fixed length of the link after the joint [m]; a prismatic joint adds
        ``q`` to it.  Must be > 0.
    lower, upper:
        Box limits of ``q`` (part of ``F``); ``None`` for an unlimited revolute
        joint.  Revolute limits lie in [-pi, pi]; prismatic joints must be
        bounded (Assumption 1).
    parent:
        Index of the joint whose link carries this one; ``None`` means the
        previous joint in the list (a serial chain).  Joint 0 has no parent.
    mount:
        Mounting point ``(x, y)`` in the parent's link frame [m] (a
        prismatic parent's link frame slides with its ``q``); ``None`` means
        the end of the parent's link.
    max_velocity:
        Input bound ``U_qi`` of equation (8) [rad/s] or [m/s].
    mass:
        Link mass for physics backends [kg].
    name:
        Label used in plots and error messages.
    """

    kind: JointKind
    length: float
    lower: float | None = None
    upper: float | None = None
    parent: int | None = None
    mount: tuple[float, float] | None = None
    max_velocity: float = 2.0
    mass: float = 1.0
    name: str = ""

    @property
    def is_revolute(self) -> bool:
        return self.kind == "revolute"

    @property
    def is_limited(self) -> bool:
        return self.lower is not None or self.upper is not None


@dataclass(frozen=True)
class Platform:
    """The differential-drive platform (a unicycle, equation 7).

    Attributes
    ----------
    max_speed:
        ``U_v``, bound on the forward speed [m/s].
    max_turn_rate:
        ``U_omega``, bound on the turn rate [rad/s].
    length, width:
        Size of the rectangular chassis, centred on the axle midpoint [m].
    wheel_radius:
        Radius of the drawn / simulated drive wheels [m].
    mass:
        Chassis mass [kg].
    """

    max_speed: float = 1.0
    max_turn_rate: float = 2.0
    length: float = 0.6
    width: float = 0.4
    wheel_radius: float = 0.08
    mass: float = 10.0

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_turn_rate", "length", "width", "wheel_radius", "mass"):
            check_number(f"Platform.{name}", getattr(self, name))


@dataclass(frozen=True)
class RobotDescription:
    """A planar mobile manipulator satisfying Assumption 1 of the paper.

    Parameters
    ----------
    joints:
        The arm's joints; joint 0 is the revolute joint on the axle line and is
        unconstrained.
    q_star:
        Desired operating configuration ``q*`` (shape ``(n,)``): inside ``F``
        and away from singularities.
    axle_offset:
        ``d`` in ``p_jm = d R e2`` [m]: signed lateral offset of the first
        joint from the axle midpoint along the axle line.
    first_joint_position:
        Alternative to ``axle_offset``: the first joint's position ``(x, y)``
        in the platform frame.  Only ``x == 0`` (on the axle line) is valid;
        the field exists so that a wrong design is refused with a clear error.
    tips:
        ``((joint_index, weight), ...)``: the operational point is the weighted
        mean of the ends of these links.  ``None`` means the end of the last
        joint's link.  Weights are positive and sum to 1.
    linear_A, linear_b:
        Optional linear part of ``F``: ``A q <= b`` (shapes ``(m, n)``,
        ``(m,)``).  The column of joint 0 must be zero.
    constraint:
        Optional general part of ``F``: a callable ``g(q) -> array`` with
        ``F = {g(q) <= 0}``.  Its distance to ``F^c`` is a first-order estimate.
    platform:
        The platform's bounds and physical parameters.
    name:
        Preset or user label.
    """

    joints: tuple[Joint, ...]
    q_star: tuple[float, ...]
    axle_offset: float = 0.0
    first_joint_position: tuple[float, float] | None = None
    tips: tuple[tuple[int, float], ...] | None = None
    linear_A: tuple[tuple[float, ...], ...] | None = None
    linear_b: tuple[float, ...] | None = None
    constraint: Callable[[np.ndarray], np.ndarray] | None = field(default=None, compare=False)
    platform: Platform = field(default_factory=Platform)
    name: str = "custom"

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not _is_sequence(self.joints):
            raise ValueError(f"joints must be a sequence of Joint, got {format_value(self.joints)}")
        joints = tuple(self.joints)
        if len(joints) < 2:
            raise ValueError(f"joints must hold at least 2 joints to place a point in the plane, got {len(joints)}")
        set_(self, "joints", joints)
        self._validate_joints()
        self._validate_first_joint()
        set_(self, "tips", self._validated_tips())
        self._validate_linear()
        if not _is_sequence(self.q_star):
            raise ValueError(f"q_star must be a sequence of {self.n} numbers, got {format_value(self.q_star)}")
        if len(self.q_star) != self.n:
            raise ValueError(f"q_star must have {self.n} entries, got {len(self.q_star)}")
        q_star = tuple(check_finite(f"q_star[{i}]", v) for i, v in enumerate(self.q_star))
        set_(self, "q_star", q_star)
        if not isinstance(self.platform, Platform):
            raise ValueError(f"platform must be a Platform, got {self.platform!r}")
        if not isinstance(self.name, str):
            raise ValueError(f"name must be a string, got {format_value(self.name)}")
        if self.constraint is not None and not callable(self.constraint):
            raise ValueError(f"constraint must be a callable g(q) or None, got {format_value(self.constraint)}")
        self._validate_q_star()

    # ------------------------------------------------------------------ checks
    def _validate_joints(self) -> None:
        for i, joint in enumerate(self.joints):
            label = f"joints[{i}]"
            if not isinstance(joint, Joint):
                raise ValueError(f"{label} must be a Joint, got {joint!r}")
            if joint.kind not in ("revolute", "prismatic"):
                raise ValueError(f"{label}.kind must be 'revolute' or 'prismatic', got {joint.kind!r}")
            check_number(f"{label}.length", joint.length)
            check_number(f"{label}.max_velocity", joint.max_velocity)
            check_number(f"{label}.mass", joint.mass)
            if not isinstance(joint.name, str):
                raise ValueError(f"{label}.name must be a string, got {format_value(joint.name)}")
            if i == 0:
                if joint.parent is not None:
                    raise ValueError(f"{label}.parent must be None for the first joint, got {joint.parent!r}")
            elif joint.parent is not None and (
                isinstance(joint.parent, bool)
                or not isinstance(joint.parent, numbers.Integral)
                or not (0 <= joint.parent < i)
            ):
                raise ValueError(
                    f"{label}.parent must index an earlier joint (0..{i - 1}), got {format_value(joint.parent)}"
                )
            if joint.mount is not None:
                if i == 0:
                    raise ValueError(f"{label}.mount must be None for the first joint, got {joint.mount!r}")
                if not _is_sequence(joint.mount) or len(joint.mount) != 2:
                    raise ValueError(f"{label}.mount must be a pair (x, y), got {joint.mount!r}")
                for v in joint.mount:
                    check_finite(f"{label}.mount", v)
            if joint.is_limited:
                if joint.lower is None or joint.upper is None:
                    raise ValueError(
                        f"{label} needs both lower and upper limits, got ({joint.lower!r}, {joint.upper!r})"
                    )
                lower = check_finite(f"{label}.lower", joint.lower)
                upper = check_finite(f"{label}.upper", joint.upper)
                if not lower < upper:
                    raise ValueError(f"{label} limits must satisfy lower < upper, got ({lower!r}, {upper!r})")
                if joint.is_revolute and (lower < -math.pi or upper > math.pi):
                    raise ValueError(f"{label} revolute limits must lie in [-pi, pi], got ({lower!r}, {upper!r})")
            elif not joint.is_revolute:
                raise ValueError(f"{label} is prismatic and must be bounded (Assumption 1), got no limits")

    def _validate_first_joint(self) -> None:
        first = self.joints[0]
        if not first.is_revolute:
            raise ValueError(f"joints[0].kind must be 'revolute' (Assumption 1), got {first.kind!r}")
        if first.is_limited:
            raise ValueError(
                f"joints[0] must be unconstrained (Assumption 1), got limits ({first.lower!r}, {first.upper!r})"
            )
        check_finite("axle_offset", self.axle_offset)
        if self.first_joint_position is not None:
            if not _is_sequence(self.first_joint_position) or len(self.first_joint_position) != 2:
                raise ValueError(f"first_joint_position must be a pair (x, y), got {self.first_joint_position!r}")
            raw_x, raw_y = self.first_joint_position
            x = check_finite("first_joint_position[0]", raw_x)
            y = check_finite("first_joint_position[1]", raw_y)
            if x != 0.0:
                raise ValueError(
                    f"first_joint_position must lie on the wheel axle line (x == 0 in the platform frame), got x={x!r}"
                )
            if self.axle_offset not in (0.0, y):
                raise ValueError(f"axle_offset={self.axle_offset!r} contradicts first_joint_position[1]={y!r}")
            object.__setattr__(self, "axle_offset", y)
        object.__setattr__(self, "axle_offset", float(self.axle_offset))

    def _validated_tips(self) -> tuple[tuple[int, float], ...]:
        if self.tips is None:
            return ((self.n - 1, 1.0),)
        if not _is_sequence(self.tips):
            raise ValueError(f"tips must be a sequence of (joint_index, weight) pairs, got {format_value(self.tips)}")
        pairs: list[tuple[int, float]] = []
        for tip in self.tips:
            if not _is_sequence(tip) or len(tip) != 2:
                raise ValueError(f"tips must hold (joint_index, weight) pairs, got {format_value(tip)}")
            i, w = tip
            if isinstance(i, bool) or not isinstance(i, numbers.Integral) or not 0 <= i < self.n:
                raise ValueError(f"tips joint index must be in 0..{self.n - 1}, got {format_value(i)}")
            pairs.append((int(i), check_number(f"tips weight of joint {i}", w)))
        tips = tuple(pairs)
        if not tips:
            raise ValueError("tips must name at least one link end, got an empty sequence")
        total = sum(w for _, w in tips)
        if abs(total - 1.0) > 1e-9:
            raise ValueError(f"tips weights must sum to 1, got {total!r}")
        return tips

    def _validate_linear(self) -> None:
        if (self.linear_A is None) != (self.linear_b is None):
            raise ValueError("linear_A and linear_b must be given together")
        if self.linear_A is None:
            return
        try:
            A = np.asarray(self.linear_A, dtype=float)
            b = np.asarray(self.linear_b, dtype=float)
        except (TypeError, ValueError, OverflowError):
            raise ValueError(
                f"linear_A and linear_b must be finite numbers, got {format_value(self.linear_A)} and "
                f"{format_value(self.linear_b)}"
            ) from None
        if A.ndim != 2 or A.shape[1] != self.n or b.shape != (A.shape[0],):
            raise ValueError(
                f"linear_A must have shape (m, {self.n}) and linear_b shape (m,), got {A.shape} and {b.shape}"
            )
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("linear_A and linear_b must be finite")
        if np.any(A[:, 0] != 0.0):
            raise ValueError("linear_A must not constrain q1 (column 0 must be zero, Assumption 1)")
        if np.any(np.linalg.norm(A, axis=1) == 0.0):
            raise ValueError("linear_A has an all-zero row")
        object.__setattr__(self, "linear_A", tuple(tuple(r) for r in A.tolist()))
        object.__setattr__(self, "linear_b", tuple(b.tolist()))

    def _validate_q_star(self) -> None:
        q_star = np.asarray(self.q_star)
        margin = self.feasible_set.margin(q_star)
        if not margin > 0.0:
            raise ValueError(f"q_star={self.q_star} must lie in the interior of F, got d(q*, F^c)={margin:.4g}")
        norm = self.kinematics.jpinv_norm(q_star)
        if not norm < Q_STAR_MAX_JPINV_NORM:
            raise ValueError(f"q_star={self.q_star} is singular: ||J^dagger(q*)||={norm:.4g}")

    # -------------------------------------------------------------- properties
    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.joints)

    @property
    def action_dim(self) -> int:
        """``2 + n``: ``[u_v, u_omega, u_q1 .. u_qn]``."""
        return 2 + self.n

    @cached_property
    def input_bounds(self) -> np.ndarray:
        """``[U_v, U_omega, U_q1 .. U_qn]`` of equation (8), shape ``(2 + n,)``."""
        bounds = [self.platform.max_speed, self.platform.max_turn_rate]
        bounds += [j.max_velocity for j in self.joints]
        array = np.array(bounds, dtype=float)
        array.flags.writeable = False
        return array

    @cached_property
    def revolute_mask(self) -> np.ndarray:
        """Boolean mask of revolute joints, shape ``(n,)``."""
        mask = np.array([j.is_revolute for j in self.joints])
        mask.flags.writeable = False
        return mask

    @cached_property
    def reach(self) -> float:
        """Upper bound on ``||f(q)||`` over ``F`` [m] (sum of maximal link extents)."""
        total = 0.0
        for joint in self.joints:
            extent = joint.length
            if not joint.is_revolute and joint.lower is not None and joint.upper is not None:  # always, once valid
                extent += max(abs(joint.lower), abs(joint.upper))
            mount = 0.0 if joint.mount is None else math.hypot(*joint.mount)
            total += extent + mount
        return total

    @cached_property
    def kinematics(self) -> Kinematics:
        """The shared kinematic model (forward kinematics, Jacobian, ||J^dagger||)."""
        return Kinematics(self)

    @cached_property
    def feasible_set(self) -> FeasibleSet:
        """The feasible set ``F`` and its signed distance ``d(q, F^c)``."""
        return FeasibleSet.from_robot(self)

    def validate_q(self, q: Sequence[float] | np.ndarray, name: str = "q") -> np.ndarray:
        """Return ``q`` as a float array of shape ``(n,)`` or raise ``ValueError``."""
        array = np.asarray(q, dtype=float)
        if array.shape != (self.n,):
            raise ValueError(f"{name} must have shape ({self.n},), got {array.shape}")
        if not np.all(np.isfinite(array)):
            raise ValueError(f"{name} must be finite, got {array.tolist()}")
        return array

    # ---------------------------------------------------------- dict form
    def to_dict(self) -> dict[str, Any]:
        """The description as plain JSON / YAML types, the form :meth:`from_dict` reads back.

        It is what ``dataclasses.asdict`` (and so ``EnvSpec.to_json``) writes,
        with lists for tuples: ``{"joints": [{"kind": ..., "length": ...}, ...],
        "q_star": [...], "axle_offset": ..., "platform": {...}, "name": ...}``.

        Raises
        ------
        ValueError
            For a description with a ``constraint`` callable, which has no such form.
        """
        if self.constraint is not None:
            raise ValueError(f"robot {self.name!r} has a constraint callable, which has no dict form")
        return _lists(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RobotDescription:
        """Build a description from its dict form (:meth:`to_dict`, ``dataclasses.asdict``, a YAML or JSON file).

        ``joints`` is a list of mappings of :class:`Joint` fields (``kind`` and
        ``length`` required), ``platform`` an optional mapping of
        :class:`Platform` fields; lists stand for tuples.  Every value is then
        validated as for a description built in Python.

        Raises
        ------
        ValueError
            For something that is not a mapping, an unknown or missing field,
            or any field the description refuses, naming it.
        """
        values = _fields_from(data, cls, "robot", ("joints", "q_star"))
        joints = values["joints"]
        if not isinstance(joints, tuple):
            raise ValueError(f"robot joints must be a list of joint mappings, got {format_value(joints)}")
        values["joints"] = tuple(
            item if isinstance(item, Joint) else Joint(**_fields_from(item, Joint, f"joints[{i}]", ("kind", "length")))
            for i, item in enumerate(joints)
        )
        platform = values.get("platform")
        if platform is None:
            values.pop("platform", None)
        elif not isinstance(platform, Platform):
            values["platform"] = Platform(**_fields_from(platform, Platform, "platform", ()))
        return cls(**values)

    def wrap(self, q: np.ndarray) -> np.ndarray:
        """Wrap revolute coordinates of ``q`` to ``(-pi, pi]``; prismatic ones stay."""
        q = np.array(q, dtype=float)
        mask = self.revolute_mask
        q[mask] = wrap_angle(q[mask])
        return q


def _is_sequence(value) -> bool:
    """A list, tuple or array (what a field holding several numbers accepts); not text."""
    return isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, (str, bytes))


def _tuples(value):
    """Lists (from JSON or YAML) as tuples, recursively; anything else as it is, for validation to judge."""
    if isinstance(value, (list, tuple)):
        return tuple(_tuples(item) for item in value)
    return value


def _lists(value):
    """Tuples as lists, recursively (through dicts too): the JSON / YAML form of a field."""
    if isinstance(value, dict):
        return {key: _lists(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_lists(item) for item in value]
    return value


def _fields_from(data, cls, label: str, required: tuple[str, ...]) -> dict[str, Any]:
    """The keyword arguments of dataclass ``cls`` held by mapping ``data``; unknown or missing keys raise."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{label} must be a mapping of {cls.__name__} fields, got {format_value(data)}")
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(str(key) for key in data if key not in known)
    if unknown:
        raise ValueError(f"{label} has unknown fields {unknown}; known: {known}")
    missing = [name for name in required if name not in data]
    if missing:
        raise ValueError(f"{label} misses the fields {missing}")
    return {key: _tuples(value) for key, value in data.items()}


def wrap_angle(angle):
    """Wrap an angle (scalar or array) to ``(-pi, pi]`` [rad]."""
    wrapped = np.mod(np.asarray(angle, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    wrapped = np.where(wrapped == -math.pi, math.pi, wrapped)
    if np.ndim(wrapped) == 0:
        return float(wrapped)
    return wrapped


def clip_scale(value: float, bound: float) -> float:
    """A normalised action entry clipped to ``[-1, 1]`` and scaled by its input bound (a kernel)."""
    return (1.0 if value > 1.0 else -1.0 if value < -1.0 else value) * bound


def wrap_angle_scalar(angle: float) -> float:
    """Fast scalar :func:`wrap_angle` for Python floats [rad]."""
    if -math.pi < angle <= math.pi:
        return angle
    wrapped = (angle + math.pi) % (2.0 * math.pi)  # in [0, 2 pi) (numba compiles % but not math.fmod)
    if wrapped <= 0.0:
        wrapped += 2.0 * math.pi
    return wrapped - math.pi
