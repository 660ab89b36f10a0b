"""Training throughput: steps per second of each algorithm on a mobman env beside Pendulum-v1.

Each algorithm trains with its hyper-parameters for the mobman env (from the
packaged YAML), on that env and then on ``Pendulum-v1`` with the very same
hyper-parameters, so the difference is the cost of the env.  The rate counts
the whole ``learn`` call (env steps and gradient updates); warm-up
(``learning_starts``) is capped so that updates take part in a short run.

Usage::

    python benchmarks/training_speed.py [--timesteps 3000] [--algos ppo sac td3 tqc]
                                        [--frameworks torch jax]
                                        [--env mobman/Reach3R-v0] [--env-kwargs backend=kinematic]
                                        [--hyperparams KEY=VALUE ...] [--side-by-side N]
                                        [--json PATH]

``--frameworks torch jax`` measures each algorithm with SB3 and with SBX in
the same process, one after the other, so the two rates are comparable
(rows ``sac`` and ``sac-jax``); a
JAX rate includes compiling the update (once per run), which longer runs
amortise.

``--side-by-side N`` then trains each measurement on the mobman env as a
``mobman-train`` process, as ``compare --parallel N`` starts its runs: once alone,
then N copies at once, and prints their rates and their sum against the one alone:
what ``compare --parallel N`` buys on this machine (each run takes one core: one
torch thread, XLA's one-thread settings).

``--json PATH`` also writes the rows (and the run's settings) as JSON,
atomically, for the documentation's training-speed page.

``--hyperparams`` overrides the YAML for every algorithm measured, as in
``mobman-train``, so that the cost of a setting can be measured before training with it,
e.g. TQC with 25 quantiles, two dropped: ``--algos tqc --hyperparams
"policy_kwargs=dict(net_arch=[256, 256], n_critics=2, n_quantiles=25)"
top_quantiles_to_drop_per_net=2``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

from mobman.envs.arguments import non_negative_int, parse_assignments, positive_int
from mobman.eval.machine import available_cores
from mobman.eval.storage import write_json
from mobman.training.algorithms import DEFAULT_FRAMEWORK, FRAMEWORKS, get_algorithm
from mobman.training.experiment import Options, RunSettings, start_run
from mobman.training.hyperparams import load_hyperparams
from mobman.training.runs import read_run_info

REFERENCE_ENV = "Pendulum-v1"


def measure(
    algo: str,
    env_id: str,
    entry: dict,
    timesteps: int,
    env_kwargs: dict,
    workdir: Path,
    n_envs: int | None,
    torch_threads: int,
    framework: str = DEFAULT_FRAMEWORK,
) -> tuple[int, float]:
    """Train once; returns ``(steps trained, steps per second of learn)``."""
    conf = workdir / f"{algo}-{framework}-{env_id.replace('/', '-')}.yml"
    conf.write_text(yaml.safe_dump({env_id: entry}))
    run_dir = workdir / conf.stem
    start_run(
        RunSettings(
            algo=algo,
            env_id=env_id,
            run_dir=run_dir,
            timesteps=timesteps,
            n_envs=n_envs,
            env_kwargs=env_kwargs,
            hyperparams_file=str(conf),
            eval_freq=0,
            save_freq=0,
            framework=framework,
        ),
        Options(progress_bar=False, verbose=0, torch_threads=torch_threads),
    )
    info = read_run_info(run_dir)
    return int(info["num_timesteps"]), float(info["last_session_steps_per_second"])


def train_command(
    algo: str,
    env_id: str,
    entry: dict,
    timesteps: int,
    env_kwargs: dict,
    workdir: Path,
    n_envs: int | None,
    torch_threads: int,
    framework: str,
) -> list[str]:
    """The ``mobman-train`` command of one measurement, as ``compare`` starts a run (``--out`` to add)."""
    workdir.mkdir(parents=True)
    conf = workdir / "hyperparams.yml"
    conf.write_text(yaml.safe_dump({env_id: entry}))
    command = [sys.executable, "-m", "mobman.training", "--algo", algo, "--framework", framework, "--env", env_id]
    command += ["--timesteps", str(timesteps), "--conf-file", str(conf), "--eval-freq", "0", "--save-freq", "0"]
    command += ["--torch-threads", str(torch_threads), "--no-progress-bar", "-v", "0"]
    if n_envs is not None:
        command += ["--n-envs", str(n_envs)]
    if env_kwargs:
        command += ["--env-kwargs", *(f"{key}={value!r}" for key, value in env_kwargs.items())]
    return command


def train_at_once(command: list[str], runs: list[Path]) -> list[float]:
    """Steps per second of each run of ``command`` into ``runs``, all started at once, one process each."""
    children = [subprocess.Popen([*command, "--out", str(run)], stdout=subprocess.DEVNULL) for run in runs]
    statuses = [child.wait() for child in children]
    if any(statuses):
        raise RuntimeError(f"a side-by-side run failed (exit statuses {statuses}): {' '.join(command)}")
    return [float(read_run_info(run)["last_session_steps_per_second"]) for run in runs]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/training_speed.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=["ppo", "sac", "td3", "tqc"])
    parser.add_argument(
        "--frameworks", nargs="+", choices=FRAMEWORKS, default=[DEFAULT_FRAMEWORK], help="torch (default), jax or both"
    )
    parser.add_argument("--env", default="mobman/Reach3R-v0")
    parser.add_argument("--env-kwargs", nargs="+", metavar="KEY=VALUE", help="kwargs of the mobman env")
    parser.add_argument("--timesteps", type=positive_int, default=3000)
    parser.add_argument("--learning-starts", type=positive_int, default=500, help="cap of learning_starts (500)")
    parser.add_argument("--n-envs", type=positive_int, help="override n_envs of the YAML")
    parser.add_argument(
        "--hyperparams", nargs="+", action="extend", metavar="KEY=VALUE", help="override YAML hyper-parameters"
    )
    parser.add_argument("--torch-threads", type=non_negative_int, default=1, help="torch threads, 0 = all cores (1)")
    parser.add_argument(
        "--side-by-side", type=positive_int, default=1, metavar="N", help="also train N copies at once (1: none)"
    )
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON to PATH")
    args = parser.parse_args(argv)
    try:
        env_kwargs = parse_assignments(args.env_kwargs, "--env-kwargs")
        algorithms = [get_algorithm(name, framework) for name in args.algos for framework in args.frameworks]
        overrides = parse_assignments(args.hyperparams, "--hyperparams")
        entries = {(a.name, a.framework): load_hyperparams(a, args.env, overrides) for a in algorithms}
    except ValueError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    print(f"{args.timesteps} steps per run, {available_cores()} cores, env kwargs {env_kwargs or 'default'}")
    if overrides:
        print(f"hyper-parameter overrides {overrides}")
    settings = {"env_id": args.env, "env_kwargs": env_kwargs, "timesteps": args.timesteps}
    settings.update({"learning_starts_cap": args.learning_starts, "torch_threads": args.torch_threads})
    settings.update({"cores": available_cores(), "hyperparams": overrides})
    if "jax" in args.frameworks:
        from mobman.training.algorithms import jax_settings

        settings["jax_settings"] = jax_settings()
        print(f"jax settings {settings['jax_settings']}")
    rows = []
    header = f"{'algo':<10} {'n_envs':>6} {args.env + ' [steps/s]':>32}"
    header = f"{header} {REFERENCE_ENV + ' [steps/s]':>24} {'ratio':>6}"
    if args.side_by_side > 1:
        settings["side_by_side"] = args.side_by_side
        header += f"  1 alone [steps/s]  {args.side_by_side} at once [steps/s each]  sum/alone"
    print(header)
    with tempfile.TemporaryDirectory() as workdir:
        for algorithm in algorithms:
            entry = dict(entries[algorithm.name, algorithm.framework])
            if "learning_starts" in entry:
                entry["learning_starts"] = min(int(entry["learning_starts"]), args.learning_starts)
            for key in ("replay_buffer_class", "replay_buffer_kwargs"):
                entry.pop(key, None)
            rates = []
            for env_id, kwargs in ((args.env, env_kwargs), (REFERENCE_ENV, {})):
                workdir_path = Path(workdir)
                threads = args.torch_threads
                _, rate = measure(
                    algorithm.name,
                    env_id,
                    entry,
                    args.timesteps,
                    kwargs,
                    workdir_path,
                    args.n_envs,
                    threads,
                    algorithm.framework,
                )
                rates.append(rate)
            n_envs = args.n_envs or entry.get("n_envs", 1)
            label = algorithm.name
            if algorithm.framework != DEFAULT_FRAMEWORK:
                label = f"{algorithm.name}-{algorithm.framework}"
            row = f"{label:<10} {n_envs:>6} {rates[0]:>32.0f} {rates[1]:>24.0f} {rates[0] / rates[1]:>6.2f}"
            rows.append({"algo": algorithm.name, "framework": algorithm.framework, "n_envs": n_envs})
            rows[-1].update({"env_steps_per_s": rates[0], "reference_steps_per_s": rates[1]})
            if args.side_by_side > 1:
                folder = Path(workdir) / f"{label}-side-by-side"
                command = train_command(
                    algorithm.name,
                    args.env,
                    entry,
                    args.timesteps,
                    env_kwargs,
                    folder,
                    args.n_envs,
                    args.torch_threads,
                    algorithm.framework,
                )
                (alone,) = train_at_once(command, [folder / "alone"])
                together = train_at_once(command, [folder / f"run-{i}" for i in range(args.side_by_side)])
                each = " / ".join(f"{rate:.0f}" for rate in together)
                row += f"  {alone:>16.0f}  {each:>{len(str(args.side_by_side)) + 26}}  {sum(together) / alone:>9.2f}"
                rows[-1]["one_process_steps_per_s"] = alone
                rows[-1]["side_by_side_steps_per_s"] = together
            print(row, flush=True)
    if args.json is not None:
        write_json(args.json, {"settings": settings, "reference_env": REFERENCE_ENV, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
