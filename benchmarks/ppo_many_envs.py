"""Wall time of PPO to a success rate: the 8-env configuration against the many-env one, in the same run.

Usage::

    python benchmarks/ppo_many_envs.py [--seed S] [--budget STEPS] [--target 0.9] [--eval-freq STEPS]
                                       [--eval-episodes N] [--configs baseline many_envs] [--out RESULT.json]

Two PPO configurations train ``mobman/Reach3R-v0`` (kinematic backend) with
the same seed, one after the other, through the project's experiment
manager (:func:`mobman.training.experiment.prepare_run`, the code path of
``mobman-train``):

* ``baseline``: ``training/hyperparams/ppo.yml`` (8 envs, n_steps 512,
  batch 256, 10 epochs) on ``--vec-env dummy``, one torch thread;
* ``many_envs``: ``training/hyperparams/ppo_many_envs.yml`` on ``--vec-env
  native`` (one batched vector env), with :data:`CONFIGS`' torch threads.

Each is stopped when the deterministic policy reaches ``--target`` success
or at its budget: ``--budget`` steps, else the ``n_timesteps`` of its file
(which is also the length a ``lin_`` learning-rate schedule decays over).
Success is measured as the evaluation harness measures it (``mobman-eval``,
the RL study's figures): the policy plays the
harness's seeded suite of ``--eval-episodes`` starts (suite seed
``--suite-seed``) and an episode succeeds if the end effector comes within
the env's tolerance of the set-point before the time limit
(:func:`mobman.eval.metrics.episode_metrics`).  The episodes are stepped as
one batch through the id's native vector env
(:func:`mobman.eval.batched.run_batch`) with the training ``VecNormalize``'s
observation statistics, every ``--eval-freq`` steps at the first rollout
start (right after an update) past each multiple.

Reported per configuration: the steps trained when the target was first
reached, the training wall time to it (from the start of ``learn`` to that
evaluation, the evaluations' own time taken out) and its CPU time (the same
span on this process's CPU clock), steps/s over the wall time,
and the evaluations; then the ratio of the two wall times (``ratio``, or
``ratio_at_least`` when only the many-env run reached the target) and of the
two CPU times (``cpu_ratio``, ``cpu_ratio_at_least``).  The result is
written atomically as JSON to ``--out`` after each configuration, and a
rerun with the same ``--out`` and settings skips the configurations it
holds, so an interrupted run continues with the next one.

The success rate is estimated on a finite suite and looked at many times,
so its first crossing of the target tends to come early; both runs are
looked at every ``--eval-freq`` steps.  The ratio compares two runs of one
seed, timed one after the other: other work on the machine slows whichever
run it overlaps, so the JSON keeps the load average after each run.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from mobman.envs.arguments import non_negative_int, positive_int
from mobman.eval.machine import available_cores
from mobman.eval.storage import read_json, write_json

ENV_ID = "mobman/Reach3R-v0"
ENV_KWARGS = {"backend": "kinematic"}
HYPERPARAMS_FOLDER = Path(__file__).resolve().parent.parent / "training" / "hyperparams"


@dataclass(frozen=True)
class Config:
    """One PPO configuration to time: its hyper-parameter file, vectorisation and torch threads."""

    hyperparams_file: str
    vec_env: str
    torch_threads: int


#: The configurations, in the order they train.
CONFIGS = {
    "baseline": Config("ppo.yml", "dummy", 1),
    "many_envs": Config("ppo_many_envs.yml", "native", 1),
}


def parse_fraction(text: str) -> float:
    """A number in (0, 1] (a success rate to reach)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python benchmarks/ppo_many_envs.py",
        description="Time PPO to a success rate: the 8-env configuration against the many-env one, same run.",
    )
    parser.add_argument("--seed", type=non_negative_int, default=0, help="training seed of both runs (0)")
    parser.add_argument(
        "--budget",
        type=positive_int,
        help="most steps per run (default: each file's n_timesteps, so ppo.yml's schedule decays over its own 2 M "
        "steps; a budget is also the length a lin_ schedule decays over)",
    )
    parser.add_argument("--target", type=parse_fraction, default=0.9, help="success rate to reach (0.9)")
    parser.add_argument("--eval-freq", type=positive_int, default=100_000, help="steps between evaluations (100,000)")
    parser.add_argument("--eval-episodes", type=positive_int, default=200, help="harness starts per evaluation (200)")
    parser.add_argument("--suite-seed", type=non_negative_int, default=0, help="the harness's suite seed (0)")
    parser.add_argument(
        "--configs", nargs="+", choices=sorted(CONFIGS), default=list(CONFIGS), help="configurations to train (both)"
    )
    parser.add_argument("--out", help="write the result as JSON here (atomically); rerunning skips finished configs")
    return parser


