"""The comparison script creates, resumes or keeps each run, and hands every run directory to mobman-eval."""

from __future__ import annotations

import json
import re
import shlex

import pytest

from mobman.training import compare, runs
from tests.training.conftest import FAST_ENV_KWARGS
from tests.training.helpers import fast_settings, train_fast

#: The env keywords of the fast runs, as a grid gives them.
FAST = [f"{key}={value}" for key, value in FAST_ENV_KWARGS.items()]


def test_train_command_creates_resumes_or_keeps_a_run(tmp_path):
    args = compare.build_parser().parse_args(["--timesteps", "64", "--env-kwargs", *FAST])
    run_dir = tmp_path / "ppo_seed0"
    command = compare.train_command("ppo", 0, run_dir, args)
    assert command[1:3] == ["-m", "mobman.training"]
    assert command[command.index("--algo") + 1] == "ppo" and command[command.index("--timesteps") + 1] == "64"
    assert command[command.index("--env-kwargs") + 1 :][:2] == FAST

    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64))
    assert compare.train_command("ppo", 0, run_dir, args) == []

    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    runs.atomic_write_json(run_dir / runs.RUN_FILE, {**info, "status": "running"})
    assert compare.train_command("ppo", 0, run_dir, args)[-4:] == ["--resume", str(run_dir), "--timesteps", "64"]


def test_vec_env_is_passed_to_new_runs_only_when_given(tmp_path):
    parser = compare.build_parser()
    plain = compare.train_command("ppo", 1, tmp_path / "ppo_seed1", parser.parse_args([]))
    assert "--vec-env" not in plain and plain[plain.index("--seed") + 1] == "1"
    chosen = compare.train_command("ppo", 1, tmp_path / "ppo_seed1", parser.parse_args(["--vec-env", "subproc"]))
    assert chosen[chosen.index("--vec-env") + 1] == "subproc"


def test_report_flags_reach_the_evaluation_command_only_when_given(tmp_path):
    parser = compare.build_parser()
    runs_ = [tmp_path / "sac_seed0", tmp_path / "tqc_seed0"]
    plain = compare.evaluation_command(runs_, runs_[1:], tmp_path / "eval", parser.parse_args(["--no-progress-bar"]))
    assert "--no-report" not in plain and "--no-animation" not in plain and plain[-1] == "--no-progress"
    assert plain.count("--stochastic") == 1 and plain[plain.index("--stochastic") + 1] == str(runs_[1])
    assert plain[plain.index("--out") + 1] == str(tmp_path / "eval")
    quiet = parser.parse_args(["--no-report", "--no-animation", "--batch-models"])
    command = compare.evaluation_command(runs_, [], tmp_path / "eval", quiet)
    assert command[-3:] == ["--batch-models", "--no-report", "--no-animation"] and "--stochastic" not in command


def test_unknown_algorithm_is_refused(capsys, tmp_path):
    assert compare.main(["--algos", "ppo", "a3c", "--out", str(tmp_path)]) == 2
    assert "unknown algorithm 'a3c'" in capsys.readouterr().err


def _row(algo, seed, success, requested=300_000):
    return {"algo": algo, "seed": seed, "success": success, "steps": requested + 17, "requested_steps": requested}


