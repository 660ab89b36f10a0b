"""``mobman-eval``: score policies on a seeded suite, write reports, reproduce the paper's example.

Usage::

    mobman-eval --policy hybrid --policy pinv [--policy RUN_DIR ...] [--stochastic RUN_DIR ...] [--env ID]
                [--env-kwargs backend=kinematic dt=0.05 ...] [--episodes N] [--seed S]
                [--workers W] [--batch-size B] [--batch-models] [--ray ADDRESS] [--out DIR] [--reference NAME]
                [--no-report] [--no-animation]
    mobman-eval report DIR [--reference NAME] [--no-animation]
    mobman-eval repair DIR
    mobman-eval reproduce [--out DIR]

``python -m mobman.eval`` is the same program.  Bad input ends with a
message on stderr and exit status 2; so does a second command writing a
results folder that another process is writing.  An interrupted run exits
with 130 and resumes when the same command is run again; ``repair`` sets a
damaged ``episodes.jsonl`` aside line by line so that the same command then
re-runs the episodes it held.  ``--ray ADDRESS`` runs the episodes as tasks
on a Ray cluster (:mod:`mobman.eval.cluster`, ``pip install "mobman[cluster]"``)
into the same results folder; without it nothing imports Ray.
"""

from __future__ import annotations

import argparse
import gc
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from mobman.envs.arguments import non_negative_int, parse_assignments, positive_int
from mobman.eval.policies import CONTROLLER_NAMES

PROG = "mobman-eval"
DEFAULT_ENV = "mobman/Reach3R-v0"
SUBCOMMANDS = ("run", "report", "repair", "reproduce")


def _run_parser() -> argparse.ArgumentParser:
    from mobman.eval.runner import DEFAULT_BATCH_SIZE

    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Score policies on the same seeded initial conditions with the same metrics.",
        epilog="Subcommands: 'mobman-eval report DIR', 'mobman-eval repair DIR' and 'mobman-eval reproduce' "
        "(see --help of each).",
    )
    parser.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="NAME|RUN_DIR|MODEL.zip",
        help=f"policy to score (repeatable): one of {', '.join(CONTROLLER_NAMES)}, a mobman-train or rl-zoo3 run "
        "directory, or an SB3 .zip (saved policies are code: only score ones you trust)",
    )
    parser.add_argument(
        "--stochastic",
        action="append",
        default=[],
        metavar="RUN_DIR",
        help="a saved run scored with actions sampled from its policy, seeded per episode (repeatable; "
        "label sb3:NAME:sampled)",
    )
    parser.add_argument("--env", default=DEFAULT_ENV, metavar="ID", help=f"registered env id (default {DEFAULT_ENV})")
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        action="extend",
        default=[],
        metavar="KEY=VALUE",
        help="keyword arguments of gym.make, e.g. backend=kinematic (values: Python literals, else YAML, else text)",
    )
    parser.add_argument("--episodes", type=positive_int, default=100, metavar="N", help="episodes (default 100)")
    parser.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="suite seed (default 0)")
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="W",
        help="processes (default: one per core, and for batched episodes one per 500 of them, at most one per "
        "core); with --ray, the tasks a policy's episodes are split over (default: the cluster's CPUs)",
    )
    parser.add_argument(
        "--batch-size",
        type=positive_int,
        default=None,
        metavar="B",
        help=f"episodes of one policy a process steps as one batch on the env's vector env (default "
        f"{DEFAULT_BATCH_SIZE}; 1: one episode at a time); ids without a vector env and policies that take no "
        "batches run one at a time",
    )
    parser.add_argument(
        "--batch-models",
        action="store_true",
        help="step saved models as batches too, their modes and their sampled actions (for thousands of starts: "
        "each action within about one float32 ulp of one episode at a time)",
    )
    parser.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the episodes as tasks on the Ray cluster at ADDRESS (as ray.init(address=...) takes it, e.g. "
        "HOST:6379 or auto; 'local' starts Ray on this machine); the records come back to this process, which "
        'writes the results folder (needs pip install "mobman[cluster]" on every node)',
    )
    parser.add_argument("--out", default=None, metavar="DIR", help="results folder (default results/<env>-seed<S>)")
    parser.add_argument("--reference", default=None, metavar="NAME", help="reference policy of paired differences")
    parser.add_argument("--no-report", action="store_true", help="skip report.md / report.html")
    parser.add_argument("--no-animation", action="store_true", help="skip the animations in the report")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _report_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"{PROG} report",
        description="Write report.md and report.html of DIR from its stored results alone: no policy or env "
        "is built from DIR and nothing it names is imported or run. So this makes no animations; it reuses the "
        "GIFs an earlier 'mobman-eval run' wrote into DIR/figures (run that to make them).",
    )
    parser.add_argument("dir", metavar="DIR", help="results folder of an earlier run")
    parser.add_argument("--reference", default=None, metavar="NAME", help="reference policy of paired differences")
    parser.add_argument(
        "--no-animation", action="store_true", help="leave out the GIFs an earlier run wrote into DIR/figures"
    )
    return parser


