"""Measure the native vector env against the single env and Gymnasium's vector envs, and its first-use cost.

Usage::

    python benchmarks/vector_env.py [--steps K] [--repeats R] [--sizes 1 64 1024 4096] [--ids ...]
                                    [--pymunk-steps K] [--no-pymunk] [--no-cold-compile] [--json OUT]

* Kinematic backend: env-steps/s (robots x control steps per second) of the
  single env through ``gym.make`` (the peer every ratio is taken against),
  of the native vector env (``gym.make_vec(..., vectorization_mode=
  "vector_entry_point")``) at each N of ``--sizes``, of Gymnasium's
  ``CartPoleVectorEnv`` at the same N, and of ``SyncVectorEnv``
  (``vectorization_mode="sync"``) of the same id at N = 64.  Random actions
  are drawn before the clock starts.  Every measurement times whole windows
  of ``--steps`` control steps per robot; the default, 601, is one 600-step
  episode of the reach ids plus the step that autoresets it, so each robot's
  reset is inside every window and its cost is counted, as the single env's
  ``reset`` is.  Windows repeat until ``--min-seconds`` have passed.  The
  reset share is the part of the time spent in ``reset`` calls (single env)
  or in the vector steps that autoreset a row (which also step the other
  rows, so it is an upper bound there).
* Pymunk backend: the native vector env against ``SyncVectorEnv`` of the
  same id at N = 16 and 64, windows of ``--pymunk-steps`` steps per robot
  (shorter than an episode: both envs then do the same work, autoreset
  aside, and the round stays short).
* First use, in fresh subprocesses: the import time of ``mobman.envs`` and
  of ``mobman.envs.batched`` on top of it (numba and the kernels' digest),
  and :func:`mobman.envs.batched.compile_time` with an empty numba cache
  (compiling; once) and with the cache this run has filled (loading it).

Every figure is the best of ``--repeats`` rounds, and each round measures
every env in turn, so a burst of load from other processes slows one round
of all peers rather than skewing one ratio.  At N = 4,096 the table also
checks the floors the project aims at (:data:`FLOORS`).  ``--json OUT``
writes every figure, the settings and the load average.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numba
import numpy as np

import mobman.envs  # noqa: F401  (registers the ids)
from mobman.envs.arguments import non_negative_int, positive_int
from mobman.eval.storage import write_json

IDS = ("mobman/Reach3R-v0", "mobman/ReachDualArm-v0")
SIZES = (1, 64, 1024, 4096)
#: Robots of the ``SyncVectorEnv`` peer on the kinematic backend.
SYNC_SIZE = 64
#: Robots of the pymunk comparison.
PYMUNK_SIZES = (16, 64)
#: Smallest native/single ratio the project aims at, at N = :data:`FLOOR_SIZE`.
FLOORS = {"mobman/Reach3R-v0": 40.0, "mobman/ReachDualArm-v0": 30.0}
FLOOR_SIZE = 4096
#: Pre-drawn action batches each env cycles through.
ACTION_POOL = 64
WARMUP_STEPS = 5

FIRST_USE = """
import json, sys, time
start = time.perf_counter()
import mobman.envs
envs = time.perf_counter()
from mobman.envs import batched
imported = time.perf_counter()
compile_s = batched.compile_time()
print(json.dumps({"import_envs_s": envs - start, "import_batched_s": imported - envs, "compile_time_s": compile_s}))
"""


def non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"must be a non-negative number, got {text!r}")
    return value


@dataclass
class Stepper:
    """One env, built once, stepped in timed windows with pre-drawn actions.

    ``actions`` has shape ``(ACTION_POOL, *action_space.shape)``; a single
    env (``num_envs`` ``None``) is reset after each episode, a vector env
    autoresets itself.
    """

    env: gym.Env | gym.vector.VectorEnv
    actions: np.ndarray
    num_envs: int | None

    @classmethod
    def build(cls, make: Callable[[], gym.Env | gym.vector.VectorEnv], seed: int) -> Stepper:
        env = make()
        vector = isinstance(env, gym.vector.VectorEnv)
        env.action_space.seed(seed)
        actions = np.stack([env.action_space.sample() for _ in range(ACTION_POOL)])
        env.reset(seed=seed)
        stepper = cls(env, actions, env.num_envs if vector else None)
        stepper.run(WARMUP_STEPS)  # first calls: numba dispatch, lazy imports
        return stepper

    @property
    def robots(self) -> int:
        return 1 if self.num_envs is None else self.num_envs

    def run(self, steps: int) -> float:
        """Step ``steps`` times; the seconds spent resetting: ``reset`` calls, or vector steps that autoreset rows."""
        env, actions, clock = self.env, self.actions, time.perf_counter
        resetting = 0.0
        if self.num_envs is None:
            for k in range(steps):
                _, _, terminated, truncated, _ = env.step(actions[k % ACTION_POOL])
                if terminated or truncated:
                    start = clock()
                    env.reset()
                    resetting += clock() - start
        else:
            ended = False  # NEXT_STEP autoreset: the step after an episode ends resets that row
            for k in range(steps):
                start = clock()
                _, _, terminated, truncated, _ = env.step(actions[k % ACTION_POOL])
                if ended:
                    resetting += clock() - start
                ended = terminated.any() or truncated.any()
        return resetting

    def rate(self, steps: int, min_seconds: float) -> tuple[float, float]:
        """Env-steps/s over whole windows of ``steps`` steps per robot, until ``min_seconds`` passed; the reset share.

        The share is the part of the time spent in resets (see :meth:`run`);
        a vector step that autoresets some rows also steps the others, so it
        is an upper bound there.
        """
        windows, resetting = 0, 0.0
        start = time.perf_counter()
        while True:
            resetting += self.run(steps)
            windows += 1
            elapsed = time.perf_counter() - start
            if elapsed >= min_seconds:
                return windows * steps * self.robots / elapsed, resetting / elapsed

    def close(self) -> None:
        self.env.close()


def best_rates(makers: dict[str, Callable], steps: int, min_seconds: float, repeats: int, seed: int) -> dict:
    """Best (env-steps/s, reset share) of each maker over ``repeats`` rounds, each round stepping every env in turn."""
    steppers = {name: Stepper.build(make, seed) for name, make in makers.items()}
    rates = dict.fromkeys(steppers, (0.0, 0.0))
    for _ in range(repeats):
        for name, stepper in steppers.items():
            rates[name] = max(rates[name], stepper.rate(steps, min_seconds))  # the fastest round, with its share
    for stepper in steppers.values():
        stepper.close()
    return rates


def native(env_id: str, num_envs: int, backend: str) -> Callable:
    return lambda: gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point", backend=backend)


def sync(env_id: str, num_envs: int, backend: str) -> Callable:
    return lambda: gym.make_vec(env_id, num_envs, vectorization_mode="sync", backend=backend)


def kinematic(ids: Sequence[str], sizes: Sequence[int], args) -> dict:
    """Single env, native vector env at each size, CartPole's vector env beside it, sync at :data:`SYNC_SIZE`."""
    makers: dict[tuple, Callable] = {}
    for env_id in ids:
        makers[(env_id, "single", 1)] = lambda env_id=env_id: gym.make(env_id, backend="kinematic")
        for size in sizes:
            makers[(env_id, "native", size)] = native(env_id, size, "kinematic")
        makers[(env_id, "sync", SYNC_SIZE)] = sync(env_id, SYNC_SIZE, "kinematic")
    for size in sizes:
        makers[("CartPole-v1", "native", size)] = lambda size=size: gym.make_vec(
            "CartPole-v1", size, vectorization_mode="vector_entry_point"
        )
    rates = best_rates(makers, args.steps, args.min_seconds, args.repeats, args.seed)
    cartpole = {str(size): rates[("CartPole-v1", "native", size)] for size in sizes}
    figures: dict = {
        "cartpole_native": {size: {"rate": rate, "reset_share": share} for size, (rate, share) in cartpole.items()}
    }
    for env_id in ids:
        single = rates[(env_id, "single", 1)][0]

        def entry(key: tuple, single: float = single) -> dict[str, float]:
            rate, share = rates[key]
            return {"rate": rate, "x_single": rate / single, "reset_share": share}

        figures[env_id] = {
            "single": entry((env_id, "single", 1)),
            "native": {str(size): entry((env_id, "native", size)) for size in sizes},
            f"sync_{SYNC_SIZE}": entry((env_id, "sync", SYNC_SIZE)),
        }
        if env_id in FLOORS and FLOOR_SIZE in sizes:
            ratio = figures[env_id]["native"][str(FLOOR_SIZE)]["x_single"]
            figures[env_id]["floor"] = {"size": FLOOR_SIZE, "x_single": FLOORS[env_id], "met": ratio >= FLOORS[env_id]}
    return figures


