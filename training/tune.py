"""``mobman-train tune``: a hyper-parameter search with Ray Tune, Optuna and ASHA, every trial a run directory.

Usage::

    mobman-train tune --algo ALGO --env ID --trials N [--ray ADDRESS] [--timesteps T] [--env-kwargs K=V ...]
                      [--hyperparams K=V ...] [--n-envs N] [--report-every STEPS] [--grace-steps STEPS]
                      [--episodes E] [--eval-seed S] [--seed S] [--cpus-per-trial C] [--max-concurrent M]
                      [--out DIR]

Each trial draws hyper-parameters from the algorithm's search space
(:data:`SEARCH_SPACES`; keys fixed with ``--hyperparams`` are not searched)
with Optuna's TPE sampler (``ray.tune.search.optuna.OptunaSearch``, seeded by
``--seed``) and trains them as a normal ``mobman-train`` run directory,
``OUT/trials/<trial id>``, with a checkpoint at every report.  Every
``--report-every`` steps, at a rollout start, the policy is scored by the
evaluation harness's own episode loop and metrics
(:func:`mobman.eval.runner.run_episode`, :func:`mobman.eval.metrics.episode_metrics`)
on one fixed seeded suite (``--episodes`` starts from ``--eval-seed``, the
same for every trial), and its success rate is reported to Tune
(``tune.report``); ASHA (``ray.tune.schedulers.ASHAScheduler``, on the steps
trained) stops the trials that fall behind after ``--grace-steps``.  A trial
that fails (its node died) is started again by Tune and resumes from its run
directory's newest checkpoint.

At the end ``OUT/best.yml`` holds the best trial's hyper-parameters as an
rl-zoo3 entry (the algorithm's packaged entry with the trial's values, the
format of ``training/hyperparams/*.yml``): ``mobman-train --algo ALGO --env
ID --conf-file OUT/best.yml`` trains it.  ``OUT/study.json`` lists every
trial: its values, last score, steps and run directory.  Tune's own records
go to ``OUT/tune``.

``--ray ADDRESS`` runs the trials on a Ray cluster, where ``OUT`` must be a
folder every node mounts at the same path; without it the same search runs
on a Ray instance started on this machine (``local``).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import shlex
import sys
from pathlib import Path
from typing import Any

from mobman.envs.arguments import non_negative_int, parse_assignments, positive_int

PROG = "mobman-train tune"
#: The metric reported to Tune and maximised.
METRIC = "success_rate"
#: The steps trained, ASHA's time attribute.
TIME_ATTR = "timesteps"
BEST_FILE = "best.yml"
STUDY_FILE = "study.json"
TRIALS = "trials"

_NET_ARCH = ["dict(net_arch=[64, 64])", "dict(net_arch=[256, 256])", "dict(net_arch=[400, 300])"]
_OFF_POLICY = {
    "learning_rate": ("loguniform", 1e-5, 2e-3),
    "batch_size": ("choice", [64, 128, 256, 512]),
    "gamma": ("choice", [0.95, 0.98, 0.99, 0.995]),
    "tau": ("choice", [0.005, 0.01, 0.02, 0.05]),
    "train_freq": ("choice", [1, 4, 8, 16]),
    "gradient_steps": ("choice", [1, 4, 8, 16]),
    "policy_kwargs": ("choice", _NET_ARCH),
}
#: Search space of each algorithm, as (Tune sampler, arguments) per YAML key; the values are YAML-level values.
SEARCH_SPACES: dict[str, dict[str, tuple]] = {
    "ppo": {
        "learning_rate": ("loguniform", 1e-5, 1e-3),
        "n_steps": ("choice", [256, 512, 1024, 2048]),
        "batch_size": ("choice", [64, 128, 256]),
        "n_epochs": ("choice", [5, 10, 20]),
        "gamma": ("choice", [0.95, 0.98, 0.99, 0.995]),
        "gae_lambda": ("choice", [0.9, 0.95, 0.98]),
        "clip_range": ("choice", [0.1, 0.2, 0.3]),
        "ent_coef": ("loguniform", 1e-8, 1e-2),
    },
    "sac": _OFF_POLICY,
    "her": _OFF_POLICY,
    "tqc": _OFF_POLICY,
    "td3": _OFF_POLICY,
    "crossq": {key: _OFF_POLICY[key] for key in ("learning_rate", "batch_size", "gamma", "train_freq")},
}


def param_space(algo: str, fixed: dict[str, Any]) -> dict[str, Any]:
    """The Tune search space of ``algo`` without the keys fixed by ``--hyperparams``."""
    from ray import tune

    return {
        key: getattr(tune, sampler)(*arguments)
        for key, (sampler, *arguments) in SEARCH_SPACES[algo].items()
        if key not in fixed
    }


# ---------------------------------------------------------------- one trial
class HarnessScore:
    """Success rate of a policy on one fixed seeded suite, played by the evaluation harness's episode loop."""

    def __init__(self, env_id: str, env_kwargs: dict[str, Any], episodes: int, seed: int) -> None:
        from mobman.envs.ids import make_env
        from mobman.eval.metrics import MetricContext
        from mobman.eval.suite import generate_suite

        self.env = make_env(env_id, env_kwargs)
        self.context = MetricContext.from_env(self.env)
        self.conditions = list(generate_suite(env_id, episodes, seed, env_kwargs).conditions)

    def __call__(self, policy: Any) -> float:
        from mobman.eval.metrics import episode_metrics
        from mobman.eval.runner import run_episode

        successes = [
            episode_metrics(run_episode(self.env, policy, condition), self.context)["success"]
            for condition in self.conditions
        ]
        return float(sum(successes) / len(successes))

    def close(self) -> None:
        self.env.close()


