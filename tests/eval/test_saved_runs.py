"""A saved SB3 run is scored by the same code as the controllers."""

import json

import pytest

from mobman.eval.cli import main
from mobman.eval.storage import JsonLines
from mobman.training.runs import FINAL, MODEL_FILE, RUN_FILE, RUN_FORMAT

ENV = "mobman/Reach3R-v0"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """An untrained PPO model saved in mobman-train's run layout (what is loaded is real SB3)."""
    from stable_baselines3 import PPO

    from mobman.eval.runner import make_env

    folder = tmp_path_factory.mktemp("ppo-run")
    env = make_env(ENV, {"backend": "kinematic"})
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu")
    (folder / FINAL).mkdir()
    model.save(folder / FINAL / MODEL_FILE)
    env.close()
    info = {"format": RUN_FORMAT, "algo": "ppo", "env_id": ENV, "env_kwargs": {}, "seed": 0}
    (folder / RUN_FILE).write_text(json.dumps(info))
    return folder


def test_a_saved_run_is_scored_beside_a_controller_on_the_same_starts(capsys, tmp_path, run_dir):
    status = main(
        [
            "--policy",
            "pinv",
            "--policy",
            str(run_dir),
            "--episodes",
            "2",
            "--workers",
            "1",
            "--env-kwargs",
            "backend=kinematic",
            "max_episode_steps=50",
            "--out",
            str(tmp_path),
            "--no-report",
            "--no-progress",
        ]
    )
    assert status == 0, capsys.readouterr().err
    lines = JsonLines(tmp_path / "episodes.jsonl").read()
    agent = [line for line in lines if line["policy"].startswith("sb3:")]
    assert len(agent) == 2 and all(line["switches"] is None for line in agent)
    assert [line["seed"] for line in agent] == [line["seed"] for line in lines if line["policy"] == "pinv"]


def test_a_run_trained_for_another_env_is_refused(capsys, tmp_path, run_dir):
    status = main(
        [
            "--policy",
            str(run_dir),
            "--env",
            "mobman/ReachRPR-v0",
            "--episodes",
            "1",
            "--env-kwargs",
            "backend=kinematic",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert status == 2 and "trained for 'mobman/Reach3R-v0'" in err and "Traceback" not in err