def test_target_verdicts_count_seeds_and_the_mean_shortfall():
    rows = [_row("ppo", s, v, 2_000_000) for s, v in enumerate((0.855, 0.97, 0.925))]
    rows += [_row("sac", s, v) for s, v in enumerate((0.835, 0.835, 0.88))]
    rows += [_row("td3", 0, 0.51), _row("tqc", 0, 0.95, requested=600_000)]
    ppo, sac, td3, tqc = compare.target_verdicts(rows)
    assert (ppo["met"], ppo["shortfall"], ppo["seeds"]) == (2, 0.0, 3)
    assert (sac["met"], sac["shortfall"]) == (0, 5.0) and sac["mean_success"] == pytest.approx(0.85)
    assert td3["target"] is None and td3["met"] is None
    # asked for more steps than the budget: no verdict, however high the success
    assert (tqc["met"], tqc["shortfall"]) == (0, None)
    text = compare.format_results([], [ppo, sac, td3, tqc])
    assert "met by 2, met by the mean" in text and "mean short by 5.0 points" in text and "not comparable" in text
    assert "training wall time" not in text
    timed = [{**row, "ci_low": 0.5, "ci_high": 0.9, "steps_per_second": 90.0} for row in rows[:4]]
    for row, seconds in zip(timed, (1000.0, 2000.0, 3000.0, 1200.0)):
        row["training_seconds"] = seconds
    assert compare.format_results(timed, []).endswith("training wall time: 7,200 s (2.00 h) over 4 runs, every "
                                                      "session of each run, whichever command trained it")  # fmt: skip
    timed[0]["training_seconds"] = None  # a run trained before run.json kept its time: counted apart
    assert compare.format_results(timed, []).endswith(
        "training wall time: 6,200 s (1.72 h) over 3 runs, every session of each run, whichever command trained "
        "it (1 more trained before run.json kept its time)"
    )


def test_no_train_scores_finished_runs_only_and_stores_the_table(tmp_path, capsys):
    """Also with --stochastic: each run is scored twice, and each way gets its own row and verdict."""
    finished = tmp_path / "runs" / "sac_seed0"
    train_fast(fast_settings("sac", "mobman/Reach3R-v0", finished, timesteps=160))
    train_fast(fast_settings("td3", "mobman/Reach3R-v0", tmp_path / "runs" / "td3_seed0", timesteps=160))
    argv = ["--algos", "sac", "td3", "ppo", "--seeds", "1", "--env-kwargs", "backend=kinematic", "max_episode_steps=20"]
    argv += ["--controllers", "hybrid", "--episodes", "3", "--out", str(tmp_path), "--no-train", "--no-progress-bar"]
    argv += ["--stochastic", "--no-animation"]
    assert compare.main(argv) == 0
    out = capsys.readouterr().out
    assert "ppo seed 0: not trained or not finished, left out" in out
    assert not (tmp_path / "runs" / "ppo_seed0").exists()
    log = json.loads((tmp_path / "compare.json").read_text())
    assert shlex.split(log["command"]) == [*compare.PROG.split(), *argv]  # a line the shell runs again
    row, sampled, td3 = log["results"]  # a TD3 policy is deterministic: scored once
    assert (td3["algo"], td3["actions"]) == ("td3", "mode")
    summary = json.loads((tmp_path / "eval" / "summary.json").read_text())
    assert row["label"] == "sb3:sac_seed0" and row["steps"] == 160 and row["requested_steps"] == 160
    assert row["success"] == summary["policies"]["sb3:sac_seed0"]["success_rate"]["value"]
    assert (sampled["label"], sampled["actions"], row["actions"]) == ("sb3:sac_seed0:sampled", "sampled", "mode")
    assert sampled["success"] == summary["policies"]["sb3:sac_seed0:sampled"]["success_rate"]["value"]
    assert [(v["algo"], v["actions"]) for v in log["targets"]] == [("sac", "mode"), ("sac", "sampled"), ("td3", "mode")]
    assert all(v["shortfall"] is not None for v in log["targets"][:2])
    assert "sac       0 mode            160" in out and "sac       0 sampled         160" in out
    assert "sac (sampled actions): mean success" in out
    assert (tmp_path / "eval" / "report.md").is_file() and not list((tmp_path / "eval").rglob("*.gif"))