def report(model: Any, score: HarnessScore, info: dict[str, Any], run_dir: Path) -> None:
    """Score ``model`` and report it to Tune.

    Raises
    ------
    KeyboardInterrupt
        When Tune stops the trial here (ASHA, or the study is over): ``tune.report`` then ends the trial with
        ``SystemExit``, which is turned into the interrupt that stops a run and leaves it resumable.
    """
    from ray import tune
    from stable_baselines3.common.vec_env import unwrap_vec_normalize

    from mobman.training.runs import TrainedPolicy

    policy = TrainedPolicy(model, unwrap_vec_normalize(model.get_env()), info, run_dir)
    try:
        tune.report({METRIC: score(policy), TIME_ATTR: int(model.num_timesteps)})
    except SystemExit:
        raise KeyboardInterrupt from None


def _report_callback(score: HarnessScore, info: dict[str, Any], run_dir: Path, every: int):
    """An SB3 callback that reports the policy's score every ``every`` steps, at a rollout start (after an update)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class ReportToTune(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.last = 0

        def _on_training_start(self) -> None:
            self.last = self.model.num_timesteps

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:
            if self.model.num_timesteps - self.last >= every:
                self.last = self.model.num_timesteps
                report(self.model, score, info, run_dir)

    return ReportToTune()


def _trial(config: dict[str, Any], setup: dict[str, Any]) -> None:
    """The Tune trainable: train one trial's run directory (resumed if Tune restarts the trial), reporting scores."""
    from ray import tune

    from mobman.training import runs
    from mobman.training.experiment import Options, RunSettings, open_run, prepare_run

    run_dir = Path(setup["out"]) / TRIALS / tune.get_context().get_trial_id()
    score = HarnessScore(setup["env"], setup["env_kwargs"], setup["episodes"], setup["eval_seed"])
    options = Options(progress_bar=False, verbose=0, torch_threads=1, command=setup["command"])
    try:
        if runs.is_run_dir(run_dir):
            experiment = open_run(run_dir, None, options)
        else:
            settings = RunSettings(
                algo=setup["algo"],
                env_id=setup["env"],
                run_dir=run_dir,
                timesteps=setup["timesteps"],
                seed=setup["seed"],
                n_envs=setup["n_envs"],
                env_kwargs=dict(setup["env_kwargs"]),
                hyperparams={**config, **setup["fixed"]},
                eval_freq=0,
                save_freq=setup["report_every"],
            )
            experiment = prepare_run(settings, options)
        record = experiment.plan.record()
        experiment.options.callbacks.append(_report_callback(score, record, run_dir, setup["report_every"]))
        # stopped by Tune, the run is marked interrupted at its last checkpoint (a resume continues it)
        with contextlib.suppress(KeyboardInterrupt):
            model = experiment.train()
            report(model, score, record, run_dir)  # the finished run's final policy
    finally:
        score.close()


# ---------------------------------------------------------------- the study
def best_entry(algo: str, env_id: str, values: dict[str, Any], timesteps: int, n_envs: int | None) -> dict[str, Any]:
    """The rl-zoo3 entry of the best trial: the packaged entry with its values, checked as ``--conf-file`` is."""
    from mobman.training.algorithms import get_algorithm
    from mobman.training.hyperparams import load_hyperparams

    overrides = {**values, "n_timesteps": int(timesteps), **({"n_envs": int(n_envs)} if n_envs else {})}
    return load_hyperparams(get_algorithm(algo), env_id, overrides)