# ------------------------------------------------------------------ evaluation
class _TrainingPolicy:
    """The model being trained, on raw observations: the training ``VecNormalize``'s statistics applied first."""

    #: Each row is computed alone (up to torch's rounding of a batched product), so episodes may run as a batch.
    predicts_batches = True

    def __init__(self, model) -> None:
        self.model = model
        self.normalizer = unwrap_vec_normalize(model.get_env())

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        if self.normalizer is not None:
            observation = self.normalizer.normalize_obs(observation)
        return self.model.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)


class HarnessSuccess:
    """The deterministic success rate of a model on the harness's seeded suite, its episodes stepped as one batch."""

    def __init__(self, episodes: int, suite_seed: int, max_rows: int = 256, goal_features: bool = False) -> None:
        import gymnasium as gym

        from mobman.eval.batched import make_vector_env
        from mobman.eval.metrics import MetricContext
        from mobman.eval.suite import generate_suite

        # the model's observation: with the goal features if it trained with them (the same starts either way)
        env_kwargs = {**ENV_KWARGS, **({"goal_features": True} if goal_features else {})}
        self.suite = generate_suite(ENV_ID, episodes, suite_seed, env_kwargs)
        env = gym.make(ENV_ID, **env_kwargs)
        try:
            self.context = MetricContext.from_env(env)
        finally:
            env.close()
        self.vector_env = make_vector_env(ENV_ID, env_kwargs, min(episodes, max_rows))

    def __call__(self, model) -> float:
        from mobman.eval.batched import run_batch
        from mobman.eval.metrics import episode_metrics

        policy = _TrainingPolicy(model)
        outcomes = [
            episode_metrics(record, self.context)["success"]
            for _, record in run_batch(self.vector_env, policy, self.suite.conditions)
        ]
        return float(np.mean(outcomes))

    def close(self) -> None:
        self.vector_env.close()


#: The clocks a run is timed with: wall time, and the CPU time of this process (both runs train on one
#: thread, so on an idle machine the two agree; other work on a shared one inflates the wall time only).
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


