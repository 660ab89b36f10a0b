"""The YAML loader: rl-zoo3 format, unknown keys refused, values turned into SB3 arguments."""

from __future__ import annotations

import pytest
from stable_baselines3 import HerReplayBuffer
from torch import nn

from mobman.training.algorithms import ALGORITHMS, get_algorithm
from mobman.training.experiment import resolve_hyperparams
from mobman.training.hyperparams import (
    LinearDecay,
    default_hyperparams_path,
    load_hyperparams,
    parse_literal,
    parse_schedule,
    read_hyperparams_file,
)


def write(tmp_path, text):
    path = tmp_path / "custom.yml"
    path.write_text(text)
    return path


def test_loader_refuses_an_unknown_key_in_the_file(tmp_path):
    path = write(tmp_path, "mobman/Reach3R-v0:\n  n_timesteps: 1000\n  learning_rat: 0.001\n")
    with pytest.raises(ValueError, match="unknown hyper-parameter 'learning_rat' for ppo"):
        load_hyperparams(get_algorithm("ppo"), "mobman/Reach3R-v0", path=path)


def test_loader_refuses_an_unknown_override():
    with pytest.raises(ValueError, match=r"--hyperparams: unknown hyper-parameter 'buffer_size' for ppo"):
        load_hyperparams(get_algorithm("ppo"), "mobman/Reach3R-v0", {"buffer_size": 10})


def test_loader_refuses_off_policy_noise_for_ppo(tmp_path):
    path = write(tmp_path, "mobman/Reach3R-v0:\n  noise_type: normal\n")
    with pytest.raises(ValueError, match="'noise_type'"):
        load_hyperparams(get_algorithm("ppo"), "mobman/Reach3R-v0", path=path)


def test_loader_refuses_zoo_keys_it_does_not_implement(tmp_path):
    path = write(tmp_path, "mobman/Reach3R-v0:\n  frame_stack: 4\n")
    with pytest.raises(ValueError, match="rl-zoo3 key 'frame_stack' is not supported"):
        load_hyperparams(get_algorithm("sac"), "mobman/Reach3R-v0", path=path)


def test_loader_names_the_missing_env_entry(tmp_path):
    path = write(tmp_path, "Pendulum-v1:\n  n_timesteps: 1000\n")
    with pytest.raises(ValueError, match="no hyper-parameters for td3 on 'mobman/Reach3R-v0'.*Pendulum-v1"):
        load_hyperparams(get_algorithm("td3"), "mobman/Reach3R-v0", path=path)


def test_loader_refuses_a_file_that_is_not_a_mapping(tmp_path):
    with pytest.raises(ValueError, match="must map env ids"):
        read_hyperparams_file(write(tmp_path, "- 1\n- 2\n"))


def test_overrides_replace_file_values_and_keep_yaml_level_values():
    config = load_hyperparams(get_algorithm("ppo"), "mobman/Reach3R-v0", {"n_steps": 128})
    assert config["n_steps"] == 128
    assert config["learning_rate"] == "lin_3e-4"
    assert list(config) == sorted(config)


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_every_shipped_entry_resolves(name):
    algorithm = get_algorithm(name)
    content = read_hyperparams_file(default_hyperparams_path(algorithm))
    env_ids = [e for e in content if e.endswith("Goal-v0") == algorithm.her or not algorithm.her]
    assert env_ids
    for env_id in env_ids:
        resolved = resolve_hyperparams(algorithm, load_hyperparams(algorithm, env_id), env_id)
        assert resolved.n_timesteps > 0 and resolved.n_envs >= 1
        if env_id.endswith("Goal-v0") and algorithm.off_policy:
            assert resolved.model_kwargs["replay_buffer_class"] is HerReplayBuffer


def test_her_refuses_an_env_without_goals():
    algorithm = get_algorithm("her")
    with pytest.raises(ValueError, match="no hyper-parameters|goal-conditioned"):
        resolve_hyperparams(algorithm, load_hyperparams(get_algorithm("sac"), "mobman/Reach3R-v0"), "mobman/Reach3R-v0")


def test_policy_kwargs_literal_with_activation_and_nested_dicts():
    value = parse_literal("dict(log_std_init=-1.0, activation_fn=nn.Tanh, net_arch=dict(pi=[64, 64]))", "policy_kwargs")
    assert value == {"log_std_init": -1.0, "activation_fn": nn.Tanh, "net_arch": {"pi": [64, 64]}}
    assert parse_literal("{'norm_obs': True}", "normalize") == {"norm_obs": True}


@pytest.mark.parametrize("text", ["__import__('os').system('true')", "dict(a=open('x'))", "nn.functional", "[1, 2"])
def test_policy_kwargs_literal_refuses_code(text):
    with pytest.raises(ValueError, match="policy_kwargs"):
        parse_literal(text, "policy_kwargs")


def test_linear_schedule_decays_to_zero():
    schedule = parse_schedule("lin_3e-4", "learning_rate")
    assert isinstance(schedule, LinearDecay)
    assert schedule(1.0) == pytest.approx(3e-4) and schedule(0.5) == pytest.approx(1.5e-4) and schedule(0.0) == 0.0
    assert parse_schedule(1, "learning_rate") == 1.0
    with pytest.raises(ValueError, match="'learning_rate'"):
        parse_schedule("exp_3e-4", "learning_rate")


