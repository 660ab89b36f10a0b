"""``mobman-train``: train an SB3 (or SBX) agent on a mobman env (a thin layer over the experiment manager).

Examples::

    mobman-train --algo ppo --env mobman/Reach3R-v0 --env-kwargs backend=kinematic
    mobman-train --algo sac --env mobman/Reach3R-v0 --timesteps 300000 --seed 1 --out runs/sac_1
    mobman-train --algo her --env mobman/Reach3RGoal-v0 --hyperparams learning_starts=1000
    mobman-train --algo ppo --env mobman/Reach3R-v0 --lagrangian-budget 0.05
    mobman-train --algo tqc --env mobman/Reach3R-v0 --framework jax   # SBX (pip install "mobman[jax]")
    mobman-train --resume runs/sac_1                      # after an interruption
    mobman-train --resume runs/sac_1 --timesteps 600000   # train a finished run further
    python -m mobman.training.hyperparams --algo ppo      # where the packaged YAML file is installed
    mobman-train tune --algo sac --env mobman/Reach3R-v0 --trials 50   # Ray Tune search (see tune --help)

Checkpoints are taken at rollout starts (after a training update), so a
resume continues exactly.  Ctrl-C (SIGINT) lets the rollout in progress and
its update finish, writes a checkpoint at the next rollout start and exits
with status 130; a second Ctrl-C exits at once, and --resume then continues
from the previous checkpoint.  --resume uses the newest complete checkpoint
(each one's manifest.json lists its files' sizes and SHA-256) and names any
newer one it skips.  One process at a time trains a run (a lock on the run
directory refuses a second).  A run that fails is marked failed in run.json;
the same command (or --resume) takes it up again.

A run directory is code: model.zip, vecnormalize.pkl, replay_buffer.pkl and
rng.pkl are pickles (like SB3's zip files and torch's checkpoints), and
loading them runs what they contain.  The format, manifest, env id and
spaces are checked before anything is unpickled, which catches corruption
and mix-ups, not malice: only resume or load runs you trust.

--framework jax trains the same algorithms (and crossq) with SBX, JAX on the
CPU, through the same run directories, checkpoints and evaluation; torch is
the default, and JAX is imported only for a jax run.  A run keeps its
framework: --resume takes it from run.json.

Exit status: 0 done, 1 training failed, 2 bad input or run in use, 130 interrupted.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import traceback
from pathlib import Path

from mobman.envs.arguments import finite_float, non_negative_int, parse_assignments, positive_int
from mobman.training.algorithms import ALGORITHM_NAMES, DEFAULT_FRAMEWORK, FRAMEWORKS, JAX_INSTALL
from mobman.training.environment import VEC_ENVS

#: Options that define a run and therefore cannot change on --resume.
RUN_DEFINING = (
    "seed",
    "n_envs",
    "env_kwargs",
    "hyperparams",
    "conf_file",
    "eval_freq",
    "eval_episodes",
    "save_freq",
    "lagrangian_budget",
    "lagrangian_lr",
    "lagrangian_init",
    "lagrangian_max",
    "lagrangian_interval",
    "vec_env",
    "out",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mobman-train",
        description="Train a Stable-Baselines3 agent on a mobman env; every run gets a reproducible run directory.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Examples::", 1)[1],
    )
    parser.add_argument("--algo", type=str.lower, choices=ALGORITHM_NAMES, help="algorithm (her = SAC + HER)")
    parser.add_argument(
        "--framework",
        choices=FRAMEWORKS,
        help=f"torch (default: SB3, sb3-contrib) or jax (SBX; install with: {JAX_INSTALL})",
    )
    parser.add_argument("--env", help="env id, e.g. mobman/Reach3R-v0")
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        action="extend",
        metavar="KEY=VALUE",
        help="env keyword arguments, as mobman-eval reads them (Python literals, else YAML, else text)",
    )
    parser.add_argument("--timesteps", type=positive_int, help="training steps (default: n_timesteps of the YAML)")
    parser.add_argument("--seed", type=non_negative_int, help="random seed (default 0)")
    parser.add_argument("--n-envs", type=positive_int, help="parallel training envs (default: n_envs of the YAML)")
    parser.add_argument("--out", help="run directory (default runs/<algo>/<env>_seed<seed>)")
    parser.add_argument(
        "--hyperparams", nargs="+", action="extend", metavar="KEY=VALUE", help="override YAML hyper-parameters"
    )
    parser.add_argument("--conf-file", help="hyper-parameter YAML file instead of the packaged one")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue this run from its newest checkpoint")
    parser.add_argument("--eval-freq", type=non_negative_int, help="steps between evaluations, 0 = none (25000)")
    parser.add_argument("--eval-episodes", type=positive_int, help="episodes per evaluation (10)")
    parser.add_argument("--save-freq", type=non_negative_int, help="steps between checkpoints, 0 = end only (10000)")
    lagrangian = parser.add_argument_group("Lagrangian cost penalty (PPO-Lagrangian style, on info['cost'])")
    lagrangian.add_argument(
        "--lagrangian-budget",
        type=_budget,
        metavar="BUDGET",
        help="target mean per-step info['cost'] in [0, 1], or KEY=BUDGET,... with one multiplier per info key "
        "(cost_singularity=0.01,cost_joint_limit=0)",
    )
    lagrangian.add_argument("--lagrangian-lr", type=finite_float, help="multiplier step size (0.05)")
    lagrangian.add_argument("--lagrangian-init", type=finite_float, help="initial multiplier (0)")
    lagrangian.add_argument("--lagrangian-max", type=finite_float, help="largest multiplier (100)")
    lagrangian.add_argument("--lagrangian-interval", type=positive_int, help="steps between multiplier updates (2048)")
    parser.add_argument(
        "--vec-env",
        choices=VEC_ENVS,
        help="vectorisation: dummy (one process, faster for these envs on few cores), subproc, or native (one "
        "Gymnasium vector env; the default for an id registered with a vector_entry_point, else dummy is)",
    )
    parser.add_argument(
        "--torch-threads",
        type=non_negative_int,
        default=1,
        help="torch threads, 0 = all cores (1: small networks train faster on one thread)",
    )
    parser.add_argument("--log-interval", type=positive_int, help="SB3 console/TensorBoard log interval")
    parser.add_argument("--no-progress-bar", action="store_true", help="do not draw a progress bar")
    parser.add_argument("-v", "--verbose", type=non_negative_int, default=1, help="SB3 verbosity (1)")
    return parser


def _budget(text: str) -> float | dict[str, float]:
    from mobman.training.lagrangian import parse_budget

    try:
        return parse_budget(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _settings(args: argparse.Namespace, parser: argparse.ArgumentParser):
    from mobman.training.experiment import LagrangianSettings, RunSettings

    if args.algo is None or args.env is None:
        parser.error("--algo and --env are required (or --resume RUN_DIR)")
    options = (
        ("lagrangian_lr", "multiplier_lr"),
        ("lagrangian_init", "initial_multiplier"),
        ("lagrangian_max", "max_multiplier"),
        ("lagrangian_interval", "update_interval"),
    )
    given = {name: getattr(args, option) for option, name in options if getattr(args, option) is not None}
    lagrangian = None
    if args.lagrangian_budget is not None:
        lagrangian = LagrangianSettings(budget=args.lagrangian_budget, **given)
    else:
        without_budget = [option for option, _ in options if getattr(args, option)]
        if without_budget:
            parser.error(f"--{without_budget[0].replace('_', '-')} needs --lagrangian-budget")
    seed = 0 if args.seed is None else args.seed
    framework = args.framework or DEFAULT_FRAMEWORK
    folder = args.algo if framework == DEFAULT_FRAMEWORK else f"{args.algo}_{framework}"
    out = args.out or str(Path("runs") / folder / f"{args.env.replace('/', '-')}_seed{seed}")
    settings = RunSettings(
        algo=args.algo,
        env_id=args.env,
        run_dir=Path(out),
        timesteps=args.timesteps,
        seed=seed,
        n_envs=args.n_envs,
        env_kwargs=parse_assignments(args.env_kwargs, "--env-kwargs"),
        hyperparams=parse_assignments(args.hyperparams, "--hyperparams"),
        hyperparams_file=args.conf_file,
        lagrangian=lagrangian,
        framework=framework,
    )
    for option in ("eval_freq", "eval_episodes", "save_freq", "vec_env"):
        if getattr(args, option) is not None:
            setattr(settings, option, getattr(args, option))
    return settings


def main(argv: list[str] | None = None, prog: str = "mobman-train") -> int:
    """Run the CLI; returns the exit status (0 done, 1 training failed, 2 bad input or run in use, 130 interrupted)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["tune"]:  # the hyper-parameter search (Ray Tune), mobman.training.tune
        from mobman.training.tune import main as tune

        return tune(argv[1:])
    parser = build_parser()
    parser.prog = prog
    args = parser.parse_args(argv)
    from mobman.training.experiment import Options, open_run, prepare_run
    from mobman.training.runs import RunLayout, read_run_info

    options = Options(
        progress_bar=not args.no_progress_bar,
        verbose=args.verbose,
        torch_threads=args.torch_threads,
        log_interval=args.log_interval,
        command=f"{prog} {shlex.join(argv)}",
        args={key: vars(args)[key] for key in sorted(vars(args))},
    )
    from mobman.eval.storage import FolderLockedError

    run_dir = args.resume
    experiment = None
    try:
        if args.resume is not None:
            given = [o for o in RUN_DEFINING if getattr(args, o) is not None]
            if given:
                parser.error(f"--{given[0].replace('_', '-')} cannot be changed on --resume (only --timesteps can)")
            info = read_run_info(args.resume)
            info.setdefault("framework", DEFAULT_FRAMEWORK)  # runs from before frameworks existed
            for option, key in (("algo", "algo"), ("env", "env_id"), ("framework", "framework")):
                if getattr(args, option) is not None and getattr(args, option) != info[key]:
                    raise ValueError(
                        f"run {args.resume!r} is {key}={info[key]!r}, not {getattr(args, option)!r}; a run is "
                        f"resumed with what it was trained with (leave --{option} out)"
                    )
            experiment = open_run(args.resume, args.timesteps, options)
        else:
            settings = _settings(args, parser)
            run_dir = str(settings.run_dir)
            experiment = prepare_run(settings, options)
        for note in experiment.notes:
            print(f"{prog}: {note}", file=sys.stderr)
        experiment.train()
    except (ValueError, FolderLockedError) as error:
        print(f"{prog}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        stopped_at = experiment.stopped_at if experiment is not None else None
        if stopped_at is not None:
            saved = f"a checkpoint was saved ({stopped_at.name})"
        else:
            saved = "stopped at once: resuming continues from the last checkpoint, if any"
        print(f"{prog}: interrupted; {saved}; continue with --resume {run_dir}", file=sys.stderr)
        return 130
    except Exception as error:  # noqa: BLE001 - reported, and the run is marked failed
        if args.verbose >= 2:
            traceback.print_exc()
        print(
            f"{prog}: error: training failed: {type(error).__name__}: {error}\n"
            f"{prog}: the run is marked failed in {run_dir}/{RunLayout.RUN_FILE}; fix the cause and rerun the same "
            f"command (or --resume {run_dir}); -v 2 prints the traceback",
            file=sys.stderr,
        )
        return 1
    print(f"run directory: {experiment.run_dir} ({experiment.num_timesteps} steps)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
