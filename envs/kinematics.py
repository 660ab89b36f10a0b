"""The one kinematic model every simulator, env and controller shares.

For a robot description this module computes, in the inertial frame:

* the forward kinematic map ``f(q) = p_ej`` of equation (2) (it depends on the
  platform heading ``theta`` as well),
* the manipulator Jacobian ``J = df/dq`` of equation (3), shape ``(2, n)``,
* ``||J^dagger|| = 1 / sigma_min(J)`` and the manipulability index
  ``sqrt(det(J J^T))`` in closed form from the 2x2 Gram matrix ``J J^T``
  (a few microseconds instead of the 20-75 us of ``np.linalg.svd``/``pinv``),
* the pseudo-inverse ``J^dagger = J^T (J J^T)^{-1}`` in closed form,
* the operational point ``p_e = p_m + d R e2 + f`` from the platform pose.

Because joint 1 is revolute and carries the whole arm, ``df/dq1 = S f``.
``||J^dagger||`` and the manipulability do not depend on ``theta``.

The hot path (:meth:`Kinematics.evaluate`) works on Python floats: for the
handful of joints of a planar arm, per-element numpy calls cost more than the
arithmetic.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from mobman.envs.robot import RobotDescription

#: Below this ratio det / (xx yy) the Gram determinant is recomputed without cancellation.
_CANCELLATION = 1e-4


class KinematicState(NamedTuple):
    """``f``, ``J`` and the Gram matrix ``J J^T`` at one configuration.

    Attributes
    ----------
    fx, fy:
        ``f(q) = p_e - p_j`` in the inertial frame [m].
    jx, jy:
        Rows of the Jacobian ``J`` (each a tuple of length ``n``).
    gram_xx, gram_xy, gram_yy:
        Entries of ``J J^T``.
    gram_det:
        ``det(J J^T)``; near a singularity, where ``xx yy - xy^2`` cancels, it
        is the Cauchy-Binet sum of squared 2x2 minors instead.
    """

    fx: float
    fy: float
    jx: tuple[float, ...]
    jy: tuple[float, ...]
    gram_xx: float
    gram_xy: float
    gram_yy: float
    gram_det: float

    @property
    def f(self) -> np.ndarray:
        """``f(q)``, shape ``(2,)`` [m]."""
        return np.array((self.fx, self.fy))

    @property
    def J(self) -> np.ndarray:  # noqa: N802 - the paper's symbol
        """The Jacobian, shape ``(2, n)``."""
        return np.array((self.jx, self.jy))

    @property
    def jpinv_norm(self) -> float:
        """``||J^dagger||`` (2-norm) [1/m]; ``inf`` at a singularity."""
        return jpinv_norm_from_gram(self.gram_xx, self.gram_xy, self.gram_yy, self.gram_det)

    @property
    def manipulability(self) -> float:
        """Yoshikawa's index ``sqrt(det(J J^T))``."""
        return math.sqrt(self.gram_det)


def gram_eigenvalues(
    gram_xx: float, gram_xy: float, gram_yy: float, gram_det: float | None = None
) -> tuple[float, float]:
    """Eigenvalues ``(lambda_min, lambda_max)`` of the symmetric PSD matrix ``J J^T``.

    ``lambda_min`` is taken as ``det / lambda_max``, which keeps its relative
    accuracy near a singularity where the direct formula cancels; pass the
    Cauchy-Binet ``gram_det`` for full accuracy there.
    """
    half_trace = 0.5 * (gram_xx + gram_yy)
    half_gap = 0.5 * (gram_xx - gram_yy)
    lambda_max = half_trace + math.sqrt(half_gap * half_gap + gram_xy * gram_xy)
    if lambda_max <= 0.0:
        return 0.0, 0.0
    det = gram_xx * gram_yy - gram_xy * gram_xy if gram_det is None else gram_det
    return max(det / lambda_max, 0.0), lambda_max