def test_parallel_runs_train_at_once_each_with_its_own_log(tmp_path, capsys):
    argv = ["--algos", "sac", "td3", "--seeds", "1", "--timesteps", "64", "--parallel", "2"]
    argv += ["--env-kwargs", "backend=kinematic", "max_episode_steps=20", "--eval-freq", "0"]
    argv += ["--controllers", "hybrid", "--episodes", "2", "--out", str(tmp_path), "--no-progress-bar", "--no-report"]
    assert compare.main(argv) == 0
    out = capsys.readouterr().out
    for name in ("sac_seed0", "td3_seed0"):
        info = json.loads((tmp_path / "runs" / name / runs.RUN_FILE).read_text())
        assert info["status"] == "finished" and info["num_timesteps"] == 64
        assert f"output in {tmp_path / 'logs' / name}.log" in out
        assert "run directory" in (tmp_path / "logs" / f"{name}.log").read_text()
    log = json.loads((tmp_path / "compare.json").read_text())
    assert [(r["algo"], r["seed"]) for r in log["runs"]] == [("sac", 0), ("td3", 0)]
    assert all(r["seconds"] > 0 for r in log["runs"]) and len(log["results"]) == 2
    assert "--no-report" in log["eval_command"] and not (tmp_path / "eval" / "report.md").exists()
    assert all(0 < r["training_seconds"] <= s["seconds"] for r, s in zip(log["results"], log["runs"]))
    assert log["eval_seconds"] > 0 and "training wall time:" in out
    # the session: its command, its wall time split into the runs (at once: as long as the longer) and the scoring
    (session,) = log["sessions"]
    assert session["command"] == log["command"] and session["status"] == 0
    # (a record keeps tenths of a second)
    assert max(r["seconds"] for r in log["runs"]) <= session["training_seconds"] + 0.05 < session["seconds"]
    assert log["eval_seconds"] <= session["scoring_seconds"] + 0.1
    assert session["seconds"] == pytest.approx(session["training_seconds"] + session["scoring_seconds"], abs=0.2)
    assert compare.format_sessions(log["sessions"]) in out and "over 1 session: training" in out


def test_a_failed_run_stops_the_next_from_starting(tmp_path, capsys):
    blocked = tmp_path / "runs" / "td3_seed0"
    blocked.mkdir(parents=True)
    (blocked / "notes.txt").write_text("not a run")
    argv = ["--algos", "td3", "sac", "--seeds", "1", "--timesteps", "64", "--env-kwargs", "backend=kinematic"]
    argv += ["--out", str(tmp_path), "--no-progress-bar"]
    assert compare.main(argv) == 2
    assert "training td3 seed 0 failed (2)" in capsys.readouterr().err
    assert not (tmp_path / "runs" / "sac_seed0").exists() and not (tmp_path / "eval").exists()
    # each session is recorded, the failed ones too, with no results
    assert compare.main(argv) == 2
    log = json.loads((tmp_path / "compare.json").read_text())
    assert [s["status"] for s in log["sessions"]] == [2, 2] and "results" not in log
    assert all(s["scoring_seconds"] == pytest.approx(0.0, abs=0.2) for s in log["sessions"])
    assert all(s["seconds"] >= s["training_seconds"] > 0 for s in log["sessions"])


def test_sessions_add_up_to_the_whole_comparison_and_say_which_were_stopped_or_killed():
    sessions = [
        {"seconds": 3600.0, "training_seconds": 3000.0, "scoring_seconds": 600.0, "status": 130},
        {"seconds": 0.0, "training_seconds": 0.0, "scoring_seconds": None, "status": None},
        {"seconds": 1800.0, "training_seconds": 1200.0, "scoring_seconds": 600.0, "status": 0},
    ]
    assert compare.format_sessions(sessions) == (
        "command wall time: 5,400 s (1.50 h) over 3 sessions (1 stopped, 1 killed outright, its time unknown): "
        "training 4,200 s, scoring 1,200 s"
    )
    assert compare.format_sessions(sessions[2:]) == (
        "command wall time: 1,800 s (0.50 h) over 1 session: training 1,200 s, scoring 600 s"
    )