def write_best(path: Path, env_id: str, entry: dict[str, Any], header: str) -> None:
    """Write ``entry`` for ``env_id`` as an rl-zoo3 hyper-parameter file, atomically."""
    import yaml

    from mobman.eval.storage import atomic_write_text
    from mobman.training.experiment import _yaml_ready

    comment = "".join(f"# {line}\n" for line in header.splitlines())
    atomic_write_text(path, comment + yaml.safe_dump({env_id: _yaml_ready(entry)}, sort_keys=False))


def build_parser() -> argparse.ArgumentParser:
    from mobman.training.algorithms import ALGORITHMS

    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", type=str.lower, required=True, choices=sorted(ALGORITHMS))
    parser.add_argument("--env", required=True, help="env id, e.g. mobman/Reach3R-v0")
    parser.add_argument("--trials", type=positive_int, required=True, help="trials to sample (Tune's num_samples)")
    parser.add_argument("--ray", metavar="ADDRESS", default="local", help="Ray cluster (local: this machine)")
    parser.add_argument("--timesteps", type=positive_int, help="steps per trial (default: n_timesteps of the YAML)")
    parser.add_argument("--env-kwargs", nargs="+", metavar="KEY=VALUE", help="for training and scoring")
    parser.add_argument("--hyperparams", nargs="+", metavar="KEY=VALUE", help="fixed values (not searched)")
    parser.add_argument("--n-envs", type=positive_int, help="override n_envs of the YAML")
    parser.add_argument("--report-every", type=positive_int, help="steps between scores (default: a tenth of a trial)")
    parser.add_argument("--grace-steps", type=positive_int, help="ASHA's grace period (default: 3 reports)")
    parser.add_argument("--reduction-factor", type=float, default=3.0, help="ASHA's reduction factor (3)")
    parser.add_argument("--episodes", type=positive_int, default=20, help="episodes of the scoring suite (20)")
    parser.add_argument("--eval-seed", type=non_negative_int, default=0, help="seed of the scoring suite (0)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="training seed and Optuna's seed (0)")
    parser.add_argument("--cpus-per-trial", type=positive_int, default=1, help="CPUs each trial asks for (1)")
    parser.add_argument(
        "--max-concurrent", type=positive_int, help="trials at once at most (default: as many as the CPUs allow)"
    )
    parser.add_argument("--retries", type=non_negative_int, default=3, help="restarts of a failed trial (3)")
    parser.add_argument("--out", default="results/tune", help="study folder (results/tune)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the study; returns the exit status (0 done, 2 bad input)."""
    args = build_parser().parse_args(argv)
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        setup, space, timesteps = _check(args, argv)
    except (ValueError, RuntimeError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    from mobman.eval.cluster import ray_connection
    from mobman.training.cluster import check_cluster

    try:
        with ray_connection(args.ray) as ray:
            # the trials' CPUs fit a node, and every node can write the study folder, before a trial starts
            check_cluster(ray, Path(setup["out"]), {args.algo: args.cpus_per_trial}, args.ray)
            results = _search(args, setup, space, timesteps)
    except (ValueError, RuntimeError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    return _write_study(args, setup, results, timesteps)


def _check(args: argparse.Namespace, argv: list[str]) -> tuple[dict[str, Any], dict[str, Any], int]:
    """Everything that can be checked before Ray starts: algorithm, env, values, storage."""
    from mobman.envs.ids import resolve_env_id
    from mobman.eval.cluster import import_ray
    from mobman.training.algorithms import get_algorithm
    from mobman.training.cluster import storage_root
    from mobman.training.hyperparams import load_hyperparams

    resolve_env_id(args.env)
    env_kwargs = parse_assignments(args.env_kwargs, "--env-kwargs")
    fixed = parse_assignments(args.hyperparams, "--hyperparams")
    entry = load_hyperparams(get_algorithm(args.algo), args.env, fixed)
    timesteps = int(args.timesteps or float(entry["n_timesteps"]))
    report_every = args.report_every or max(1, timesteps // 10)
    out = storage_root(args.out)
    import_ray(args.ray)  # a missing Ray (or Tune, or Optuna) is named before anything is written
    try:
        import optuna  # noqa: F401
        from ray import tune  # noqa: F401
    except ImportError as error:
        from mobman.eval.cluster import INSTALL_HINT

        raise RuntimeError(f"{PROG} needs Ray Tune and Optuna ({error}); install them with: {INSTALL_HINT}") from None
    space = param_space(args.algo, fixed)
    setup = {
        "algo": args.algo,
        "env": args.env,
        "env_kwargs": env_kwargs,
        "fixed": fixed,
        "timesteps": timesteps,
        "n_envs": args.n_envs,
        "seed": args.seed,
        "report_every": report_every,
        "episodes": args.episodes,
        "eval_seed": args.eval_seed,
        "out": str(out),
        "command": f"{PROG} {shlex.join(argv)}",
    }
    return setup, space, timesteps


def _search(args: argparse.Namespace, setup: dict[str, Any], space: dict[str, Any], timesteps: int) -> Any:
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    out = Path(setup["out"])
    (out / TRIALS).mkdir(parents=True, exist_ok=True)
    grace = min(timesteps, args.grace_steps or 3 * setup["report_every"])
    scheduler = ASHAScheduler(
        time_attr=TIME_ATTR, max_t=timesteps, grace_period=grace, reduction_factor=args.reduction_factor
    )
    trainable = tune.with_resources(tune.with_parameters(_trial, setup=setup), {"cpu": args.cpus_per_trial})
    tuner = tune.Tuner(
        trainable,
        param_space=space,
        tune_config=tune.TuneConfig(
            metric=METRIC,
            mode="max",
            search_alg=OptunaSearch(seed=args.seed),
            scheduler=scheduler,
            num_samples=args.trials,
            max_concurrent_trials=args.max_concurrent,
        ),
        run_config=tune.RunConfig(
            name="study",
            storage_path=str(out / "tune"),
            failure_config=tune.FailureConfig(max_failures=args.retries),
            verbose=1,
        ),
    )
    return tuner.fit()


def _write_study(args: argparse.Namespace, setup: dict[str, Any], results: Any, timesteps: int) -> int:
    from mobman.training.runs import atomic_write_json

    out = Path(setup["out"])
    trials = []
    for result in results:
        metrics = result.metrics or {}
        trial_id = metrics.get("trial_id")
        trials.append(
            {
                "trial_id": trial_id,
                "config": result.config,
                METRIC: metrics.get(METRIC),
                TIME_ATTR: metrics.get(TIME_ATTR),
                "stopped_early": metrics.get(TIME_ATTR, 0) < timesteps and result.error is None,
                "error": None if result.error is None else f"{type(result.error).__name__}: {result.error}",
                "run_dir": str(out / TRIALS / trial_id) if trial_id else None,
            }
        )
    scored = [t for t in trials if t[METRIC] is not None and math.isfinite(t[METRIC])]
    if not scored:
        atomic_write_json(out / STUDY_FILE, {"command": setup["command"], "trials": trials, "best": None})
        print(f"{PROG}: error: no trial reported a score; see {out / STUDY_FILE}", file=sys.stderr)
        return 1
    # the highest score; among equal scores the trial that trained longest, then the first
    best = max(scored, key=lambda t: (t[METRIC], t[TIME_ATTR]))
    entry = best_entry(args.algo, args.env, {**best["config"], **setup["fixed"]}, timesteps, args.n_envs)
    header = (
        f"{args.algo} on {args.env}: the best of {len(trials)} trials of {setup['command']}\n"
        f"trial {best['trial_id']}: success rate {best[METRIC]:.3f} on {args.episodes} episodes of suite seed "
        f"{args.eval_seed} after {best[TIME_ATTR]} steps"
    )
    write_best(out / BEST_FILE, args.env, entry, header)
    atomic_write_json(out / STUDY_FILE, {"command": setup["command"], "trials": trials, "best": best})
    for trial in trials:
        score = "-" if trial[METRIC] is None else f"{trial[METRIC]:.3f}"
        note = " (stopped by ASHA)" if trial["stopped_early"] else (" (failed)" if trial["error"] else "")
        print(f"trial {trial['trial_id']}: success {score} after {trial[TIME_ATTR]} steps{note}")
    print(f"best: trial {best['trial_id']} ({best[METRIC]:.3f}); hyper-parameters in {out / BEST_FILE}")
    print(f"train it: mobman-train --algo {args.algo} --env {args.env} --conf-file {out / BEST_FILE}")
    return 0
