"""The feasible joint set ``F = {g(q) <= 0}`` of equation (4) and ``d(q, F^c)``.

``F`` is the intersection of per-joint box limits, optional linear
inequalities ``A q <= b`` and an optional user callable ``g``.  The signed
margin returned by :meth:`FeasibleSet.margin` is

* ``d(q, F^c)`` (the Euclidean distance to the infeasible set) for ``q`` in
  ``F`` -- exact for boxes and linear sets, where it is the smallest
  half-space slack ``(b_k - a_k q) / ||a_k||``;
* zero on the boundary;
* ``-d(q, F)`` outside, the distance to the projection of ``q`` on ``F``
  (exact: a clip for a box, Dykstra's alternating projections when linear
  rows are present).

For a user ``g`` the distance is not available in closed form; its part is
the first-order estimate ``-max_k g_k(q) / ||grad g_k(q)||`` with a central
difference gradient, and the documentation says so.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

_GRADIENT_STEP = 1e-6
_DYKSTRA_ITERATIONS = 2000
_DYKSTRA_TOLERANCE = 1e-13


def box_margin(q, index, lower, upper) -> float:
    """Signed ``d(q, F^c)`` of a box: joint ``index[k]`` within ``[lower[k], upper[k]]`` (``-inf``/``inf``: open).

    Only the limited joints are listed.  A kernel: the vector env
    (:mod:`mobman.envs.batched`) compiles this same function.
    """
    slack = math.inf
    outside = 0.0
    for k in range(len(index)):
        qi = q[index[k]]
        below, above = qi - lower[k], upper[k] - qi
        s = below if below < above else above
        if s < slack:
            slack = s
        if below < 0.0:
            outside += below * below
        elif above < 0.0:
            outside += above * above
    if slack >= 0.0:
        return slack
    return -math.sqrt(outside)


class FeasibleSet:
    """``F`` for one robot: box ``lower <= q <= upper``, ``A q <= b`` and ``g(q) <= 0``.

    Parameters
    ----------
    lower, upper:
        Box limits, shape ``(n,)``; ``-inf`` / ``inf`` where a joint is free.
    A, b:
        Linear inequalities, shapes ``(m, n)`` and ``(m,)`` (``m`` may be 0).
    g:
        Optional callable ``g(q) -> array`` of general constraints.
    """

    def __init__(
        self,
        lower: np.ndarray,
        upper: np.ndarray,
        A: np.ndarray | None = None,  # noqa: N803
        b: np.ndarray | None = None,
        g: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        self.n = self.lower.shape[0]
        self.A = np.zeros((0, self.n)) if A is None else np.asarray(A, dtype=float)
        self.b = np.zeros(0) if b is None else np.asarray(b, dtype=float)
        self.g = g
        self._row_norm = np.linalg.norm(self.A, axis=1)
        self._limited = tuple(
            (i, float(lo), float(hi))
            for i, (lo, hi) in enumerate(zip(self.lower, self.upper))
            if math.isfinite(lo) or math.isfinite(hi)
        )
        self._box_only = self.A.shape[0] == 0 and g is None
        self._sampling_boxes: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        #: the limited joints and their limits, what :func:`box_margin` reads
        self.box_index = tuple(i for i, _, _ in self._limited)
        self.box_lower = tuple(lo for _, lo, _ in self._limited)
        self.box_upper = tuple(hi for _, _, hi in self._limited)

    @classmethod
    def from_robot(cls, robot) -> FeasibleSet:
        """``F`` of a robot description: its joints' limits, ``linear_A``, ``linear_b`` and ``constraint``."""
        lower = np.array([-math.inf if j.lower is None else j.lower for j in robot.joints])
        upper = np.array([math.inf if j.upper is None else j.upper for j in robot.joints])
        return cls(lower, upper, robot.linear_A, robot.linear_b, robot.constraint)

    # ---------------------------------------------------------------- margin
    def margin(self, q) -> float:
        """Signed distance ``d(q, F^c)``: positive inside, 0 on the boundary, negative outside."""
        if self._box_only:
            return self._box_margin(q)
        q = np.asarray(q, dtype=float)
        slack = self._polytope_slack(q)
        if slack >= 0.0:
            value = slack
        else:
            value = -float(np.linalg.norm(q - self.project(q)))
        if self.g is not None:
            value = min(value, self._constraint_margin(q))
        return value

    def _box_margin(self, q) -> float:
        if isinstance(q, np.ndarray):
            q = q.tolist()
        return box_margin(q, self.box_index, self.box_lower, self.box_upper)

    @property
    def box_only(self) -> bool:
        """``F`` is a box (no linear rows, no ``g``): :func:`box_margin` is its whole margin."""
        return self._box_only

    def _polytope_slack(self, q: np.ndarray) -> float:
        slack = math.inf
        for i, lo, hi in self._limited:
            slack = min(slack, q[i] - lo, hi - q[i])
        if self.A.shape[0]:
            slack = min(slack, float(np.min((self.b - self.A @ q) / self._row_norm)))
        return float(slack)

    def _constraint_margin(self, q: np.ndarray) -> float:
        g = self.g
        assert g is not None, "called by margin only when F has general constraints"
        values = np.atleast_1d(np.asarray(g(q), dtype=float))
        best = math.inf
        for k, value in enumerate(values):
            gradient = np.empty(self.n)
            for i in range(self.n):
                step = np.zeros(self.n)
                step[i] = _GRADIENT_STEP
                plus = np.atleast_1d(g(q + step))[k]
                minus = np.atleast_1d(g(q - step))[k]
                gradient[i] = (plus - minus) / (2.0 * _GRADIENT_STEP)
            norm = float(np.linalg.norm(gradient))
            estimate = -value / norm if norm > 0.0 else (math.inf if value <= 0.0 else -math.inf)
            best = min(best, estimate)
        return best

    # ------------------------------------------------------------ projection
    def project(self, q) -> np.ndarray:
        """Euclidean projection of ``q`` on the polytope part of ``F``, shape ``(n,)``."""
        q = np.asarray(q, dtype=float)
        if self.A.shape[0] == 0:
            return np.clip(q, self.lower, self.upper)
        # Dykstra: alternating projections with corrections converge to the projection
        x = q.copy()
        sets = 1 + self.A.shape[0]
        corrections = np.zeros((sets, self.n))
        for _ in range(_DYKSTRA_ITERATIONS):
            previous = x.copy()
            y = np.clip(x + corrections[0], self.lower, self.upper)
            corrections[0] = x + corrections[0] - y
            x = y
            for k in range(self.A.shape[0]):
                z = x + corrections[k + 1]
                a = self.A[k]
                excess = a @ z - self.b[k]
                y = z - (excess / (a @ a)) * a if excess > 0.0 else z
                corrections[k + 1] = z - y
                x = y
            if np.max(np.abs(x - previous)) < _DYKSTRA_TOLERANCE:
                break
        return x

    # ------------------------------------------------------------- sampling
    def contains(self, q) -> bool:
        """``True`` when ``q`` is in ``F`` (no projection needed)."""
        if self._box_only:
            return self._box_margin(q) >= 0.0
        q = np.asarray(q, dtype=float)
        if self._polytope_slack(q) < 0.0:
            return False
        return self.g is None or bool(np.all(np.asarray(self.g(q), dtype=float) <= 0.0))

    def _sampling_box(self, min_margin: float) -> tuple[np.ndarray, np.ndarray]:
        """The box :meth:`sample` draws from (computed once per ``min_margin``)."""
        box = self._sampling_boxes.get(min_margin)
        if box is None:
            lower = np.where(np.isfinite(self.lower), self.lower + min_margin, -math.pi)
            upper = np.where(np.isfinite(self.upper), self.upper - min_margin, math.pi)
            if np.any(lower > upper):
                raise ValueError(f"min_margin={min_margin} leaves no feasible configuration")
            box = self._sampling_boxes[min_margin] = (lower, upper)
        return box

    def sample(self, rng: np.random.Generator, min_margin: float = 0.0, max_tries: int = 10_000) -> np.ndarray:
        """Draw ``q`` uniformly from ``{q in F : d(q, F^c) >= min_margin}``; shape ``(n,)``.

        Free revolute joints are drawn from ``(-pi, pi]``; box-limited joints
        from their shrunk box; linear and general constraints by rejection.
        """
        lower, upper = self._sampling_box(min_margin)
        bounds = tuple(zip(lower.tolist(), upper.tolist()))
        for _ in range(max_tries):
            # one scalar draw per joint: the same numbers as rng.uniform(lower, upper), without its array checks
            q = np.array([rng.uniform(lo, hi) for lo, hi in bounds])
            if self._box_only or self.margin(q) >= min_margin:
                return q
        raise ValueError(f"could not sample q with d(q, F^c) >= {min_margin} in {max_tries} tries")