@pytest.mark.parametrize(
    "text, why",
    [("{", "Expecting property name"), ('{"sessions": 3}', "'sessions' is not a list"), ('{"sessions": [{}]}', "")],
)
def test_a_damaged_compare_json_is_named_and_left_as_it_is(tmp_path, capsys, text, why):
    (tmp_path / "compare.json").write_text(text)
    argv = ["--algos", "sac", "--seeds", "1", "--timesteps", "64", "--env-kwargs", "backend=kinematic"]
    assert compare.main([*argv, "--out", str(tmp_path), "--no-progress-bar"]) == 2
    error = capsys.readouterr().err
    assert f"{tmp_path / 'compare.json'} is damaged" in error and why in error and "move it away" in error
    assert (tmp_path / "compare.json").read_text() == text and not (tmp_path / "runs" / "sac_seed0").exists()


def test_per_algorithm_values_reach_variants_through_their_algorithm():
    names = ["ppo", "ppo-penalty", "sac", "tqc"]
    chosen = compare.per_algorithm(["jax", "ppo=torch", "tqc=torch"], "--framework", names)
    assert chosen == {"ppo": "torch", "ppo-penalty": "torch", "sac": "jax", "tqc": "torch"}
    # the grid name wins over its algorithm
    assert compare.per_algorithm(["ppo=a", "ppo-penalty=b"], "--conf-file", names) == {"ppo": "a", "ppo-penalty": "b"}
    assert compare.per_algorithm(None, "--framework", names) == {}
    with pytest.raises(ValueError, match=r"--framework: 'td3=jax' names 'td3', which is not in --algos"):
        compare.per_algorithm(["td3=jax"], "--framework", names)
    with pytest.raises(ValueError, match=r"two values for every algorithm \('jax', 'torch'\)"):
        compare.per_algorithm(["jax", "torch"], "--framework", names)


def test_variant_backend_and_framework_reach_the_training_command(tmp_path):
    argv = ["--algos", "ppo-penalty", "ppo-lagrangian", "sac", "--framework", "jax", "ppo=torch"]
    argv += ["--conf-file", "ppo=mine.yml", "--env-kwargs", "success_bonus=10", "--backends", "kinematic", "pymunk"]
    args = compare.build_parser().parse_args(argv)
    penalty = compare.train_command("ppo-penalty", 0, tmp_path / "a", args, "pymunk")
    assert penalty[penalty.index("--algo") + 1] == "ppo" and penalty.count("--env-kwargs") == 1
    kwargs = penalty[penalty.index("--env-kwargs") + 1 :]
    assert kwargs == ["success_bonus=10", "singularity_penalty=1.0", "constraint_penalty=1.0", "backend=pymunk"]
    assert (
        penalty[penalty.index("--framework") + 1] == "torch" and penalty[penalty.index("--conf-file") + 1] == "mine.yml"
    )
    lagrangian = compare.train_command("ppo-lagrangian", 0, tmp_path / "b", args, "kinematic")
    assert lagrangian[-2:] == ["--lagrangian-budget", "0.05"] and "backend=kinematic" in lagrangian
    sac = compare.train_command("sac", 0, tmp_path / "c", args, "kinematic")
    assert sac[sac.index("--framework") + 1] == "jax" and "--conf-file" not in sac
    evaluation = compare.evaluation_command([tmp_path / "c"], [], tmp_path / "eval", args, "pymunk")
    assert evaluation[evaluation.index("--env-kwargs") + 1 :][:2] == ["success_bonus=10", "backend=pymunk"]