class StopAtSuccess(BaseCallback):
    """Evaluate every ``eval_freq`` steps at a rollout start and stop training once ``target`` is reached.

    Attributes
    ----------
    evaluations:
        ``(steps, success rate, training wall seconds, training CPU seconds)``
        of each evaluation, the seconds counted from the start of ``learn``
        without the evaluations' own.
    reached:
        The evaluation that first reached ``target``, or ``None``.
    eval_seconds:
        Time spent evaluating, by clock (:data:`CLOCKS`).
    """

    def __init__(self, evaluate: HarnessSuccess, eval_freq: int, target: float) -> None:
        super().__init__()
        self.evaluate = evaluate
        self.eval_freq = int(eval_freq)
        self.target = float(target)
        self.evaluations: list[tuple[int, float, float, float]] = []
        self.reached: tuple[int, float, float, float] | None = None
        self.eval_seconds = dict.fromkeys(CLOCKS, 0.0)
        self._next = self.eval_freq
        self._started = dict.fromkeys(CLOCKS, 0.0)

    def _on_training_start(self) -> None:
        self._started = {name: clock() for name, clock in CLOCKS.items()}

    def training_seconds(self) -> dict[str, float]:
        """Seconds since the start of ``learn`` without the evaluations, by clock."""
        return {name: clock() - self._started[name] - self.eval_seconds[name] for name, clock in CLOCKS.items()}

    def _evaluate_now(self) -> None:
        seconds = self.training_seconds()
        began = {name: clock() for name, clock in CLOCKS.items()}
        success = self.evaluate(self.model)
        for name, clock in CLOCKS.items():
            self.eval_seconds[name] += clock() - began[name]
        entry = (int(self.model.num_timesteps), success, seconds["wall"], seconds["cpu"])
        self.evaluations.append(entry)
        print(f"  {entry[0]:>10,} steps  {entry[2]:7.1f} s ({entry[3]:7.1f} s CPU)  success {success:.3f}", flush=True)
        if success >= self.target and self.reached is None:
            self.reached = entry

    def _on_rollout_start(self) -> None:
        if self.reached is None and self.model.num_timesteps >= self._next:
            self._next = (self.model.num_timesteps // self.eval_freq + 1) * self.eval_freq
            self._evaluate_now()

    def _on_step(self) -> bool:
        return self.reached is None

    def _on_training_end(self) -> None:
        last = self.evaluations[-1][0] if self.evaluations else None
        if self.reached is None and last != self.model.num_timesteps:
            self._evaluate_now()


# ------------------------------------------------------------------ one configuration
def train_config(name: str, args: argparse.Namespace, folder: Path) -> dict[str, Any]:
    """Train one configuration to the target or the budget; its figures."""
    from mobman.training.experiment import Options, RunSettings, prepare_run

    config = CONFIGS[name]
    evaluate = HarnessSuccess(args.eval_episodes, args.suite_seed)
    stopper = StopAtSuccess(evaluate, args.eval_freq, args.target)
    settings = RunSettings(
        algo="ppo",
        env_id=ENV_ID,
        run_dir=folder / name,
        timesteps=args.budget,
        seed=args.seed,
        env_kwargs=dict(ENV_KWARGS),
        hyperparams_file=str(HYPERPARAMS_FOLDER / config.hyperparams_file),
        eval_freq=0,
        save_freq=0,
        vec_env=config.vec_env,
    )
    options = Options(progress_bar=False, verbose=0, torch_threads=config.torch_threads, callbacks=[stopper])
    print(f"{name}: {config.hyperparams_file}, --vec-env {config.vec_env}, {config.torch_threads} torch thread(s)")
    began = time.perf_counter()
    try:
        experiment = prepare_run(settings, options)
        resolved = experiment.resolved
        model = experiment.train()
    finally:
        evaluate.close()
    total = time.perf_counter() - began
    steps, success, wall, cpu = stopper.reached or stopper.evaluations[-1]
    return {
        "config": asdict(config),
        "hyperparams": resolved.config,
        "reached": stopper.reached is not None,
        "steps": steps,
        "success": success,
        "wall_s": wall,
        "cpu_s": cpu,
        "steps_per_s": steps / wall if wall > 0 else None,
        "steps_per_cpu_s": steps / cpu if cpu > 0 else None,
        "steps_trained": int(model.num_timesteps),
        "eval_s": stopper.eval_seconds["wall"],
        "total_s": total,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "evaluations": [list(entry) for entry in stopper.evaluations],
    }


def settings_of(args: argparse.Namespace) -> dict[str, Any]:
    """What must agree for a stored configuration's figures to be reused."""
    return {
        "env_id": ENV_ID,
        "env_kwargs": ENV_KWARGS,
        "seed": args.seed,
        "budget": args.budget,
        "target": args.target,
        "eval_freq": args.eval_freq,
        "eval_episodes": args.eval_episodes,
        "suite_seed": args.suite_seed,
    }


def machine() -> dict[str, Any]:
    import torch

    return {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cores": available_cores(),
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def summarise(result: dict[str, Any]) -> dict[str, Any]:
    """``result`` with the ratio of the wall times, baseline over many-env.

    ``ratio`` when both reached the target; ``ratio_at_least`` when only the
    many-env run did (the baseline's wall time to its budget, over the many-env one's to the target).
    """
    runs = result["runs"]
    result["ratio"] = result["ratio_at_least"] = result["cpu_ratio"] = result["cpu_ratio_at_least"] = None
    if "baseline" in runs and "many_envs" in runs and runs["many_envs"]["reached"]:
        suffix = "" if runs["baseline"]["reached"] else "_at_least"
        result[f"ratio{suffix}"] = runs["baseline"]["wall_s"] / runs["many_envs"]["wall_s"]
        if "cpu_s" in runs["baseline"] and "cpu_s" in runs["many_envs"]:
            result[f"cpu_ratio{suffix}"] = runs["baseline"]["cpu_s"] / runs["many_envs"]["cpu_s"]
    return result


def format_result(result: dict[str, Any]) -> str:
    lines = [
        f"{'config':<10} {'reached':>7} {'steps':>11} {'success':>7} {'wall [s]':>9} {'steps/s':>8} {'CPU [s]':>8}"
    ]
    for name, run in result["runs"].items():
        rate = f"{run['steps_per_s']:8,.0f}" if run["steps_per_s"] else f"{'-':>8}"
        cpu = f"{run['cpu_s']:8.1f}" if run.get("cpu_s") is not None else f"{'-':>8}"
        lines.append(
            f"{name:<10} {'yes' if run['reached'] else 'no':>7} {run['steps']:>11,} {run['success']:>7.3f} "
            f"{run['wall_s']:>9.1f} {rate} {cpu}"
        )
    target = f"{result['settings']['target']:.0%}"
    for key, clock in (("ratio", "wall"), ("cpu_ratio", "CPU")):
        if result.get(key) is not None:
            lines.append(f"{clock} time to {target}: baseline / many_envs = {result[key]:.2f}")
        elif result.get(f"{key}_at_least") is not None:
            lines.append(
                f"baseline missed {target}: its {clock} time over many_envs' to {target} >= "
                f"{result[f'{key}_at_least']:.2f}"
            )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    settings = settings_of(args)
    result: dict[str, Any] = {"settings": settings, "runs": {}}
    if args.out and Path(args.out).exists():
        stored = read_json(args.out)
        if stored.get("settings") == settings:
            result["runs"] = {name: run for name, run in stored["runs"].items() if name in args.configs}
    result["command"] = shlex.join(["python", "benchmarks/ppo_many_envs.py", *(sys.argv[1:] if argv is None else argv)])
    with tempfile.TemporaryDirectory(prefix="ppo_many_envs_") as folder:
        for name in args.configs:
            if name in result["runs"]:
                print(f"{name}: stored in {args.out}, skipped")
                continue
            result["runs"][name] = train_config(name, args, Path(folder))
            result["machine"] = machine()
            summarise(result)
            if args.out:
                write_json(args.out, result)
    print(format_result(summarise(result)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
