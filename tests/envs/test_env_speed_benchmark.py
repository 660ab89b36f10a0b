"""The env speed benchmark: the per-layer breakdown of a pymunk step and the solver-budget sweep."""

from __future__ import annotations

import re

import pytest

from tests.benchmark_scripts import load_benchmark

benchmark = load_benchmark("env_speed")


def test_breakdown_layers_add_up_to_the_whole_step(capsys):
    benchmark.main(["--steps", "200", "--repeats", "1", "--frames", "5", "--breakdown"])
    out = capsys.readouterr().out
    figure = {
        label: float(re.search(rf"{re.escape(label)}\s+(-?[0-9.]+)\s*$", out, re.MULTILINE).group(1))
        for label in (
            "Reacher-v5, gym.make step",
            "mobman/Reach3R-v0 [pymunk], gym.make step",
            "Chipmunk sub-steps",
            "simulator Python (servos, drive, read-back, checks)",
            "env Python (action, kinematics, reward, obs, info)",
            "gym.make wrappers (TimeLimit, OrderEnforcing, checker)",
        )
    }
    layers = [value for label, value in figure.items() if "gym.make step" not in label]
    assert figure["Chipmunk sub-steps"] > 0.0
    assert sum(layers) == pytest.approx(figure["mobman/Reach3R-v0 [pymunk], gym.make step"], abs=0.05)
    budget = float(re.search(r"2x Reacher-v5 leaves ([0-9.]+) us per step", out).group(1))
    assert budget == pytest.approx(figure["Reacher-v5, gym.make step"] / 2.0, abs=0.01)
    assert "mobman/Reach3R-v0 [pymunk]" in out.split("breakdown")[0]  # the throughput table came first


def test_solver_budget_sweep_the_default_budget_is_the_most_faithful(capsys):
    benchmark.solver_budget(seed=0)
    row = r"substeps=(\d+) iterations=(\d+)\s+Chipmunk\s+([0-9.]+) us\s+"
    row += r"max \|dp_e\| random ([0-9.]+) m\s+smooth ([0-9.]+) m"
    rows = re.findall(row, capsys.readouterr().out)
    assert [(int(a), int(b)) for a, b, *_ in rows] == list(benchmark.SOLVER_BUDGETS)
    smooth = [float(row[4]) for row in rows]
    random = [float(row[3]) for row in rows]
    assert smooth[0] == min(smooth) and random[0] == min(random)
