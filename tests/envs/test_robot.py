"""Robot descriptions are validated at construction, with errors naming field and value."""

import dataclasses
import json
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


HUGE = 10**400


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(joints=(Joint("revolute", HUGE), Joint("revolute", 0.5))), r"joints\[0\].length .* got 1e\+400$"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, mass=HUGE))), r"joints\[1\].mass .*1e\+400"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, lower=-HUGE, upper=1.0))), r"lower .*-1e\+400"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, mount=(HUGE, 0.0)))), r"mount .*1e\+400"),
        (dict(q_star=(0.8, HUGE, 0.5)), r"q_star\[1\] must be a finite number, got 1e\+400"),
        (dict(axle_offset=-3 * HUGE), r"axle_offset must be a finite number, got -3e\+400"),
        (dict(first_joint_position=(0, HUGE)), r"first_joint_position\[1\] .*1e\+400"),
        (dict(tips=((2, HUGE),)), r"tips weight of joint 2 .*1e\+400"),
        (dict(tips=((math.inf, 1.0),)), r"tips joint index must be in 0..2, got inf"),
        (dict(tips=((HUGE, 1.0),)), r"tips joint index must be in 0..2, got 1e\+400"),
        (dict(linear_A=((0.0, HUGE, 0.0),), linear_b=(1.0,)), r"linear_A and linear_b must be finite numbers"),
    ],
)
def test_integers_beyond_the_float_range_are_value_errors_naming_the_value(change, message):
    with pytest.raises(ValueError, match=message):
        if "joints" in change and "q_star" not in change:
            change = dict(change, q_star=(0.3,) * len(change["joints"]))
        three_r(**change)


def test_platform_and_number_checks_refuse_huge_integers_with_value_errors():
    with pytest.raises(ValueError, match=r"^Platform.max_speed must be a finite number, got 1e\+400$"):
        Platform(max_speed=HUGE)
    with pytest.raises(ValueError, match=r"^x must be a finite number, got -1e\+4000$"):
        check_finite("x", -(10**4000))  # more digits than Python prints
    assert check_number("x", 10**300) == 1e300


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(joints=5), "joints must be a sequence of Joint, got 5"),
        (dict(q_star=0.8), "q_star must be a sequence of 3 numbers, got 0.8"),
        (dict(tips=((2,),)), r"tips must hold \(joint_index, weight\) pairs, got \(2,\)"),
        (dict(tips=(("2", 1.0),)), "tips joint index must be in 0..2, got '2'"),
        (dict(tips=7), r"tips must be a sequence of \(joint_index, weight\) pairs, got 7"),
        (dict(first_joint_position=0.0), "first_joint_position must be a pair"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, mount=3.0))), "mount must be a pair"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, parent="0"))), r"parent .* got '0'"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, parent=0.5))), r"parent .* got 0.5"),
        (dict(joints=(Joint("revolute", 0.5), Joint("revolute", 0.5, name=3))), r"joints\[1\].name must be a string"),
        (dict(name=None), "name must be a string, got None"),
        (dict(constraint="q[1] < 2"), "constraint must be a callable"),
    ],
)
def test_badly_shaped_fields_are_value_errors_not_type_errors(change, message):
    with pytest.raises(ValueError, match=message):
        if "joints" in change and "q_star" not in change and isinstance(change["joints"], tuple):
            change = dict(change, q_star=(0.3,) * len(change["joints"]))
        three_r(**change)


@pytest.mark.parametrize("factory", sorted(presets.PRESETS))
def test_the_dict_form_round_trips_every_preset_through_json(factory):
    robot = presets.PRESETS[factory]()
    data = json.loads(json.dumps(robot.to_dict()))
    assert RobotDescription.from_dict(data) == robot
    assert data == robot.to_dict()
    assert set(data) == {f.name for f in dataclasses.fields(RobotDescription)}


def test_the_dict_form_may_leave_out_defaults_and_refuses_unknown_or_missing_fields():
    robot = RobotDescription.from_dict(
        {"joints": [{"kind": "revolute", "length": 0.5}, {"kind": "revolute", "length": 0.4}], "q_star": [0.1, 0.8]}
    )
    assert robot.platform == Platform() and robot.name == "custom" and robot.joints[1].lower is None
    bad = [
        ([], "robot must be a mapping of RobotDescription fields, got \\[\\]"),
        ({"joints": []}, r"robot misses the fields \['q_star'\]"),
        ({"joints": [], "q_star": [], "colour": "red"}, r"robot has unknown fields \['colour'\]"),
        ({"joints": "rr", "q_star": [0.1]}, "robot joints must be a list of joint mappings, got 'rr'"),
        ({"joints": [{"kind": "revolute"}], "q_star": [0.1]}, r"joints\[0\] misses the fields \['length'\]"),
        ({"joints": [5], "q_star": [0.1]}, r"joints\[0\] must be a mapping of Joint fields, got 5"),
        (
            {"joints": [{"kind": "revolute", "length": 0.5}] * 2, "q_star": [0.1, 0.8], "platform": {"mass": "heavy"}},
            "Platform.mass must be a finite number, got 'heavy'",
        ),
        (
            {"joints": [{"kind": "revolute", "length": 0.5}] * 2, "q_star": [0.1, 0.8], "platform": {"wheels": 4}},
            r"platform has unknown fields \['wheels'\]",
        ),
    ]
    for data, message in bad:
        with pytest.raises(ValueError, match=message):
            RobotDescription.from_dict(data)


def test_a_description_with_a_constraint_callable_has_no_dict_form():
    robot = three_r(constraint=lambda q: [q[1] ** 2 + q[2] ** 2 - 4.0])
    with pytest.raises(ValueError, match="constraint callable"):
        robot.to_dict()