def test_training_env_kwargs_reach_each_algorithm_s_runs_and_not_the_evaluation(tmp_path):
    argv = ["--algos", "ppo", "ppo-joint-penalty", "sac", "tqc", "--env-kwargs", "backend=kinematic"]
    argv += ["--train-env-kwargs", "success_bonus=10", "goal_features=True", "ppo:success_bonus=50"]
    argv += ["ppo:goal_features=False", "ppo-joint-penalty:constraint_penalty=5", "tqc:success_bonus=20"]
    args = compare.build_parser().parse_args(argv)
    assert compare.check_grid(args) == ["ppo", "ppo-joint-penalty", "sac", "tqc"]

    def kwargs(algo):
        command = compare.train_command(algo, 0, tmp_path / algo, args)
        items = command[command.index("--env-kwargs") + 1 :]
        return items[: next((i for i, item in enumerate(items) if item.startswith("--")), len(items))]

    assert compare.parse_assignments(kwargs("ppo"), "") == {
        "backend": "kinematic", "success_bonus": 50, "goal_features": False,
    }  # fmt: skip
    # a variant's own keywords come first and an item naming it wins over one naming its algorithm
    assert compare.parse_assignments(kwargs("ppo-joint-penalty"), "") == {
        "backend": "kinematic", "constraint_penalty": 5, "success_bonus": 50, "goal_features": False,
    }  # fmt: skip
    assert compare.parse_assignments(kwargs("sac"), "") == {
        "backend": "kinematic", "success_bonus": 10, "goal_features": True,
    }  # fmt: skip
    assert compare.parse_assignments(kwargs("tqc"), "")["success_bonus"] == 20
    evaluation = compare.evaluation_command([tmp_path / "sac"], [], tmp_path / "eval", args)
    assert evaluation[evaluation.index("--env-kwargs") + 1] == "backend=kinematic"
    assert not any("goal_features" in item or "success_bonus" in item for item in evaluation)


def test_backends_give_each_run_its_own_folder_and_log(tmp_path):
    args = compare.build_parser().parse_args(
        ["--algos", "ppo", "ppo-penalty", "--seeds", "2", "--backends", "kinematic", "pymunk"]
    )
    jobs = compare.grid_jobs(["ppo", "ppo-penalty"], tmp_path, args)
    assert [job.run_dir.relative_to(tmp_path).as_posix() for job in jobs[:3]] == [
        "runs/kinematic/ppo_seed0",
        "runs/kinematic/ppo_seed1",
        "runs/kinematic/ppo-penalty_seed0",
    ]
    assert (
        len(jobs) == 8 and len({job.log_name for job in jobs}) == 8 and jobs[-1].log_name == "pymunk_ppo-penalty_seed1"
    )
    assert jobs[-1].name == "ppo-penalty seed 1 (pymunk)" and jobs[-1].record(seconds=1.0)["backend"] == "pymunk"
    plain = compare.grid_jobs(["ppo"], tmp_path, compare.build_parser().parse_args(["--seeds", "1"]))
    assert plain[0].run_dir == tmp_path / "runs" / "ppo_seed0" and "backend" not in plain[0].record()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--backends", "mujoco"], "--backends: unknown backend 'mujoco'; the envs have kinematic, pymunk"),
        (["--backends", "pymunk", "--env-kwargs", "backend=kinematic"], "both choose the backend"),
        (["--algos", "ppo", "PPO"], "--algos names an algorithm twice"),
        (["--algos", "ppo", "--conf-file", "ppo=missing.yml"], "cannot read hyper-parameter file 'missing.yml'"),
        (
            ["--algos", "crossq", "--framework", "jax", "--hyperparams", "tau=0.1"],
            "unknown hyper-parameter 'tau' for crossq",
        ),
        (["--algos", "ppo-penalty", "--framework", "tf"], "unknown framework 'tf'"),
        (["--algos", "ppo", "--train-env-kwargs", "sac:goal_features=True"], "names 'sac', which is not in --algos"),
        (["--train-env-kwargs", "backend=pymunk"], "sets 'backend'; it takes the reward's and the observation's"),
        (["--train-env-kwargs", "goal_features"], "expected KEY=VALUE or ALGO:KEY=VALUE, got 'goal_features'"),
    ],
)
def test_bad_grid_options_are_refused_before_anything_runs(tmp_path, capsys, argv, message):
    assert compare.main([*argv, "--out", str(tmp_path / "out")]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_backends_score_each_backend_and_tabulate_variants_by_name(tmp_path, capsys):
    for backend in ("kinematic", "pymunk"):
        for name in ("ppo", "ppo-penalty"):
            env_kwargs = {**FAST_ENV_KWARGS, "backend": backend}
            run_dir = tmp_path / "runs" / backend / f"{name}_seed0"
            train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64, env_kwargs=env_kwargs))
    argv = ["--algos", "ppo", "ppo-penalty", "--seeds", "1", "--backends", "kinematic", "pymunk"]
    argv += ["--env-kwargs", "max_episode_steps=20", "--controllers", "hybrid", "--episodes", "2"]
    argv += ["--out", str(tmp_path), "--no-train", "--no-progress-bar", "--no-report"]
    assert compare.main(argv) == 0
    out = capsys.readouterr().out
    log = json.loads((tmp_path / "compare.json").read_text())
    assert [(r["backend"], r["algo"]) for r in log["results"]] == [
        ("kinematic", "ppo"),
        ("kinematic", "ppo-penalty"),
        ("pymunk", "ppo"),
        ("pymunk", "ppo-penalty"),
    ]
    assert [(v["backend"], v["algo"], v["target"] is None) for v in log["targets"]][:2] == [
        ("kinematic", "ppo", False),
        ("kinematic", "ppo-penalty", True),
    ]
    for backend in ("kinematic", "pymunk"):
        command = log["eval_commands"][backend]
        assert f"backend={backend}" in command and command[command.index("--out") + 1] == str(
            tmp_path / "eval" / backend
        )
        summary = json.loads((tmp_path / "eval" / backend / "summary.json").read_text())
        assert {"sb3:ppo_seed0", "sb3:ppo-penalty_seed0", "hybrid"} <= set(summary["policies"])
    assert "pymunk: ppo-penalty: mean success" in out and out.count("kinematic  ppo-penalty") == 1


