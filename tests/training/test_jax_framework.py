"""Choosing the framework: bad input is named, JAX is imported only for a jax run, SBX's YAML is read as SBX's."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

import pytest

from mobman.training.algorithms import JAX_INSTALL, MissingFrameworkError, get_algorithm
from mobman.training.hyperparams import default_hyperparams_path, load_hyperparams, parse_literal
from tests.training.helpers import run_main

HAS_SBX = importlib.util.find_spec("sbx") is not None
TINY = [
    "--algo", "sac", "--env", "mobman/Reach3R-v0", "--env-kwargs", "backend=kinematic", "max_episode_steps=50",
    "--timesteps", "64", "--eval-freq", "0", "--no-progress-bar", "-v", "0",
]  # fmt: skip


def test_framework_jax_without_the_extra_names_the_extra_and_the_install_command(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "sbx", None)  # what a missing package looks like to import
    out = tmp_path / "r"
    status, err = run_main(capsys, [*TINY, "--framework", "jax", "--out", str(out)])
    assert status == 2 and "Traceback" not in err
    assert "--framework jax needs the jax extra" in err and JAX_INSTALL in err and 'pip install "mobman[jax]"' in err
    assert not out.exists()
    with pytest.raises(MissingFrameworkError, match="mobman\\[jax\\]"):
        _ = get_algorithm("tqc", "jax").cls


def test_an_unknown_framework_or_an_algorithm_a_framework_lacks_lists_what_there_is(capsys):
    with pytest.raises(ValueError, match="unknown algorithm 'a2c' for framework 'jax'; it has crossq, her, ppo, sac"):
        get_algorithm("a2c", "jax")
    with pytest.raises(ValueError, match="unknown framework 'tensorflow'; choose one of torch, jax"):
        get_algorithm("sac", "tensorflow")
    status, err = run_main(capsys, [*TINY, "--framework", "tensorflow"])
    assert status == 2 and "invalid choice: 'tensorflow'" in err and "'torch', 'jax'" in err


def test_help_and_a_torch_run_never_import_jax(tmp_path):
    """JAX (seconds to import) loads only when --framework jax is asked for."""
    torch_run = [*TINY, "--algo", "ppo", "--n-envs", "1", "--hyperparams", "n_steps=64", "batch_size=64", "n_epochs=1"]
    torch_run += ["--out", str(tmp_path / "r")]
    code = (
        "import contextlib, io, sys\n"
        "from mobman.training import cli\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        "    cli.build_parser().parse_args(['--help'])\n"
        "heavy = ('jax', 'sbx', 'flax', 'torch')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
        f"assert cli.main({torch_run!r}) == 0\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert [line for line in result.stdout.splitlines() if line.startswith("[")] == ["[]", "['torch']"]


def test_torch_stays_the_default_framework_and_its_runs_record_it():
    from mobman.training.cli import _settings, build_parser

    parser = build_parser()
    settings = _settings(parser.parse_args(["--algo", "sac", "--env", "mobman/Reach3R-v0"]), parser)
    assert settings.framework == "torch" and settings.run_dir.parts[:2] == ("runs", "sac")
    settings = _settings(
        parser.parse_args(["--algo", "sac", "--env", "mobman/Reach3R-v0", "--framework", "jax"]), parser
    )
    assert settings.framework == "jax" and settings.run_dir.parts[:2] == ("runs", "sac_jax")
    assert get_algorithm("sac").framework == "torch" and get_algorithm("sac").class_path == "stable_baselines3:SAC"


def test_each_framework_reads_its_own_yaml_files():
    assert default_hyperparams_path(get_algorithm("tqc")).parent.name == "hyperparams"
    assert default_hyperparams_path(get_algorithm("tqc", "jax")).parent.name == "jax"
    for framework in ("torch", "jax"):
        assert default_hyperparams_path(get_algorithm("crossq", framework)).is_file()


@pytest.mark.skipif(not HAS_SBX, reason="the jax extra is not installed")
def test_jax_policy_kwargs_name_flax_activations_and_refuse_torch_modules():
    from flax import linen

    kwargs = parse_literal("dict(activation_fn=nn.tanh, net_arch=[64])", "policy_kwargs", "jax")
    assert kwargs == {"activation_fn": linen.tanh, "net_arch": [64]}
    with pytest.raises(ValueError, match="'Tanh' in .* is no flax.linen function"):
        parse_literal("dict(activation_fn=nn.Tanh)", "policy_kwargs", "jax")
    entry = load_hyperparams(get_algorithm("ppo", "jax"), "mobman/Reach3R-v0")
    assert "nn.tanh" in entry["policy_kwargs"]
    with pytest.raises(ValueError, match="unknown hyper-parameter 'tau' for crossq"):
        load_hyperparams(get_algorithm("crossq", "jax"), "mobman/Reach3R-v0", {"tau": 0.01})


@pytest.mark.skipif(not HAS_SBX, reason="the jax extra is not installed")
@pytest.mark.parametrize("name", ["ppo", "sac", "td3", "tqc", "crossq", "her"])
def test_every_jax_yaml_entry_resolves_and_covers_every_registered_id(name):
    import mobman.envs
    from mobman.training.experiment import resolve_hyperparams
    from mobman.training.hyperparams import read_hyperparams_file

    algorithm = get_algorithm(name, "jax")
    content = read_hyperparams_file(default_hyperparams_path(algorithm))
    assert not sorted(set(mobman.envs.ENV_IDS) - set(content))
    for env_id in [e for e in content if e.endswith("Goal-v0") == algorithm.her]:
        resolved = resolve_hyperparams(algorithm, load_hyperparams(algorithm, env_id), env_id)
        assert resolved.n_timesteps > 0 and resolved.n_envs >= 1
