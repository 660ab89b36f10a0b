"""Robots given as YAML or JSON files: read as data, refused by name, usable wherever robot= is."""

from __future__ import annotations

import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.envs.registration import EnvSpec

from mobman.envs import presets
from mobman.envs.arguments import parse_assignments
from mobman.envs.robot_file import load_robot

YAML_ROBOT = """\
# a 3R arm with a prismatic wrist
joints:
  - {kind: revolute, length: 0.5, name: base}
  - {kind: revolute, length: 0.5, lower: -2.0944, upper: 2.0944}
  - {kind: prismatic, length: 0.3, lower: 0.0, upper: 0.4, max_velocity: 0.5}
q_star: [0.8, 1.5, 0.2]
axle_offset: 0.05
platform: {max_speed: 0.8, mass: 12.0}
"""


TWO_JOINTS = '{"joints": [{"kind": "revolute", "length": 0.5}, {"kind": "revolute", "length": 0.4}], "q_star": [0, 1]}'


@pytest.fixture
def yaml_file(tmp_path) -> Path:
    path = tmp_path / "my_robot.yml"
    path.write_text(YAML_ROBOT)
    return path


def test_a_yaml_file_gives_the_description_it_spells(yaml_file):
    robot = load_robot(yaml_file)
    assert robot.name == "my_robot"  # no name: the file's
    assert [j.kind for j in robot.joints] == ["revolute", "revolute", "prismatic"]
    assert robot.joints[2].upper == 0.4 and robot.q_star == (0.8, 1.5, 0.2) and robot.axle_offset == 0.05
    assert robot.platform.max_speed == 0.8 and robot.platform.mass == 12.0 and robot.platform.width == 0.4


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".YML"])
def test_json_and_yaml_files_written_from_a_description_read_back_equal(tmp_path, suffix):
    robot = presets.dual_arm()
    path = tmp_path / f"dual{suffix}"
    data = robot.to_dict()
    path.write_text(json.dumps(data) if suffix == ".json" else yaml.safe_dump(data))
    assert load_robot(path) == robot
    assert load_robot(str(path)).name == "dual_arm"


@pytest.mark.parametrize("backend", ["kinematic", "pymunk"])
def test_robot_equals_a_file_path_through_gym_make_and_the_spec_round_trip(yaml_file, backend):
    env = gym.make("mobman/Reach3R-v0", robot=str(yaml_file), backend=backend)
    assert env.unwrapped.robot == load_robot(yaml_file)
    rebuilt = gym.make(EnvSpec.from_json(env.spec.to_json()))
    np.testing.assert_array_equal(env.reset(seed=2)[0], rebuilt.reset(seed=2)[0])
    action = np.full(5, 0.4, dtype=np.float32)
    np.testing.assert_array_equal(env.step(action)[0], rebuilt.step(action)[0])
    assert gym.make("mobman/PathFollow3R-v0", robot=yaml_file, backend=backend).unwrapped.robot.n == 3


def test_a_home_relative_path_is_expanded(yaml_file, monkeypatch):
    monkeypatch.setenv("HOME", str(yaml_file.parent))
    assert load_robot("~/my_robot.yml").name == "my_robot"


@pytest.mark.parametrize(
    ("name", "text", "message"),
    [
        ("missing.yml", None, r"robot file '.*missing.yml' does not exist"),
        ("folder.json", "<dir>", r"robot file '.*folder.json' is a directory"),
        ("bad.yml", "joints: [\n  - {kind: revolute\nq_star: [1]\n", r"'.*bad.yml' is not valid YAML: .* at line \d+"),
        ("bad.json", '{"joints": [}', r"'.*bad.json' is not valid JSON: Expecting value at line 1 column 13"),
        ("list.yml", "- 1\n- 2\n", r"'.*list.yml' must hold a mapping of RobotDescription fields .* got list"),
        ("empty.yaml", "", r"'.*empty.yaml' must hold a mapping .* got NoneType"),
        ("field.yml", YAML_ROBOT.replace("length: 0.3", "length: -0.3"), r"'.*field.yml': joints\[2\].length .*-0.3"),
        ("key.yml", YAML_ROBOT + "colour: red\n", r"'.*key.yml': robot has unknown fields \['colour'\]"),
        ("text.yml", YAML_ROBOT.replace("length: 0.3", "length: 3e-1"), r"joints\[2\].length .* got '3e-1'"),
        ("inf.json", TWO_JOINTS.replace("0.4", "1e400"), r"'.*inf.json': joints\[1\].length .* got inf"),
        ("huge.json", TWO_JOINTS.replace("0.4", "1" + "0" * 400), r"'.*huge.json': joints\[1\].length .* got 1e\+400"),
        ("binary.json", b"\xff\xfe\x00", r"'.*binary.json' is not UTF-8 text"),
    ],
)
def test_bad_files_are_refused_naming_the_file(tmp_path, name, text, message):
    path = tmp_path / name
    if text == "<dir>":
        path.mkdir()
    elif isinstance(text, bytes):
        path.write_bytes(text)
    elif text is not None:
        path.write_text(text)
    with pytest.raises(ValueError, match=message):
        load_robot(path)
    with pytest.raises(ValueError, match=message):
        gym.make("mobman/Reach3R-v0", robot=str(path))


