"""Deterministic success with and without the reach task's success bonus, same seeds, same evaluation.

Usage::

    python benchmarks/deterministic_success.py --algo ppo --bonus 0 10 --seeds 0 1 2 \\
        --milestones 1200000 2000000 --work-dir RUNS --out RESULT.json
    python benchmarks/deterministic_success.py --algo sac --bonus 10 --seeds 0 --milestones 150000 300000 \\
        --work-dir RUNS --out RESULT.json

Each case (algorithm, ``success_bonus``, seed) trains ``mobman/Reach3R-v0``
on the kinematic backend through the project's experiment manager
(:func:`mobman.training.experiment.prepare_run`, the code path of
``mobman-train``) with the env keyword ``success_bonus`` (0 is the reward
without a bonus, bit for bit):

* ``ppo``: ``training/hyperparams/ppo_many_envs.yml`` on the native vector env, one torch thread;
* ``sac``: ``training/hyperparams/jax/sac.yml`` with ``--framework jax`` (SBX).

At the first rollout start past each ``--milestones`` step count (and at the
end of training) the deterministic policy plays the harness's seeded suite
of ``--eval-episodes`` starts (suite seed ``--suite-seed``), the evaluation
of ``benchmarks/ppo_many_envs.py`` (:class:`HarnessSuccess`: the episodes of
:func:`mobman.eval.batched.run_batch` scored by
:func:`mobman.eval.metrics.episode_metrics`, with the training
``VecNormalize``'s observation statistics).  The suite's envs have the
default reward: success does not depend on it.  They have the goal features
when the case trains with them (``--env-kwargs goal_features=True``): the
model reads them.

Resumable: every case keeps its run directory under ``--work-dir``
(checkpoints every ``--save-freq`` steps, replay buffer included); the JSON
``--out`` is written atomically after each evaluation, and a rerun with the
same command skips finished cases and resumes an interrupted one from its
newest checkpoint (evaluations past that checkpoint are measured again).
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ppo_many_envs import ENV_ID, ENV_KWARGS, HYPERPARAMS_FOLDER, HarnessSuccess  # noqa: E402

from mobman.envs.arguments import finite_float, non_negative_int, parse_assignments, positive_int  # noqa: E402
from mobman.eval.storage import read_json, write_json  # noqa: E402

#: Per algorithm: framework, hyper-parameter file, vectorisation.
ALGOS = {
    "ppo": ("torch", "ppo_many_envs.yml", "native"),
    "sac": ("jax", "jax/sac.yml", None),
    "tqc": ("jax", "jax/tqc.yml", None),
    "td3": ("jax", "jax/td3.yml", None),
    "crossq": ("jax", "jax/crossq.yml", None),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python benchmarks/deterministic_success.py",
        description="Deterministic success on the harness's suite, with and without the success bonus.",
    )
    parser.add_argument("--algo", choices=sorted(ALGOS), required=True)
    parser.add_argument(
        "--bonus", type=finite_float, nargs="+", default=[0.0, 10.0], help="success_bonus values (0 10)"
    )
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        metavar="KEY=VALUE",
        help="more training env keywords for every case, e.g. terminate_on_success=False (the suite keeps the default)",
    )
    parser.add_argument(
        "--conf-file",
        help="hyper-parameter YAML instead of the packaged one (recorded in the case's settings)",
    )
    parser.add_argument("--seeds", type=non_negative_int, nargs="+", default=[0], help="training seeds (0)")
    parser.add_argument("--milestones", type=positive_int, nargs="+", required=True, help="steps to evaluate at")
    parser.add_argument("--timesteps", type=positive_int, help="training steps (default: the largest milestone)")
    parser.add_argument("--eval-episodes", type=positive_int, default=200, help="harness starts per evaluation (200)")
    parser.add_argument("--suite-seed", type=non_negative_int, default=0, help="the harness's suite seed (0)")
    parser.add_argument("--save-freq", type=non_negative_int, default=25_000, help="steps between checkpoints")
    parser.add_argument("--work-dir", required=True, help="folder of the cases' run directories")
    parser.add_argument("--out", required=True, help="result JSON, written atomically; a rerun continues it")
    return parser


class Milestones(BaseCallback):
    """Evaluate at the first rollout start past each milestone and at the end; ``record`` after each."""

    def __init__(self, evaluate: HarnessSuccess, milestones: Sequence[int], evaluations: list, record) -> None:
        super().__init__()
        self.evaluate, self.milestones = evaluate, sorted(milestones)
        self.evaluations, self.record = evaluations, record
        self.eval_s = 0.0

    def _on_training_start(self) -> None:
        # a resumed run measures again what came after its checkpoint
        self.evaluations[:] = [entry for entry in self.evaluations if entry["steps"] <= self.model.num_timesteps]

    def _due(self) -> bool:
        done = max((entry["milestone"] for entry in self.evaluations), default=0)
        return any(done < m <= self.model.num_timesteps for m in self.milestones)

    def _evaluate_now(self) -> None:
        steps = int(self.model.num_timesteps)
        milestone = max([m for m in self.milestones if m <= steps], default=steps)
        began = time.perf_counter()
        success = self.evaluate(self.model)
        self.eval_s += time.perf_counter() - began
        self.evaluations.append({"milestone": milestone, "steps": steps, "success": success})
        print(f"  {steps:>10,} steps  success {success:.3f}", flush=True)
        self.record()

    def _on_rollout_start(self) -> None:
        if self._due():
            self._evaluate_now()

    def _on_step(self) -> bool:
        return True

    def _on_training_end(self) -> None:
        if not self.evaluations or self.evaluations[-1]["steps"] != self.model.num_timesteps:
            self._evaluate_now()


def case_label(bonus: float, extra: dict[str, Any]) -> str:
    """``bonus=B`` and the extra env keywords, as the case's name and run directory read them."""
    return ",".join([f"bonus={bonus:g}", *(f"{key}={value}" for key, value in sorted(extra.items()))])