def _repair_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"{PROG} repair",
        description="Move the damaged lines of DIR/episodes.jsonl to DIR/episodes.damaged.jsonl (kept, never "
        "deleted) and rewrite episodes.jsonl without them; running the same evaluation command again then "
        "re-runs exactly those episodes.",
    )
    parser.add_argument("dir", metavar="DIR", help="results folder of an earlier run")
    return parser


def _reproduce_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=f"{PROG} reproduce", description="Run the paper's Section V example and write Fig. 7 / Fig. 8 analogues."
    )
    parser.add_argument("--out", default="results/paper-example", metavar="DIR", help="output folder")
    return parser


def _fail(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


def _run(argv: list[str]) -> int:
    from mobman.eval.policies import batch_models, parse_policy
    from mobman.eval.results import ResultsFolder
    from mobman.eval.runner import check_policies

    parser = _run_parser()
    args = parser.parse_args(argv)
    if not args.policy and not args.stochastic:
        parser.error("give at least one --policy (or --stochastic RUN_DIR)")
    if args.ray is not None:
        from mobman.eval.cluster import import_ray

        import_ray(args.ray)  # a missing Ray fails before anything is built or written
    env_kwargs = parse_assignments(args.env_kwargs, "--env-kwargs")
    specs = [parse_policy(text) for text in args.policy]
    specs += [parse_policy(text, sample_actions=True) for text in args.stochastic]
    if args.batch_models:
        specs = batch_models(specs)
    labels = [spec.label for spec in specs]
    if len(set(labels)) != len(labels):
        raise ValueError(f"--policy names the same policy twice: {labels}")
    if args.reference is not None and args.reference not in labels:
        raise ValueError(f"--reference {args.reference!r} is not one of the --policy values {labels}")
    out = args.out or os.path.join("results", f"{args.env.replace('/', '-').replace(':', '-')}-seed{args.seed}")
    # every policy is built once before the folder is touched, so bad input leaves no trace in it
    check_policies(args.env, specs, env_kwargs, args.batch_size)
    if Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out {out} exists and is not a directory")
    # one writer per results folder, from its first file to its report
    with ResultsFolder(out).lock():
        return _evaluate_and_report(args, argv, specs, env_kwargs, out)


def _evaluate_and_report(args: argparse.Namespace, argv: list[str], specs: list, env_kwargs: dict, out: str) -> int:
    """Run the evaluation of ``_run`` into ``out`` (whose lock the caller holds), print it and write the report."""
    from mobman.eval.runner import evaluate

    def run(workers: int | None, executor=None) -> dict:
        return evaluate(
            args.env,
            specs,
            args.episodes,
            out,
            seed=args.seed,
            env_kwargs=env_kwargs,
            workers=workers,
            batch_size=args.batch_size,
            reference=args.reference,
            progress=not args.no_progress,
            command=[PROG, *argv],
            policies_checked=True,
            executor=executor,
        )

    if args.ray is None:
        summary = run(args.workers)
    else:
        from mobman.eval.cluster import RayExecutor, cluster_cpus, ray_connection

        with ray_connection(args.ray) as ray:
            executor = RayExecutor()
            summary = run(args.workers or cluster_cpus(ray), executor)
        shares = ", ".join(f"{node} {count}" for node, count in sorted(executor.nodes.items()))
        print(f"ray: {sum(executor.nodes.values())} episodes ran on {len(executor.nodes)} nodes ({shares})")
    for label, entry in summary["policies"].items():
        rate = entry["success_rate"]
        print(
            f"{label:>16}: success {rate['value']:.3f} [{rate['ci_low']:.3f}, {rate['ci_high']:.3f}] "
            f"over {entry['episodes']} episodes"
        )
    print(f"results in {out}")
    if not args.no_report:
        from mobman.eval.report import Replay, write_report

        # the animations replay only what this command line named, never what the folder's run.json names
        replay = Replay(args.env, env_kwargs, specs)
        paths = write_report(out, reference=args.reference, animation=not args.no_animation, replay=replay)
        print(f"report: {paths['markdown']} and {paths['html']}")
    return 0


def _report(argv: list[str]) -> int:
    from mobman.eval.report import write_report

    args = _report_parser().parse_args(argv)
    if not Path(args.dir).is_dir():
        raise ValueError(f"{args.dir} is not a results folder (no such directory)")
    paths = write_report(args.dir, reference=args.reference, animation=not args.no_animation)
    print(f"report: {paths['markdown']} and {paths['html']}")
    return 0


def _repair(argv: list[str]) -> int:
    from mobman.eval.results import ResultsFolder

    args = _repair_parser().parse_args(argv)
    if not Path(args.dir).is_dir():
        raise ValueError(f"{args.dir} is not a results folder (no such directory)")
    result = ResultsFolder(args.dir).repair()
    moved = len(result["damaged"]) + int(result["partial_last_line"])
    if not moved:
        print(f"{args.dir}: no damaged lines; {result['kept']} episode lines kept")
        return 0
    where = ", ".join(str(number) for number in result["damaged"])
    parts = [f"damaged lines {where}"] if where else []
    parts += ["a partial last line"] if result["partial_last_line"] else []
    print(
        f"{args.dir}: moved {' and '.join(parts)} to {result['moved_to']}; {result['kept']} episode lines kept. "
        "Run the same evaluation command again to re-run the missing episodes."
    )
    return 0


def _reproduce(argv: list[str]) -> int:
    from mobman.eval.reproduce import reproduce

    args = _reproduce_parser().parse_args(argv)
    result = reproduce(args.out)
    for row in result["comparison"]:
        print(f"{row['quantity']:<48} paper: {row['paper']:<22} measured: {row['measured']}")
    print(f"figures and tables in {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mobman-eval`` and ``python -m mobman.eval``; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in SUBCOMMANDS else "run"
    rest = argv[1:] if argv and argv[0] in SUBCOMMANDS else argv
    handlers = {"run": _run, "report": _report, "repair": _repair, "reproduce": _reproduce}
    try:
        return handlers[command](rest)
    except KeyboardInterrupt:
        message = "interrupted; finished episodes are saved, run the same command again to resume"
        print(f"{PROG}: {message}", file=sys.stderr)
        return 130
    except (ValueError, RuntimeError, OSError) as error:
        return _fail(str(error))


def console_main() -> int:
    """``mobman-eval`` as a command (the console script, ``python -m mobman.eval``): :func:`main`, then exit.

    Its work done and its files closed, the process has nothing left for the
    interpreter's last garbage collections but the compiled kernels' numba
    objects, which they would traverse for about 0.15 s; frozen
    (:func:`gc.freeze`), those objects end with the process.
    """
    status = main()
    gc.freeze()
    return status


if __name__ == "__main__":
    sys.exit(console_main())
