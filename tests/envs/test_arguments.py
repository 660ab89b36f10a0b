"""The command-line value grammar and argument types every mobman program shares."""

from __future__ import annotations

import argparse

import pytest

import mobman.controllers.convergence as convergence
from mobman.envs.arguments import finite_float, non_negative_int, parse_assignments, parse_value, positive_int
from mobman.eval import cli as eval_cli
from mobman.training import cli as train_cli
from tests.benchmark_scripts import load_benchmark

env_speed = load_benchmark("env_speed")


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("kinematic", "kinematic"),
        ("0.05", 0.05),
        ("5e-2", 0.05),
        ("3", 3),
        ("1e5", 100_000),
        ("2E6", 2_000_000),
        ("-3e2", -300),
        ("1.5e5", 150_000.0),
        ("200_000", 200_000),
        ("None", None),
        ("null", None),
        ("True", True),
        ("true", True),
        ("False", False),
        ("false", False),
        ("(1.0, 2.0)", (1.0, 2.0)),
        ("[0.2, 0.4]", [0.2, 0.4]),
        ("'quoted'", "quoted"),
        ("lin_3e-4", "lin_3e-4"),
        ("dict(net_arch=[64, 64])", "dict(net_arch=[64, 64])"),
        ("", ""),
    ],
)
def test_values_read_as_python_literals_then_yaml_then_text(text, value):
    parsed = parse_value(text)
    assert parsed == value and type(parsed) is type(value)


def test_integers_with_an_exponent_are_exact_even_beyond_the_float_range():
    assert parse_value("1e23") == 10**23  # float("1e23") is 99999999999999991611392
    assert parse_value("1e400") == 10**400 and parse_value("-2E+400") == -2 * 10**400
    assert parse_value("1e999999") == "1e999999"  # more digits than Python prints stay text
    settings = parse_assignments(["dt=1e400"], "--env-kwargs")
    from mobman.envs import MobileManipulatorEnv

    with pytest.raises(ValueError, match=r"^dt must be a finite number, got 1e\+400$"):
        MobileManipulatorEnv(backend="kinematic", **settings)


def test_a_robot_file_path_arrives_intact():
    for path in ("my_robot.yml", "robots/arm-2.yaml", "../r_3.json", "/tmp/a b/robot.YML", "~/robot.json", "C:/r.yml"):
        assert parse_assignments([f"robot={path}"], "--env-kwargs") == {"robot": path}


def test_assignments_need_a_python_name_before_the_equals_sign():
    assert parse_assignments(None, "--env-kwargs") == {}
    assert parse_assignments(["a=1", "b = x"], "--env-kwargs") == {"a": 1, "b": "x"}
    for item in ("backend", "=kinematic", "1x=2", "a-b=3"):
        with pytest.raises(ValueError, match=rf"--env-kwargs: expected key=value .* got {item!r}"):
            parse_assignments([item], "--env-kwargs")


def test_training_and_evaluation_read_env_kwargs_alike(tmp_path, capsys):
    """``compare`` hands the same --env-kwargs to both programs; both must see ``False``, not ``'false'``."""
    # given in two groups: a repeated option adds to the first, as in mobman-eval
    items = ["--env-kwargs", "terminate_on_violation=false", "goal_clearance=None", "--env-kwargs", "backend=kinematic"]
    args = train_cli.build_parser().parse_args(
        ["--algo", "ppo", "--env", "mobman/Reach3R-v0", "--out", str(tmp_path / "run"), *items]
    )
    settings = train_cli._settings(args, train_cli.build_parser())
    expected = {"terminate_on_violation": False, "goal_clearance": None, "backend": "kinematic"}
    assert settings.env_kwargs == expected
    out = tmp_path / "eval"
    argv = ["--policy", "pinv", "--episodes", "1", "--workers", "1", "--no-progress", "--no-report", "--out", str(out)]
    assert eval_cli.main([*argv, *items]) == 0
    capsys.readouterr()
    from mobman.eval.storage import read_json

    assert read_json(out / "run.json")["env_kwargs"] == expected


@pytest.mark.parametrize(
    ("kind", "text", "value"),
    [
        (positive_int, "1", 1),
        (positive_int, "2e5", 200_000),
        (positive_int, "200_000", 200_000),
        (non_negative_int, "0", 0),
        (finite_float, "-0.5", -0.5),
    ],
)
def test_argument_types_accept(kind, text, value):
    assert kind(text) == value


@pytest.mark.parametrize(
    ("kind", "text", "message"),
    [
        (positive_int, "0", "must be a positive integer, got '0'"),
        (positive_int, "2.5", "must be a positive integer, got '2.5'"),
        (positive_int, "many", "must be a positive integer, got 'many'"),
        (non_negative_int, "-1", "must be an integer >= 0, got '-1'"),
        (finite_float, "nan", "must be a finite number, got 'nan'"),
        (finite_float, "x", "must be a number, got 'x'"),
    ],
)
def test_argument_types_refuse_with_the_value(kind, text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        kind(text)


@pytest.mark.parametrize(
    ("main", "argv", "message"),
    [
        (env_speed.main, ["--steps", "0"], "--steps: must be a positive integer, got '0'"),
        (env_speed.main, ["--soak-steps", "-1"], "--soak-steps: must be an integer >= 0, got '-1'"),
        (convergence.main, ["--starts", "ten"], "--starts: must be a positive integer, got 'ten'"),
        (convergence.main, ["--seed", "-2"], "--seed: must be an integer >= 0, got '-2'"),
        (eval_cli.main, ["--policy", "pinv", "--workers", "0"], "--workers: must be a positive integer, got '0'"),
    ],
)
def test_programs_refuse_bad_numbers_before_doing_any_work(capsys, main, argv, message):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2 and message in capsys.readouterr().err
