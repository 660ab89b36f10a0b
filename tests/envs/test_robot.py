"""Robot descriptions are validated at construction, with errors naming field and value."""

import math
import re

import numpy as np
import pytest

from mobman.envs import presets
from mobman.envs.robot import Joint, Platform, RobotDescription, check_finite, check_number

LIMITED = dict(lower=-2.0, upper=2.0)


def three_r(**overrides):
    fields = dict(
        joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, **LIMITED), Joint("revolute", 0.5, **LIMITED)),
        q_star=(0.8, 1.5, 0.5),
    )
    fields.update(overrides)
    return RobotDescription(**fields)


def test_presets_build_and_report_their_source_parameters():
    robot = presets.paper_3r()
    assert robot.n == 3 and robot.q_star == (0.8, 1.5, 0.5)
    assert robot.joints[1].lower == pytest.approx(-2 * math.pi / 3)
    assert presets.rpr().joints[1].kind == "prismatic"
    assert presets.dual_arm().tips == ((2, 0.5), (4, 0.5))
    for factory in presets.PRESETS.values():
        robot = factory()
        assert robot.kinematics.jpinv_norm(robot.q_star) < 4.0
        assert robot.feasible_set.margin(robot.q_star) > 0.2


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(joints=(Joint("revolute", 0.5, lower=2.0, upper=-2.0), Joint("revolute", 0.5))), "joints\\[0\\]"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, lower=1.0, upper=1.0))), "lower < upper"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, lower=-1.0, upper=-2.0))), "-1.0, -2.0"),
        (dict(joints=(Joint("revolute", 0.5, **LIMITED), Joint("revolute", 0.5))), "unconstrained"),
        (dict(joints=(Joint("revolute", 0.0), Joint("revolute", 0.5))), "length must be > 0, got 0.0"),
        (dict(joints=(Joint("revolute", -1.0), Joint("revolute", 0.5))), "got -1.0"),
        (dict(joints=(Joint("revolute", math.nan), Joint("revolute", 0.5))), "nan"),
        (dict(joints=(Joint("revolute", math.inf), Joint("revolute", 0.5))), "inf"),
        (dict(joints=(Joint("revolute", 0.5), Joint("prismatic", 0.5))), "prismatic and must be bounded"),
        (dict(joints=(Joint("prismatic", 0.5, lower=0, upper=1), Joint("revolute", 0.5))), "'prismatic'"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, lower=-4.0, upper=1.0))), "\\[-pi, pi\\]"),
        (dict(joints=(Joint("revolute", 0.5),)), "at least 2 joints"),
        (dict(q_star=(0.0, 3.0, 0.0)), "interior of F"),
        (dict(q_star=(0.0, 0.0, 0.0)), "singular"),
        (dict(q_star=(0.0, 0.5)), "3 entries"),
        (dict(q_star=(0.0, math.nan, 0.2)), "q_star\\[1\\]"),
        (dict(first_joint_position=(0.2, 0.0)), "axle line"),
        (dict(tips=((0, 0.5), (2, 0.6))), "sum to 1"),
        (dict(tips=((5, 1.0),)), "tips joint index"),
        (dict(linear_A=((1.0, 1.0, 0.0),), linear_b=(1.0,)), "q1"),
        (dict(linear_A=((0.0, 1.0, 0.0),), linear_b=None), "together"),
        (dict(linear_A=((0.0, 1.0),), linear_b=(1.0,)), "shape"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, mass=-1.0))), "mass"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, parent=3))), "parent"),
    ],
)
def test_bad_descriptions_are_refused_with_the_field_named(change, message):
    with pytest.raises(ValueError, match=message):
        if "joints" in change and "q_star" not in change:
            change = dict(change, q_star=(0.3,) * len(change["joints"]))
        three_r(**change)


def test_bad_platform_is_refused():
    with pytest.raises(ValueError, match="Platform.mass must be > 0, got 0.0"):
        Platform(mass=0.0)
    with pytest.raises(ValueError, match="Platform.max_speed"):
        Platform(max_speed=math.nan)


def test_first_joint_on_the_axle_line_sets_the_offset():
    robot = three_r(first_joint_position=(0.0, 0.15))
    assert robot.axle_offset == pytest.approx(0.15)


def test_linear_constraints_enter_the_feasible_set():
    robot = three_r(linear_A=((0.0, 1.0, 1.0),), linear_b=(2.5,))
    assert robot.feasible_set.margin((0.0, 1.5, 0.5)) == pytest.approx(0.5 / math.sqrt(2.0))


def test_general_constraint_callable_enters_the_feasible_set():
    robot = three_r(constraint=lambda q: [q[1] ** 2 + q[2] ** 2 - 4.0])
    assert robot.feasible_set.margin((0.0, 1.5, 0.5)) > 0.0
    assert robot.feasible_set.margin((0.0, 1.9, 1.9)) < 0.0


def test_descriptions_are_frozen():
    robot = presets.paper_3r()
    with pytest.raises(AttributeError):
        robot.q_star = (0.0, 0.0, 0.0)


@pytest.mark.parametrize("value", [True, "0.5", None, [0.5], math.nan, -math.inf])
def test_number_checks_refuse_flags_text_and_non_finite_values(value):
    with pytest.raises(ValueError, match=f"length must be a finite number, got {re.escape(repr(value))}"):
        three_r(joints=(Joint("revolute", value), Joint("revolute", 0.5)), q_star=(0.3, 0.3))


@pytest.mark.parametrize("value", [np.float32(0.5), np.float64(0.5), np.int64(1), 1])
def test_number_checks_accept_numpy_and_python_numbers_as_floats(value):
    robot = three_r(joints=(Joint("revolute", value), Joint("revolute", 0.5)), q_star=(0.3, 0.3))
    assert robot.kinematics.forward(robot.q_star) is not None
    assert check_number("x", value) == float(value) and type(check_number("x", value)) is float
    assert check_finite("x", -value) == -float(value)


def test_range_checks_name_the_bound_and_the_value():
    with pytest.raises(ValueError, match=r"^x must be > 0, got 0$"):
        check_number("x", 0)
    with pytest.raises(ValueError, match=r"^x must be >= 0, got -0.1$"):
        check_number("x", -0.1, positive=False)
    assert check_number("x", 0.0, positive=False) == 0.0