def jpinv_norm_from_gram(gram_xx: float, gram_xy: float, gram_yy: float, gram_det: float | None = None) -> float:
    """``||J^dagger|| = 1 / sqrt(lambda_min(J J^T))`` for a 2-row ``J`` [1/m]."""
    lambda_min, _ = gram_eigenvalues(gram_xx, gram_xy, gram_yy, gram_det)
    return 1.0 / math.sqrt(lambda_min) if lambda_min > 0.0 else math.inf


def jpinv_norm_of(J: np.ndarray) -> float:  # noqa: N803
    """``||J^dagger||`` of a ``(2, n)`` matrix, closed form."""
    state = _state(0.0, 0.0, [float(v) for v in J[0]], [float(v) for v in J[1]])
    return state.jpinv_norm


def pseudo_inverse(J: np.ndarray) -> np.ndarray:  # noqa: N803
    """Moore-Penrose inverse ``J^T (J J^T)^{-1}`` of a full-rank ``(2, n)`` ``J``; shape ``(n, 2)``.

    Raises ``ValueError`` when ``J`` is rank deficient (``det(J J^T) == 0``).
    """
    jx, jy = J[0], J[1]
    a, b, c = float(jx @ jx), float(jx @ jy), float(jy @ jy)
    det = a * c - b * b
    if not det > 0.0:
        raise ValueError(f"J is singular (det(J J^T)={det:.3g}); J^dagger is undefined")
    gram_inverse = np.array(((c, -b), (-b, a))) / det  # (2, 2)
    return J.T @ gram_inverse  # (n, 2)