def test_timesteps_per_algorithm_reach_new_and_resumed_runs(tmp_path):
    args = compare.build_parser().parse_args(["--algos", "ppo", "sac", "--timesteps", "300000", "ppo=2e6"])
    ppo = compare.train_command("ppo-lagrangian", 0, tmp_path / "p", args)
    sac = compare.train_command("sac", 0, tmp_path / "s", args)
    assert ppo[ppo.index("--timesteps") + 1] == "2e6" and sac[sac.index("--timesteps") + 1] == "300000"
    run_dir = tmp_path / "ppo_seed0"
    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64))
    kept = compare.build_parser().parse_args(["--timesteps", "sac=9", "ppo=64", "--env-kwargs", *FAST])
    assert compare.train_command("ppo", 0, run_dir, kept) == []
    longer = compare.build_parser().parse_args(["--timesteps", "ppo=128", "--env-kwargs", *FAST])
    longer = compare.train_command("ppo", 0, run_dir, longer)
    assert longer[-4:] == ["--resume", str(run_dir), "--timesteps", "128"]


def test_a_bad_step_count_is_refused_naming_the_algorithm(tmp_path, capsys):
    assert compare.main(["--algos", "ppo", "sac", "--timesteps", "sac=-5", "--out", str(tmp_path / "o")]) == 2
    assert "--timesteps (sac): must be a positive integer, got '-5'" in capsys.readouterr().err