def pymunk(ids: Sequence[str], args) -> dict:
    """Native vector env against ``SyncVectorEnv`` at each of :data:`PYMUNK_SIZES`."""
    makers: dict[tuple, Callable] = {}
    for env_id in ids:
        for size in PYMUNK_SIZES:
            makers[(env_id, "native", size)] = native(env_id, size, "pymunk")
            makers[(env_id, "sync", size)] = sync(env_id, size, "pymunk")
    rates = best_rates(makers, args.pymunk_steps, args.min_seconds, args.repeats, args.seed)
    figures: dict = {}
    for env_id in ids:
        figures[env_id] = {}
        for size in PYMUNK_SIZES:
            vector, peer = rates[(env_id, "native", size)][0], rates[(env_id, "sync", size)][0]
            figures[env_id][str(size)] = {"native": vector, "sync": peer, "x_sync": vector / peer}
    return figures


def first_use_run(environment: dict[str, str]) -> dict[str, float]:
    result = subprocess.run(
        [sys.executable, "-c", FIRST_USE], env=environment, capture_output=True, text=True, check=False
    )
    if result.returncode != 0:
        raise RuntimeError(f"the first-use subprocess failed:\n{result.stderr}")
    return {key: float(value) for key, value in json.loads(result.stdout.splitlines()[-1]).items()}


