"""``mobman-train tune``: a Ray Tune study of tiny trials writes a YAML that ``mobman-train --conf-file`` trains."""

from __future__ import annotations

import json
import subprocess
import sys

import yaml

from mobman.training import runs, tune
from tests.cluster import free_port
from tests.training.helpers import run_main

ENV = "mobman/Reach3R-v0"
ENV_KWARGS = ["--env-kwargs", "backend=kinematic", "max_episode_steps=50"]
#: Two PPO trials of 256 steps with small networks; their learning rate, discounts, clip range and entropy are searched.
STUDY = ["tune", "--algo", "ppo", "--env", ENV, "--trials", "2", "--timesteps", "256", "--n-envs", "1", *ENV_KWARGS]
STUDY += ["--hyperparams", "n_steps=64", "batch_size=64", "n_epochs=2", "policy_kwargs=dict(net_arch=[16])"]
STUDY += ["--report-every", "128", "--grace-steps", "128", "--episodes", "5"]


def test_a_study_runs_its_trials_as_run_directories_and_its_best_yaml_trains_with_mobman_train(tmp_path, capsys):
    out = tmp_path / "study"
    # its own process, as from the command line: a process keeps the Ray token it first loaded, and this one may
    # have joined another cluster before
    command = [sys.executable, "-m", "mobman.training", *STUDY, "--out", str(out)]
    study_run = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert study_run.returncode == 0, study_run.stderr[-3000:]
    assert "best: trial" in study_run.stdout and "--conf-file" in study_run.stdout
    study = json.loads((out / tune.STUDY_FILE).read_text())
    assert len(study["trials"]) == 2
    searched = set(tune.SEARCH_SPACES["ppo"]) - {"n_steps", "batch_size", "n_epochs"}
    for trial in study["trials"]:
        assert set(trial["config"]) == searched and trial["error"] is None
        assert 128 <= trial[tune.TIME_ATTR] <= 256 and 0.0 <= trial[tune.METRIC] <= 1.0
        info = runs.read_run_info(trial["run_dir"])  # every trial is a mobman-train run directory
        config = yaml.safe_load((out / tune.TRIALS / trial["trial_id"] / "config.yml").read_text())
        assert info["algo"] == "ppo" and info["n_timesteps"] == 256 and info["status"] in ("finished", "interrupted")
        assert {key: config[key] for key in searched} == trial["config"] and config["n_steps"] == 64
    best = study["best"]
    assert best[tune.METRIC] == max(trial[tune.METRIC] for trial in study["trials"])

    # rl-zoo3's format, read by the code path of mobman-train --conf-file
    path = out / tune.BEST_FILE
    entry = yaml.safe_load(path.read_text())[ENV]
    assert {key: entry[key] for key in searched} == best["config"] and entry["n_timesteps"] == 256
    run_dir = tmp_path / "best-run"
    argv = ["--algo", "ppo", "--env", ENV, "--conf-file", str(path), "--timesteps", "64", *ENV_KWARGS]
    status, error = run_main(capsys, [*argv, "--eval-freq", "0", "--no-progress-bar", "-v", "0", "--out", str(run_dir)])
    assert status == 0, error
    trained = yaml.safe_load((run_dir / "config.yml").read_text())
    assert trained == {**entry, "n_timesteps": 64}
    assert runs.read_run_info(run_dir)["hyperparams_file"] == tune.BEST_FILE


def test_a_key_the_algorithm_does_not_take_is_refused_before_ray_starts(tmp_path, capsys):
    status, error = run_main(capsys, [*STUDY, "--hyperparams", "buffer_size=10", "--out", str(tmp_path / "s")])
    assert status == 2 and "unknown hyper-parameter 'buffer_size' for ppo" in error
    assert not (tmp_path / "s").exists()


def test_an_address_where_no_cluster_answers_is_refused(tmp_path, capsys):
    address = f"127.0.0.1:{free_port()}"
    status, error = run_main(capsys, [*STUDY, "--ray", address, "--out", str(tmp_path / "s")])
    assert status == 2 and f"no Ray cluster answers at --ray {address}" in error
    assert not (tmp_path / "s").exists()


def test_tune_without_ray_installed_names_the_extra_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    status, error = run_main(capsys, [*STUDY, "--out", str(tmp_path / "s")])
    assert status == 2 and 'pip install "mobman[cluster]"' in error and not (tmp_path / "s").exists()
