"""Time whole ``mobman-eval`` commands: batched episodes against one episode at a time, start-up included.

Usage::

    python benchmarks/harness.py [--env ID] [--policy NAME] [--episodes N] [--repeats R]
                                 [--workers 1 2] [--no-peer] [--json PATH]

Each configuration is the command a user types, run as a fresh process into
a fresh results folder (``--no-report --no-progress``, kinematic backend), so
the figure holds the interpreter's start-up, the imports, reading numba's
cache, building the policy, generating the suite, the episodes, the log and
the summary.  The configurations:

* ``batched``: the defaults (episodes stepped as batches on the native
  vector env, one worker per 1,000 of them);
* ``batched, W workers``: the same with ``--workers W`` for each ``W`` given;
* ``one at a time`` (the peer): ``--batch-size 1`` with the default workers
  (one per core), each episode through a single env, as before the batched
  core.

Rounds alternate the configurations, so a load that comes and goes meets
them alike; the table shows each one's median and fastest wall time over
``--repeats`` rounds, the episode phase's wall time as ``run.json`` records
it (its ``timing``), and the ratio of the peer's median to each median.
Every run's per-episode records (``us_per_action`` aside) must equal the
first configuration's, or the benchmark stops: a batch may change the speed,
never the result.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mobman.eval.machine import available_cores
from mobman.eval.storage import write_json

ROOT = Path(__file__).resolve().parents[1]


def command(env_id: str, policy: str, episodes: int, out: Path, extra: list[str]) -> list[str]:
    """The ``mobman-eval`` command line of one configuration."""
    return [
        sys.executable, "-m", "mobman.eval", "--policy", policy, "--env", env_id,
        "--env-kwargs", "backend=kinematic", "--episodes", str(episodes), "--out", str(out),
        "--no-report", "--no-progress", *extra,
    ]  # fmt: skip


def records(out: Path) -> list[dict]:
    """The folder's episode lines without ``us_per_action`` (a batch's CPU time per row), in suite order."""
    lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    for line in lines:
        line.pop("us_per_action", None)
    return sorted(lines, key=lambda line: (line["policy"], line["episode"]))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/harness.py", description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="mobman/Reach3R-v0", help="env id (default mobman/Reach3R-v0)")
    parser.add_argument("--policy", default="hybrid", help="policy (default hybrid)")
    parser.add_argument("--episodes", type=int, default=1000, help="episodes per command (default 1000)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of every configuration (default 3)")
    parser.add_argument("--workers", type=int, nargs="*", default=[1, 2], help="--workers values to time batched")
    parser.add_argument("--no-peer", action="store_true", help="skip the one-at-a-time peer")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON here")
    args = parser.parse_args(argv)
    for name in ("episodes", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}: must be a positive integer, got {getattr(args, name)}")
    if any(workers < 1 for workers in args.workers):
        parser.error(f"--workers: must be positive integers, got {args.workers}")

    configurations = [("batched", [])]
    configurations += [(f"batched, {w} worker{'s' if w > 1 else ''}", ["--workers", str(w)]) for w in args.workers]
    if not args.no_peer:
        configurations.append(("one at a time", ["--batch-size", "1"]))
    times: dict[str, list[tuple[float, float]]] = {name: [] for name, _ in configurations}
    reference = None
    with tempfile.TemporaryDirectory() as scratch:
        for _ in range(args.repeats):
            for name, extra in configurations:
                out = Path(tempfile.mkdtemp(dir=scratch))
                arguments = command(args.env, args.policy, args.episodes, out, extra)
                began = time.perf_counter()
                done = subprocess.run(arguments, cwd=ROOT, capture_output=True, text=True)
                wall = time.perf_counter() - began
                if done.returncode != 0:
                    raise SystemExit(f"{' '.join(arguments)} failed ({done.returncode}):\n{done.stderr}")
                run = json.loads((out / "run.json").read_text())
                found = records(out)
                if reference is None:
                    reference = found
                elif found != reference:
                    raise SystemExit(f"{name}: the per-episode records differ from the first configuration's")
                times[name].append((wall, float(run["commands"][-1]["timing"]["wall_s"])))

    peer = statistics.median(wall for wall, _ in times["one at a time"]) if not args.no_peer else None
    cores = available_cores()
    print(f"{args.env} (kinematic), policy {args.policy}, {args.episodes} episodes, {cores} cores, "
          f"{args.repeats} rounds")  # fmt: skip
    print(f"{'configuration':<24}{'whole command median':>22}{'fastest':>10}{'episode phase':>16}{'peer / this':>13}")
    rows = {}
    for name, _ in configurations:
        walls = [wall for wall, _ in times[name]]
        phases = [phase for _, phase in times[name]]
        median = statistics.median(walls)
        rows[name] = {"median_s": median, "fastest_s": min(walls), "episode_phase_median_s": statistics.median(phases)}
        ratio = f"{peer / median:>12.1f}x" if peer is not None else f"{'-':>13}"  # no peer timed: no ratio
        print(f"{name:<24}{median:>20.2f} s{min(walls):>8.2f} s{statistics.median(phases):>14.2f} s{ratio}")
    if args.json is not None:
        write_json(args.json, {"env": args.env, "episodes": args.episodes, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