@pytest.mark.parametrize("name", sorted(set(ALGORITHMS) - {"her"}))
def test_every_registered_id_has_an_entry(name):
    import mobman.envs

    algorithm = get_algorithm(name)
    content = read_hyperparams_file(default_hyperparams_path(algorithm))
    missing = sorted(set(mobman.envs.ENV_IDS) - set(content))
    assert not missing, f"{algorithm.hyperparams_file}.yml has no entry for {missing}"


@pytest.mark.parametrize(
    ("algo", "env_id", "extra"),
    [("ppo", "mobman/Reach3R-v0", []), ("sac", "mobman/Reach3RGoal-v0", ["-params", "learning_starts:700"])],
)
def test_rl_zoo3_trains_from_the_shipped_yaml(tmp_path, algo, env_id, extra):
    """rl-zoo3 itself reads the packaged files (skipped where rl-zoo3 is not installed)."""
    pytest.importorskip("rl_zoo3")
    import subprocess
    import sys

    command = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", env_id, "--gym-packages", "mobman.envs",
        "-conf", str(default_hyperparams_path(get_algorithm(algo))), "-n", "800", "--eval-freq", "-1",
        "-f", str(tmp_path), "--env-kwargs", "backend:'kinematic'", "--n-eval-envs", "1", *extra,
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    (run,) = (tmp_path / algo).iterdir()
    assert any(run.glob("*.zip")), sorted(path.name for path in run.iterdir())


@pytest.mark.parametrize(
    ("algo", "key", "value", "expected"),
    [
        ("ppo", "gamma", float("nan"), "a number in [0, 1]"),
        ("ppo", "gamma", 5.0, "a number in [0, 1]"),
        ("ppo", "n_epochs", "ten", "an integer >= 1"),
        ("ppo", "learning_rate", -3e-4, "a number > 0 or 'lin_<number > 0>'"),
        ("ppo", "learning_rate", "lin_-3e-4", "a number > 0 or 'lin_<number > 0>'"),
        ("ppo", "batch_size", 0, "an integer >= 1"),
        ("ppo", "n_steps", 2.5, "an integer >= 1"),
        ("ppo", "clip_range", True, "a number > 0 or 'lin_<number > 0>'"),
        ("sac", "buffer_size", -1, "an integer >= 1"),
        ("sac", "tau", 1.5, "a number in [0, 1]"),
        ("sac", "ent_coef", "auto_x", "a number >= 0, 'auto' or 'auto_<number > 0>'"),
        ("sac", "train_freq", [1, "hour"], "an integer >= 1 or [integer >= 1, 'step' | 'episode']"),
        ("td3", "learning_starts", -5, "an integer >= 0"),
    ],
)
def test_values_of_the_wrong_type_or_range_are_refused_naming_key_and_value(algo, key, value, expected):
    with pytest.raises(ValueError, match="--hyperparams: hyper-parameter") as error:
        load_hyperparams(get_algorithm(algo), "mobman/Reach3R-v0", {key: value})
    assert f"{key!r} must be {expected}" in str(error.value) and f"got {value!r}" in str(error.value)


def test_a_bad_value_in_the_file_is_refused_naming_the_file_entry(tmp_path):
    path = write(tmp_path, "mobman/Reach3R-v0:\n  n_timesteps: 1000\n  gamma: 5.0\n")
    with pytest.raises(ValueError, match=r"custom.yml\[mobman/Reach3R-v0\]: hyper-parameter 'gamma' .* got 5.0"):
        load_hyperparams(get_algorithm("ppo"), "mobman/Reach3R-v0", path=path)


def test_accepted_values_pass_the_checks():
    config = load_hyperparams(
        get_algorithm("sac"),
        "mobman/Reach3R-v0",
        {"ent_coef": "auto_0.1", "train_freq": [1, "episode"], "gamma": 1, "learning_rate": "lin_1e-3"},
    )
    assert config["ent_coef"] == "auto_0.1"
    assert load_hyperparams(get_algorithm("ppo"), "mobman/Reach3R-v0", {"target_kl": None})["target_kl"] is None


def test_the_installed_yaml_files_are_printed_for_rl_zoo3(capsys):
    """``python -m mobman.training.hyperparams [--algo A]`` prints what to pass to ``rl_zoo3.train -conf``."""
    import subprocess
    import sys
    from pathlib import Path

    from mobman.training.hyperparams import main

    command = [sys.executable, "-m", "mobman.training.hyperparams", "--algo", "ppo"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert Path(done.stdout.strip()) == default_hyperparams_path(get_algorithm("ppo"))
    assert Path(done.stdout.strip()).is_file()
    assert main(["--algo", "her"]) == 0
    assert Path(capsys.readouterr().out.strip()).name == "sac.yml"
    assert main([]) == 0
    folder = Path(capsys.readouterr().out.strip())
    assert {p.name for p in folder.glob("*.yml")} >= {"ppo.yml", "sac.yml", "td3.yml", "tqc.yml"}