def test_nothing_in_a_yaml_file_is_executed(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "evil.yml"
    path.write_text(f"!!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ValueError, match=r"'.*evil.yml' is not valid YAML"):
        load_robot(path)
    path.write_text(YAML_ROBOT.replace("name: base", f"name: !!python/object/apply:os.system ['touch {marker}']"))
    with pytest.raises(ValueError, match="is not valid YAML"):
        load_robot(path)
    assert not marker.exists()


def test_yaml_aliases_are_refused_so_a_small_file_cannot_explode(tmp_path):
    lines = ["a: &a [x, x, x, x, x, x, x, x, x]"]
    lines += [f"{chr(98 + k)}: &{chr(98 + k)} [{', '.join(['*' + chr(97 + k)] * 9)}]" for k in range(8)]
    path = tmp_path / "laughs.yml"
    path.write_text("\n".join(lines) + "\njoints: *i\nq_star: [0]\n")
    with pytest.raises(ValueError, match=r"aliases \(\*name\) are not allowed in a robot file at line 2"):
        load_robot(path)


def test_a_preset_name_or_an_unknown_text_is_not_read_as_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("paper_3r").write_text("not a robot")
    assert gym.make("mobman/Reach3R-v0", robot="paper_3r").unwrapped.robot == presets.paper_3r()
    with pytest.raises(ValueError, match=r"robot must be .* a \.yml/\.yaml/\.json file or one of .*got 'my_robot.txt'"):
        gym.make("mobman/Reach3R-v0", robot="my_robot.txt")


def test_env_kwargs_robot_equals_a_file_reaches_evaluation_and_training_intact(
    yaml_file, tmp_path, capsys, monkeypatch
):
    from mobman.eval import cli as eval_cli
    from mobman.eval.storage import read_json
    from mobman.training import cli as train_cli
    from mobman.training.environment import EnvFactory, check_env_kwargs

    monkeypatch.chdir(yaml_file.parent)  # a relative path, as typed on the command line
    items = ["--env-kwargs", "robot=my_robot.yml", "backend=kinematic"]
    assert parse_assignments(items[1:], "--env-kwargs") == {"robot": "my_robot.yml", "backend": "kinematic"}
    out = tmp_path / "eval"
    argv = ["--policy", "pinv", "--episodes", "1", "--workers", "1", "--no-progress", "--no-report", "--out", str(out)]
    assert eval_cli.main([*argv, *items]) == 0
    capsys.readouterr()
    assert read_json(out / "run.json")["env_kwargs"]["robot"] == "my_robot.yml"
    parser = train_cli.build_parser()
    args = parser.parse_args(["--algo", "ppo", "--env", "mobman/Reach3R-v0", "--out", str(tmp_path / "run"), *items])
    settings = train_cli._settings(args, parser)
    assert settings.env_kwargs == {"robot": "my_robot.yml", "backend": "kinematic"}
    check_env_kwargs("mobman/Reach3R-v0", settings.env_kwargs)
    env = EnvFactory("mobman/Reach3R-v0", settings.env_kwargs)()
    assert env.unwrapped.robot.name == "my_robot" and env.unwrapped.robot.joints[2].kind == "prismatic"
    os.remove(yaml_file)
    with pytest.raises(ValueError, match="my_robot.yml' does not exist"):
        check_env_kwargs("mobman/Reach3R-v0", settings.env_kwargs)