def test_a_backend_without_finished_runs_still_scores_its_controllers_on_that_backend(tmp_path, capsys):
    argv = ["--algos", "ppo", "--seeds", "1", "--backends", "pymunk", "--env-kwargs", "max_episode_steps=20"]
    argv += ["--controllers", "hybrid", "--episodes", "1", "--out", str(tmp_path), "--no-train", "--no-progress-bar"]
    assert compare.main([*argv, "--no-report"]) == 0
    capsys.readouterr()
    log = json.loads((tmp_path / "compare.json").read_text())
    command = log["eval_commands"]["pymunk"]
    assert "backend=pymunk" in command and command[command.index("--out") + 1] == str(tmp_path / "eval" / "pymunk")
    summary = json.loads((tmp_path / "eval" / "pymunk" / "summary.json").read_text())
    assert summary["env_kwargs"]["backend"] == "pymunk" and log["results"] == []


def test_ray_cpus_of_a_subproc_run_come_from_its_own_framework_and_file(tmp_path):
    from mobman.training.cluster import run_cpus

    conf = tmp_path / "ppo.yml"
    conf.write_text("mobman/Reach3R-v0:\n  policy: MlpPolicy\n  n_envs: 3\n")
    parser = compare.build_parser()
    args = parser.parse_args(["--algos", "ppo", "--vec-env", "subproc"])
    assert run_cpus("ppo", args) == 8  # the packaged ppo.yml
    assert run_cpus("ppo", args, "torch", str(conf)) == 3
    assert run_cpus("ppo", args, "jax", "training/hyperparams/ppo_many_envs.yml") == 256
    overridden = parser.parse_args(["--algos", "ppo", "--vec-env", "subproc", "--hyperparams", "n_envs=5"])
    assert run_cpus("ppo", overridden, "torch", str(conf)) == 5
    assert run_cpus("ppo", parser.parse_args(["--algos", "ppo"]), "torch", str(conf)) == 1  # one process


def test_an_existing_run_of_other_settings_is_refused_naming_each_difference(tmp_path, capsys):
    """A kept or resumed run must be the grid's: otherwise the comparison would score a run it did not ask for."""
    run_dir = tmp_path / "runs" / "ppo_seed0"
    env_kwargs = {**FAST_ENV_KWARGS, "goal_features": True}
    train_fast(fast_settings("ppo", "mobman/Reach3R-v0", run_dir, timesteps=64, env_kwargs=env_kwargs))
    parse = compare.build_parser().parse_args
    same = parse(["--env-kwargs", *FAST, "--train-env-kwargs", "goal_features=True", "--timesteps", "64"])
    assert compare.train_command("ppo", 0, run_dir, same) == []
    cases = {
        ("--env-kwargs", *FAST): "goal_features=True, which the grid does not set",
        ("--env-kwargs", *FAST, "goal_features=True", "success_bonus=10"): "no success_bonus, not success_bonus=10",
        ("--env-kwargs", *FAST, "goal_features=False"): "goal_features=True, not False",
        ("--env-kwargs", *FAST, "goal_features=True", "--framework", "jax"): "framework 'torch', not 'jax'",
    }
    for argv, problem in cases.items():
        with pytest.raises(ValueError, match=re.escape(problem)):
            compare.train_command("ppo", 0, run_dir, parse(list(argv)))
    with pytest.raises(ValueError, match="no Lagrangian multiplier"):
        compare.train_command("ppo-lagrangian", 0, run_dir, parse(["--env-kwargs", *FAST, "goal_features=True"]))
    with pytest.raises(ValueError, match="seed 0, not 1"):
        compare.train_command("ppo", 1, run_dir, parse(["--env-kwargs", *FAST, "goal_features=True"]))
    before = (run_dir / runs.RUN_FILE).read_bytes()
    argv = ["--algos", "ppo", "--seeds", "1", "--env-kwargs", *FAST, "success_bonus=5", "--out", str(tmp_path)]
    assert compare.main([*argv, "--no-progress-bar"]) == 2
    err = capsys.readouterr().err
    assert f"{run_dir} holds a run of other settings than this grid's ppo seed 0" in err
    assert "no success_bonus, not success_bonus=5" in err and "give another --out" in err
    assert (run_dir / runs.RUN_FILE).read_bytes() == before and not (tmp_path / "eval").exists()