def first_use(repeats: int, cold: bool) -> dict:
    """Import and :func:`~mobman.envs.batched.compile_time` seconds in fresh processes (cached: best of ``repeats``)."""
    figures: dict = {}
    if cold:
        with tempfile.TemporaryDirectory() as folder:
            environment = {**os.environ, "MOBMAN_NUMBA_CACHE": folder, "NUMBA_CACHE_DIR": folder}
            figures["compile_empty_cache_s"] = first_use_run(environment)["compile_time_s"]
    runs = [first_use_run(dict(os.environ)) for _ in range(repeats)]  # the cache this process filled
    figures["import_envs_s"] = min(run["import_envs_s"] for run in runs)
    figures["import_batched_s"] = min(run["import_batched_s"] for run in runs)
    figures["compile_time_cached_s"] = min(run["compile_time_s"] for run in runs)
    return figures


def print_kinematic(figures: dict, ids: Sequence[str], sizes: Sequence[int], args) -> None:
    print(
        f"kinematic backend [env-steps/s]: random actions, autoreset included, windows of {args.steps} steps per "
        f"robot, >= {args.min_seconds:g} s per measurement, best of {args.repeats} interleaved rounds"
    )
    print(
        f"  {'id':<24} {'env':<18} {'N':>5} {'env-steps/s':>12} {'x single':>9} {'reset share':>12} "
        f"{'CartPole-v1 native':>19}"
    )
    cartpole = figures["cartpole_native"]

    def line(env_id: str, env: str, size: int, item: dict, peer: str = "") -> None:
        print(
            f"  {env_id:<24} {env:<18} {size:>5} {item['rate']:>12,.0f} {item['x_single']:>9.2f} "
            f"{item['reset_share']:>12.0%} {peer:>19}"
        )

    for env_id in ids:
        row = figures[env_id]
        line(env_id, "single (gym.make)", 1, row["single"])
        for size in sizes:
            line("", "native vector", size, row["native"][str(size)], f"{cartpole[str(size)]['rate']:,.0f}")
        line("", "sync vector", SYNC_SIZE, row[f"sync_{SYNC_SIZE}"])
    for env_id in ids:
        floor = figures[env_id].get("floor")
        if floor is not None:
            ratio = figures[env_id]["native"][str(floor["size"])]["x_single"]
            verdict = "met" if floor["met"] else "NOT met"
            aim = floor["x_single"]
            print(f"  floor {env_id} at N = {floor['size']}: {ratio:.1f} x single, aim >= {aim:g}: {verdict}")


