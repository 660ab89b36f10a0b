"""d(q, F^c) against brute-force references."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mobman.envs import presets
from mobman.envs.feasible_set import FeasibleSet


def brute_force_inside(feasible: FeasibleSet, q, directions=1500, seed=0):
    """Smallest step along sampled directions that leaves F (upper bound, tight with many directions)."""
    rng = np.random.default_rng(seed)
    best = math.inf
    units = rng.normal(size=(directions, len(q)))
    units /= np.linalg.norm(units, axis=1, keepdims=True)
    units = np.vstack([units, np.eye(len(q)), -np.eye(len(q))])
    for u in units:
        low, high = 0.0, 10.0
        if feasible.contains(q + high * u):
            continue
        for _ in range(50):
            middle = 0.5 * (low + high)
            low, high = (middle, high) if feasible.contains(q + middle * u) else (low, middle)
        best = min(best, high)
    return best


def active_set_projection_distance(feasible: FeasibleSet, q):
    """Exact distance from q to a polytope: project on every intersection of constraint planes, keep feasible ones."""
    rows, bounds = [], []
    for i in range(len(q)):
        unit = np.eye(len(q))[i]
        if np.isfinite(feasible.upper[i]):
            rows.append(unit)
            bounds.append(feasible.upper[i])
        if np.isfinite(feasible.lower[i]):
            rows.append(-unit)
            bounds.append(-feasible.lower[i])
    rows += list(feasible.A)
    bounds += list(feasible.b)
    rows, bounds = np.array(rows), np.array(bounds)
    best = math.inf
    for size in range(0, len(q) + 1):
        for active in itertools.combinations(range(len(rows)), size):
            if size == 0:
                point = q
            else:
                normals = rows[list(active)]
                if np.linalg.matrix_rank(normals) < size:
                    continue
                # closest point of the affine set {x: normals x = bounds}
                correction = normals.T @ np.linalg.solve(normals @ normals.T, normals @ q - bounds[list(active)])
                point = q - correction
            if np.all(rows @ point <= bounds + 1e-9):
                best = min(best, float(np.linalg.norm(point - q)))
    return best


BOX = FeasibleSet(np.array([-np.inf, -1.0, -2.0]), np.array([np.inf, 1.0, 0.5]))
POLYTOPE = FeasibleSet(
    np.array([-np.inf, -1.0, -1.0]),
    np.array([np.inf, 1.0, 1.0]),
    A=np.array([[0.0, 1.0, 1.0], [0.0, -1.0, 2.0]]),
    b=np.array([1.0, 1.5]),
)


@pytest.mark.parametrize("feasible", [BOX, POLYTOPE], ids=["box", "polytope"])
def test_margin_inside_equals_brute_force_distance_to_the_complement(feasible):
    rng = np.random.default_rng(1)
    checked = 0
    while checked < 6:
        q = rng.uniform([-3, -1, -2], [3, 1, 1])
        if not feasible.contains(q):
            continue
        assert feasible.margin(q) == pytest.approx(brute_force_inside(feasible, q), abs=2e-3)
        checked += 1


@pytest.mark.parametrize("feasible", [BOX, POLYTOPE], ids=["box", "polytope"])
def test_margin_outside_is_minus_the_distance_to_f(feasible):
    rng = np.random.default_rng(2)
    checked = 0
    while checked < 5:
        q = rng.uniform([-3, -2.0, -3.0], [3, 2.0, 2.0])
        if feasible.contains(q):
            continue
        exact = -feasible.margin(q)
        assert exact > 0.0
        assert exact == pytest.approx(active_set_projection_distance(feasible, q), abs=1e-6)
        assert feasible.margin(feasible.project(q)) == pytest.approx(0.0, abs=1e-7)
        checked += 1


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(-2.0, 0.5))
def test_box_margin_is_the_smallest_slack(q2, q3):
    expected = min(q2 + 1.0, 1.0 - q2, q3 + 2.0, 0.5 - q3)
    assert BOX.margin([7.0, q2, q3]) == pytest.approx(expected, abs=1e-12)


def test_margin_is_zero_on_the_boundary_and_ignores_the_free_joint():
    assert BOX.margin([0.0, 1.0, 0.0]) == 0.0
    assert BOX.margin([100.0, 0.0, 0.0]) == BOX.margin([-100.0, 0.0, 0.0])


def test_sampling_respects_the_requested_margin():
    robot = presets.paper_3r()
    rng = np.random.default_rng(0)
    for _ in range(200):
        q = robot.feasible_set.sample(rng, min_margin=0.3)
        assert robot.feasible_set.margin(q) >= 0.3 - 1e-12
        assert -math.pi <= q[0] <= math.pi
    with pytest.raises(ValueError, match="min_margin"):
        robot.feasible_set.sample(rng, min_margin=5.0)