class Kinematics:
    """Forward kinematics and Jacobian of one :class:`RobotDescription`.

    Parameters
    ----------
    robot:
        The validated description; its joint tree is compiled once here.
    """

    def __init__(self, robot: RobotDescription) -> None:
        self.robot = robot
        self.n = robot.n
        joints = robot.joints
        self._revolute = tuple(j.is_revolute for j in joints)
        self._length = tuple(float(j.length) for j in joints)
        parents = []
        for i, joint in enumerate(joints):
            parents.append(-1 if i == 0 else (i - 1 if joint.parent is None else joint.parent))
        self._parent = tuple(parents)
        # mount is None: the end of the parent's link (moves with a prismatic parent)
        self._mount = tuple(None if j.mount is None else (float(j.mount[0]), float(j.mount[1])) for j in joints)
        tip_weight = [0.0] * self.n
        for index, weight in robot.tips:
            tip_weight[index] += weight
        self._tip_weight = tuple(tip_weight)
        # for every joint k, the tips (index, weight) whose link descends from k (k included)
        descendants = []
        for k in range(self.n):
            tips = []
            for t, w in enumerate(tip_weight):
                if w == 0.0:
                    continue
                node = t
                while node != -1 and node != k:
                    node = self._parent[node]
                if node == k:
                    tips.append((t, w))
            descendants.append(tuple(tips))
        self._descendant_tips = tuple(descendants)
        self._serial_single_tip = (
            all(p == i - 1 for i, p in enumerate(self._parent))
            and all(m is None for m in self._mount)
            and robot.tips == ((self.n - 1, 1.0),)
        )

    # ------------------------------------------------------------- geometry
    def frames(self, q, theta: float = 0.0):
        """Joint origins, link angles and link ends relative to ``p_j``.

        Returns
        -------
        origins : list of (x, y)
            Position of each joint [m].
        angles : list of float
            Absolute angle of each link frame [rad].
        ends : list of (x, y)
            End of each joint's link [m].
        """
        revolute, length, parent, mount = self._revolute, self._length, self._parent, self._mount
        origins: list[tuple[float, float]] = []
        angles: list[float] = []
        ends: list[tuple[float, float]] = []
        extents: list[float] = []
        for i in range(self.n):
            qi = float(q[i])
            p = parent[i]
            if p < 0:
                ox, oy, base_angle = 0.0, 0.0, theta
            else:
                base_angle = angles[p]
                m = mount[i]
                if m is None:
                    ox, oy = ends[p]
                else:
                    # the mount is fixed to the parent's moving link (slid by q_p if prismatic)
                    c, s = math.cos(base_angle), math.sin(base_angle)
                    px, py = origins[p]
                    mx = m[0] + (0.0 if revolute[p] else float(q[p]))
                    ox, oy = px + c * mx - s * m[1], py + s * mx + c * m[1]
            if revolute[i]:
                angle = base_angle + qi
                extent = length[i]
            else:
                angle = base_angle
                extent = length[i] + qi
            origins.append((ox, oy))
            angles.append(angle)
            extents.append(extent)
            ends.append((ox + extent * math.cos(angle), oy + extent * math.sin(angle)))
        return origins, angles, ends

    def evaluate(self, q, theta: float = 0.0) -> KinematicState:
        """``f``, ``J`` and ``J J^T`` at ``(q, theta)`` in the inertial frame.

        Parameters
        ----------
        q:
            Joint vector, shape ``(n,)`` (any sequence of floats).
        theta:
            Platform heading [rad].
        """
        if isinstance(q, np.ndarray):
            q = q.tolist()
        if self._serial_single_tip:
            return self._evaluate_chain(q, theta)
        origins, angles, ends = self.frames(q, theta)
        fx = fy = 0.0
        for t, w in enumerate(self._tip_weight):
            if w:
                fx += w * ends[t][0]
                fy += w * ends[t][1]
        jx: list[float] = []
        jy: list[float] = []
        for k in range(self.n):
            tips = self._descendant_tips[k]
            if self._revolute[k]:
                ox, oy = origins[k]
                sx = sum(w * (ends[t][0] - ox) for t, w in tips)
                sy = sum(w * (ends[t][1] - oy) for t, w in tips)
                jx.append(-sy)  # S = [[0, -1], [1, 0]]
                jy.append(sx)
            else:
                weight = sum(w for _, w in tips)
                jx.append(weight * math.cos(angles[k]))
                jy.append(weight * math.sin(angles[k]))
        return _state(fx, fy, jx, jy)

    def _evaluate_chain(self, q, theta: float) -> KinematicState:
        # serial arm, operational point at the last link's end: J_k = S (f - o_k) or u_k
        angle = theta
        ox = oy = 0.0
        origins_x: list[float] = []
        origins_y: list[float] = []
        cosines: list[float] = []
        sines: list[float] = []
        for qi, revolute, length in zip(q, self._revolute, self._length):
            if revolute:
                angle += qi
                extent = length
            else:
                extent = length + qi
            c = math.cos(angle)
            s = math.sin(angle)
            origins_x.append(ox)
            origins_y.append(oy)
            cosines.append(c)
            sines.append(s)
            ox += extent * c
            oy += extent * s
        jx = [y - oy if r else c for y, c, r in zip(origins_y, cosines, self._revolute)]
        jy = [ox - x if r else s for x, s, r in zip(origins_x, sines, self._revolute)]
        return _state(float(ox), float(oy), jx, jy)

    # ------------------------------------------------------- array helpers
    def forward(self, q, theta: float = 0.0) -> np.ndarray:
        """``f(q) = p_e - p_j`` in the inertial frame, shape ``(2,)`` [m]."""
        return self.evaluate(q, theta).f

    def jacobian(self, q, theta: float = 0.0) -> np.ndarray:
        """``J = df/dq`` holding ``theta`` fixed, shape ``(2, n)``."""
        return self.evaluate(q, theta).J

    def jpinv_norm(self, q) -> float:
        """``||J^dagger(q)||`` [1/m] (independent of the heading)."""
        return self.measure(q)[2]

    def measure(self, q, theta: float = 0.0) -> tuple[float, float, float]:
        """``(f_x, f_y, ||J^dagger||)`` at ``(q, theta)``: what an env reports, without building ``J``."""
        if isinstance(q, np.ndarray):
            q = q.tolist()
        if self._serial_single_tip:
            return self._chain_measure(q, theta)
        state = self.evaluate(q, theta)
        return state.fx, state.fy, state.jpinv_norm

    def _chain_measure(self, q, theta: float) -> tuple[float, float, float]:
        """``f`` and ``||J^dagger||`` of a serial chain in one pass, without building ``J``.

        With ``d_k = f - o_k``, a revolute column is ``S d_k`` and a prismatic
        one ``u_k``, so ``J J^T = S M S^T + P`` with ``M = sum d_k d_k^T`` and
        ``P = sum u_k u_k^T``; ``M`` follows from running sums of ``o_k`` and
        ``o_k o_k^T`` once ``f`` is known at the end of the pass.
        """
        angle = theta
        ox = oy = 0.0
        count = sx = sy = sxx = sxy = syy = pxx = pxy = pyy = 0.0
        for qi, revolute, length in zip(q, self._revolute, self._length):
            if revolute:
                angle += qi
                extent = length
                count += 1.0
                sx += ox
                sy += oy
                sxx += ox * ox
                sxy += ox * oy
                syy += oy * oy
            else:
                extent = length + qi
            c = math.cos(angle)
            s = math.sin(angle)
            if not revolute:
                pxx += c * c
                pxy += c * s
                pyy += s * s
            ox += extent * c
            oy += extent * s
        # M = count f f^T - f s^T - s f^T + sum o o^T, with f = (ox, oy)
        mxx = count * ox * ox - 2.0 * ox * sx + sxx
        mxy = count * ox * oy - ox * sy - oy * sx + sxy
        myy = count * oy * oy - 2.0 * oy * sy + syy
        # S M S^T swaps the diagonal and negates the off-diagonal
        gram_xx, gram_xy, gram_yy = myy + pxx, -mxy + pxy, mxx + pyy
        det = gram_xx * gram_yy - gram_xy * gram_xy
        if det < _CANCELLATION * gram_xx * gram_yy:
            return ox, oy, self.evaluate(q, theta).jpinv_norm  # near a singularity: the cancellation-free path
        return ox, oy, jpinv_norm_from_gram(gram_xx, gram_xy, gram_yy, det)

    def manipulability(self, q) -> float:
        """``sqrt(det(J J^T))`` at ``q``."""
        return self.evaluate(q).manipulability

    def end_effector(self, base_pose, q) -> np.ndarray:
        """Operational point ``p_e = p_m + d R e2 + f(q)`` for ``base_pose = (x, y, theta)``; shape ``(2,)``."""
        x, y, theta = (float(v) for v in base_pose)
        state = self.evaluate(q, theta)
        jx, jy = self.joint_position(x, y, theta)
        return np.array((jx + state.fx, jy + state.fy))

    def joint_position(self, x: float, y: float, theta: float) -> tuple[float, float]:
        """First joint ``p_j = p_m + d R e2`` [m]."""
        d = self.robot.axle_offset
        return x - d * math.sin(theta), y + d * math.cos(theta)


def _state(fx: float, fy: float, jx: list[float], jy: list[float]) -> KinematicState:
    gram_xx = gram_xy = gram_yy = 0.0
    for ax, ay in zip(jx, jy):
        gram_xx += ax * ax
        gram_xy += ax * ay
        gram_yy += ay * ay
    det = gram_xx * gram_yy - gram_xy * gram_xy
    if det < _CANCELLATION * gram_xx * gram_yy:
        # near a singularity xx yy - xy^2 cancels: use the Cauchy-Binet sum of squared minors
        det = 0.0
        n = len(jx)
        for i in range(n):
            for j in range(i + 1, n):
                minor = jx[i] * jy[j] - jx[j] * jy[i]
                det += minor * minor
    return KinematicState(fx, fy, tuple(jx), tuple(jy), gram_xx, gram_xy, gram_yy, det)