def print_pymunk(figures: dict, ids: Sequence[str], args) -> None:
    print(
        f"pymunk backend [env-steps/s]: random actions, windows of {args.pymunk_steps} steps per robot, "
        f">= {args.min_seconds:g} s per measurement, best of {args.repeats} interleaved rounds"
    )
    print(f"  {'id':<24} {'N':>5} {'native':>10} {'sync':>10} {'x sync':>7}")
    for env_id in ids:
        for size in PYMUNK_SIZES:
            item = figures[env_id][str(size)]
            print(f"  {env_id:<24} {size:>5} {item['native']:>10,.0f} {item['sync']:>10,.0f} {item['x_sync']:>7.2f}")


def print_first_use(figures: dict, args) -> None:
    cold = figures.get("compile_empty_cache_s")
    compiled = "" if cold is None else f"compile_time() {cold:.2f} with an empty numba cache (once), "
    print(
        f"first use in a fresh process [s]: import mobman.envs {figures['import_envs_s']:.2f}, "
        f"mobman.envs.batched on top {figures['import_batched_s']:.2f}, {compiled}"
        f"compile_time() {figures['compile_time_cached_s']:.2f} from the cache (best of {args.repeats})"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/vector_env.py", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=positive_int, default=601, help="steps per robot in a kinematic window")
    parser.add_argument("--pymunk-steps", type=positive_int, default=100, help="steps per robot in a pymunk window")
    parser.add_argument("--repeats", type=positive_int, default=3, help="interleaved rounds, best kept")
    parser.add_argument("--sizes", type=positive_int, nargs="+", default=list(SIZES), help="N of the native env")
    parser.add_argument("--ids", nargs="+", default=list(IDS), help="mobman ids to measure")
    parser.add_argument("--min-seconds", type=non_negative_float, default=0.2, help="least time of a measurement")
    parser.add_argument("--no-pymunk", action="store_true", help="skip the pymunk backend")
    parser.add_argument("--no-cold-compile", action="store_true", help="skip compiling with an empty numba cache")
    parser.add_argument("--json", metavar="OUT", help="also write the figures to this JSON file")
    parser.add_argument("--seed", type=non_negative_int, default=0)
    args = parser.parse_args(argv)
    unknown = [env_id for env_id in args.ids if env_id not in mobman.envs.ENV_IDS]
    if unknown:
        parser.error(f"--ids: unknown ids {unknown} (known: {sorted(mobman.envs.ENV_IDS)})")
    sizes = sorted(set(args.sizes))
    load_before = os.getloadavg()
    start = time.perf_counter()
    results: dict = {"kinematic": kinematic(args.ids, sizes, args)}
    print_kinematic(results["kinematic"], args.ids, sizes, args)
    if not args.no_pymunk:
        results["pymunk"] = pymunk(args.ids, args)
        print_pymunk(results["pymunk"], args.ids, args)
    results["first_use"] = first_use(args.repeats, cold=not args.no_cold_compile)
    print_first_use(results["first_use"], args)
    elapsed = time.perf_counter() - start
    load_after = os.getloadavg()
    print(
        f"{elapsed:.0f} s on {os.cpu_count()} cores, load average (1 min) {load_before[0]:.2f} before, "
        f"{load_after[0]:.2f} after"
    )
    if args.json:
        results["settings"] = {
            "command": ["python", "benchmarks/vector_env.py", *(sys.argv[1:] if argv is None else argv)],
            "steps": args.steps,
            "pymunk_steps": args.pymunk_steps,
            "repeats": args.repeats,
            "sizes": sizes,
            "ids": list(args.ids),
            "min_seconds": args.min_seconds,
            "seed": args.seed,
        }
        results["machine"] = {
            "cpu_count": os.cpu_count(),
            "load_average_before": list(load_before),
            "load_average_after": list(load_after),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "numba": numba.__version__,
            "gymnasium": gym.__version__,
            "elapsed_s": elapsed,
        }
        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