def run_case(algo: str, bonus: float, seed: int, args: argparse.Namespace, case: dict, record) -> None:
    """Train (or resume) one case, filling ``case`` with its evaluations."""
    from mobman.training import runs
    from mobman.training.experiment import Options, RunSettings, open_run, prepare_run

    framework, hyperparams_file, vec_env = ALGOS[algo]
    extra = parse_assignments(args.env_kwargs, "--env-kwargs")
    run_dir = Path(args.work_dir) / f"{algo}_{case_label(bonus, extra).replace('=', '').replace(',', '_')}_seed{seed}"
    evaluate = HarnessSuccess(args.eval_episodes, args.suite_seed, goal_features=bool(extra.get("goal_features")))
    callback = Milestones(evaluate, args.milestones, case.setdefault("evaluations", []), record)
    options = Options(progress_bar=False, verbose=0, torch_threads=1, callbacks=[callback])
    timesteps = args.timesteps or max(args.milestones)
    began = time.perf_counter()
    try:
        if runs.is_run_dir(run_dir):
            print(f"{algo} {case_label(bonus, extra)} seed {seed}: resuming {run_dir}", flush=True)
            experiment = open_run(run_dir, None, options)
            model = experiment.train(resume=True)
        else:
            settings = RunSettings(
                algo=algo,
                env_id=ENV_ID,
                run_dir=run_dir,
                timesteps=timesteps,
                seed=seed,
                env_kwargs={**ENV_KWARGS, **extra, "success_bonus": bonus},
                hyperparams_file=str(Path(args.conf_file) if args.conf_file else HYPERPARAMS_FOLDER / hyperparams_file),
                eval_freq=0,
                save_freq=args.save_freq,
                vec_env=vec_env,
                framework=framework,
            )
            print(
                f"{algo} {case_label(bonus, extra)} seed {seed}: {settings.hyperparams_file} ({framework})", flush=True
            )
            experiment = prepare_run(settings, options)
            model = experiment.train()
    finally:
        evaluate.close()
    case.update(
        complete=True,
        steps_trained=int(model.num_timesteps),
        run_dir=run_dir.name,
        session_wall_s=time.perf_counter() - began - callback.eval_s,
        load_average=list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    )
    record()


def format_result(result: dict[str, Any]) -> str:
    milestones = sorted({e["milestone"] for case in result["cases"].values() for e in case.get("evaluations", [])})
    width = max([24, *(len(name) + 2 for name in result["cases"])])
    header = f"{'case':<{width}}" + "".join(f"{m:>12,}" for m in milestones)
    lines = [header]
    for name, case in sorted(result["cases"].items()):
        by_milestone = {e["milestone"]: e["success"] for e in case.get("evaluations", [])}
        cells = "".join(f"{by_milestone[m]:>12.3f}" if m in by_milestone else f"{'-':>12}" for m in milestones)
        lines.append(f"{name:<{width}}{cells}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    settings = {
        "env_id": ENV_ID,
        "env_kwargs": ENV_KWARGS,
        "milestones": sorted(args.milestones),
        "timesteps": args.timesteps,
        "eval_episodes": args.eval_episodes,
        "suite_seed": args.suite_seed,
        "conf_file": args.conf_file,
    }
    out = Path(args.out)
    result: dict[str, Any] = {"cases": {}}
    if out.exists():
        result = read_json(out)
    result.setdefault("cases", {})
    result.setdefault("commands", [])
    command = shlex.join(["python", "benchmarks/deterministic_success.py", *(sys.argv[1:] if argv is None else argv)])
    if command not in result["commands"]:
        result["commands"].append(command)

    def record() -> None:
        write_json(out, result)

    for bonus in args.bonus:
        for seed in args.seeds:
            label = case_label(bonus, parse_assignments(args.env_kwargs, "--env-kwargs"))
            name = f"{args.algo}/{label}/seed={seed}"
            case = result["cases"].setdefault(name, {"settings": {**settings, "algo": args.algo}})
            if case["settings"] != {**settings, "algo": args.algo}:
                raise SystemExit(f"{out} holds {name} with other settings: use another --out")
            if case.get("complete"):
                print(f"{name}: stored in {out}, skipped")
                continue
            run_case(args.algo, bonus, seed, args, case, record)
    print(format_result(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
