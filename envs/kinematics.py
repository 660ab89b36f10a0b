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

The formulas are module-level kernels over plain numbers (:func:`measure`,
:func:`tree_jacobian_into`, :func:`gram_of`, ...): the single env calls them on
Python floats, for the handful of joints of a planar arm per-element numpy
calls cost more than the arithmetic, and :mod:`mobman.envs.batched` compiles
the same functions with numba for the vector env.

The model is built from a robot description's fields (its joints, ``tips``
and ``axle_offset``); :mod:`mobman.envs.robot` builds it, and this module
imports nothing from there.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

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


# ------------------------------------------------------------------ kernels
# The functions below are the model's formulas, written once.  They take plain numbers and
# sequences (tuples or lists from the single env, numpy rows from the vector env) and use
# only ``math``, loops and indexing, so :mod:`mobman.envs.batched` compiles the very same
# functions with numba and loops them over a batch of robots.


def joint_position(x: float, y: float, theta: float, axle_offset: float) -> tuple[float, float]:
    """First joint ``p_j = p_m + d R e2`` [m] for the platform pose ``(x, y, theta)``."""
    return x - axle_offset * math.sin(theta), y + axle_offset * math.cos(theta)


def gram_of(jx, jy) -> tuple[float, float, float, float]:
    """``(xx, xy, yy, det)`` of ``J J^T`` from the rows of ``J``.

    Near a singularity, where ``xx yy - xy^2`` cancels, ``det`` is the
    Cauchy-Binet sum of squared 2x2 minors instead.
    """
    gram_xx = gram_xy = gram_yy = 0.0
    n = len(jx)
    for i in range(n):
        ax, ay = jx[i], jy[i]
        gram_xx += ax * ax
        gram_xy += ax * ay
        gram_yy += ay * ay
    det = gram_xx * gram_yy - gram_xy * gram_xy
    if det < _CANCELLATION * gram_xx * gram_yy:
        det = 0.0
        for i in range(n):
            for j in range(i + 1, n):
                minor = jx[i] * jy[j] - jx[j] * jy[i]
                det += minor * minor
    return gram_xx, gram_xy, gram_yy, det


def chain_measure(q, theta: float, revolute, length) -> tuple[float, float, float, bool]:
    """``(f_x, f_y, ||J^dagger||, exact)`` of a serial chain in one pass, without building ``J``.

    With ``d_k = f - o_k``, a revolute column is ``S d_k`` and a prismatic
    one ``u_k``, so ``J J^T = S M S^T + P`` with ``M = sum d_k d_k^T`` and
    ``P = sum u_k u_k^T``; ``M`` follows from running sums of ``o_k`` and
    ``o_k o_k^T`` once ``f`` is known at the end of the pass.  ``exact`` is
    false near a singularity, where ``det(J J^T)`` cancels: the caller then
    takes :func:`tree_measure`, which does not.
    """
    angle = theta
    ox = oy = 0.0
    count = sx = sy = sxx = sxy = syy = pxx = pxy = pyy = 0.0
    for qi, is_revolute, link in zip(q, revolute, length):
        if is_revolute:
            angle += qi
            extent = link
            count += 1.0
            sx += ox
            sy += oy
            sxx += ox * ox
            sxy += ox * oy
            syy += oy * oy
        else:
            extent = link + qi
        c = math.cos(angle)
        s = math.sin(angle)
        if not is_revolute:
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
        return ox, oy, math.inf, False
    return ox, oy, jpinv_norm_from_gram(gram_xx, gram_xy, gram_yy, det), True


def frames_into(q, theta: float, geometry, origin_x, origin_y, angles, end_x, end_y) -> None:
    """Fill joint origins, absolute link angles and link ends (relative to ``p_j``) of a joint tree.

    ``geometry`` is a :class:`KinematicGeometry` (or its arrays); the five
    outputs have one entry per joint.
    """
    revolute, length, parent = geometry.revolute, geometry.length, geometry.parent
    for i in range(len(length)):
        p = parent[i]
        if p < 0:
            ox, oy, base_angle = 0.0, 0.0, theta
        else:
            base_angle = angles[p]
            if geometry.has_mount[i]:
                # the mount is fixed to the parent's moving link (slid by q_p if prismatic)
                c, s = math.cos(base_angle), math.sin(base_angle)
                mx = geometry.mount_x[i] + (0.0 if revolute[p] else q[p])
                my = geometry.mount_y[i]
                ox, oy = origin_x[p] + c * mx - s * my, origin_y[p] + s * mx + c * my
            else:  # the end of the parent's link (moves with a prismatic parent)
                ox, oy = end_x[p], end_y[p]
        if revolute[i]:
            angle = base_angle + q[i]
            extent = length[i]
        else:
            angle = base_angle
            extent = length[i] + q[i]
        origin_x[i], origin_y[i], angles[i] = ox, oy, angle
        end_x[i], end_y[i] = ox + extent * math.cos(angle), oy + extent * math.sin(angle)


def tree_jacobian_into(q, theta: float, geometry, jx, jy, scratch) -> tuple[float, float]:
    """``f(q)`` of any joint tree; fills the rows ``jx``, ``jy`` of ``J`` (one entry per joint).

    ``scratch`` holds five rows of ``n`` numbers to work in (a list of lists,
    or an array of shape ``(5, n)`` or more), so no call allocates.
    """
    n = len(geometry.length)
    origin_x, origin_y, angles, end_x, end_y = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
    frames_into(q, theta, geometry, origin_x, origin_y, angles, end_x, end_y)
    fx = fy = 0.0
    for t in range(n):
        w = geometry.tip_weight[t]
        if w != 0.0:
            fx += w * end_x[t]
            fy += w * end_y[t]
    for k in range(n):
        # descendant[k][t]: the weight of tip t when its link descends from joint k (k included), else 0
        weights = geometry.descendant[k]
        if geometry.revolute[k]:
            sx = sy = 0.0
            for t in range(n):
                w = weights[t]
                if w != 0.0:
                    sx += w * (end_x[t] - origin_x[k])
                    sy += w * (end_y[t] - origin_y[k])
            jx[k] = -sy  # S = [[0, -1], [1, 0]]
            jy[k] = sx
        else:
            weight = 0.0
            for t in range(n):
                weight += weights[t]
            jx[k] = weight * math.cos(angles[k])
            jy[k] = weight * math.sin(angles[k])
    return fx, fy


def tree_measure(q, theta: float, geometry, scratch) -> tuple[float, float, float]:
    """``(f_x, f_y, ||J^dagger||)`` of any joint tree, free of cancellation near a singularity.

    ``scratch``: seven rows of ``n`` numbers (see :func:`tree_jacobian_into`).
    """
    jx, jy = scratch[5], scratch[6]
    fx, fy = tree_jacobian_into(q, theta, geometry, jx, jy, scratch)
    gram_xx, gram_xy, gram_yy, det = gram_of(jx, jy)
    return fx, fy, jpinv_norm_from_gram(gram_xx, gram_xy, gram_yy, det)


def measure(q, theta: float, geometry, scratch) -> tuple[float, float, float]:
    """``(f_x, f_y, ||J^dagger||)`` at ``(q, theta)``: the serial fast path where it is exact, else the tree.

    ``scratch``: seven rows of ``n`` numbers (see :func:`tree_jacobian_into`).
    """
    if geometry.serial:
        fx, fy, norm, exact = chain_measure(q, theta, geometry.revolute, geometry.length)
        if exact:
            return fx, fy, norm
    return tree_measure(q, theta, geometry, scratch)


def joint_parents(joints) -> tuple[int, ...]:
    """Per joint, the index of the joint it is mounted on: ``-1`` for the first, else its ``parent``.

    ``joints`` are :class:`~mobman.envs.robot.Joint` (anything with a
    ``parent``); a ``parent`` of ``None`` is the previous joint, a serial chain.
    """
    return tuple(-1 if i == 0 else (i - 1 if joint.parent is None else joint.parent) for i, joint in enumerate(joints))


class KinematicGeometry(NamedTuple):
    """The joint tree of one robot as plain sequences (tuples, or arrays: :meth:`arrays`), what the kernels read.

    Attributes
    ----------
    revolute, length:
        Per joint: revolute (else prismatic), link length [m].
    parent:
        Per joint: the index of its parent joint, ``-1`` for the first.
    has_mount, mount_x, mount_y:
        Per joint: whether it sits at a fixed point ``(mount_x, mount_y)`` of
        its parent's link frame [m], else at the end of the parent's link.
    tip_weight:
        Per joint: the weight of its link's end in the operational point.
    descendant:
        ``descendant[k][t]``: ``tip_weight[t]`` when joint ``t``'s link
        descends from joint ``k`` (``k`` itself included), else 0.
    serial:
        A serial chain whose operational point is the last link's end (the
        one-pass :func:`chain_measure` applies).
    """

    revolute: tuple | np.ndarray
    length: tuple | np.ndarray
    parent: tuple | np.ndarray
    has_mount: tuple | np.ndarray
    mount_x: tuple | np.ndarray
    mount_y: tuple | np.ndarray
    tip_weight: tuple | np.ndarray
    descendant: tuple | np.ndarray
    serial: bool

    @classmethod
    def of(cls, robot) -> KinematicGeometry:
        """The geometry of a :class:`~mobman.envs.robot.RobotDescription` (its ``joints`` and ``tips``)."""
        joints = robot.joints
        n = robot.n
        parent = joint_parents(joints)
        tip_weight = [0.0] * n
        for index, weight in robot.tips:
            tip_weight[index] += weight
        descendant = []
        for k in range(n):
            row = [0.0] * n
            for t in range(n):
                node = t
                while node != -1 and node != k:
                    node = parent[node]
                if node == k:
                    row[t] = tip_weight[t]
            descendant.append(tuple(row))
        has_mount = tuple(j.mount is not None for j in joints)
        return cls(
            revolute=tuple(j.is_revolute for j in joints),
            length=tuple(float(j.length) for j in joints),
            parent=parent,
            has_mount=has_mount,
            mount_x=tuple(0.0 if j.mount is None else float(j.mount[0]) for j in joints),
            mount_y=tuple(0.0 if j.mount is None else float(j.mount[1]) for j in joints),
            tip_weight=tuple(tip_weight),
            descendant=tuple(descendant),
            serial=all(p == i - 1 for i, p in enumerate(parent))
            and not any(has_mount)
            and robot.tips == ((n - 1, 1.0),),
        )

    def arrays(self) -> KinematicGeometry:
        """The same geometry as numpy arrays (one compiled signature for every robot)."""
        return KinematicGeometry(
            np.array(self.revolute, dtype=np.bool_),
            np.array(self.length, dtype=np.float64),
            np.array(self.parent, dtype=np.int64),
            np.array(self.has_mount, dtype=np.bool_),
            np.array(self.mount_x, dtype=np.float64),
            np.array(self.mount_y, dtype=np.float64),
            np.array(self.tip_weight, dtype=np.float64),
            np.array(self.descendant, dtype=np.float64).reshape(len(self.length), len(self.length)),
            bool(self.serial),
        )


class Kinematics:
    """Forward kinematics and Jacobian of one :class:`~mobman.envs.robot.RobotDescription`.

    Parameters
    ----------
    robot:
        The validated description (its ``joints``, ``tips`` and
        ``axle_offset``); its joint tree is compiled once here into a
        :class:`KinematicGeometry`.
    """

    def __init__(self, robot) -> None:
        self.robot = robot
        self.n = robot.n
        self.geometry = KinematicGeometry.of(robot)
        self._revolute = self.geometry.revolute
        self._length = self.geometry.length
        self._serial_single_tip = self.geometry.serial
        # the kernels' working rows (seven of n numbers), so a call allocates nothing
        self._scratch = [[0.0] * self.n for _ in range(7)]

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
        n = self.n
        q = [float(v) for v in q]
        origin_x, origin_y, angles, end_x, end_y = ([0.0] * n for _ in range(5))
        frames_into(q, float(theta), self.geometry, origin_x, origin_y, angles, end_x, end_y)
        return list(zip(origin_x, origin_y)), angles, list(zip(end_x, end_y))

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
        jx = [0.0] * self.n
        jy = [0.0] * self.n
        fx, fy = tree_jacobian_into(q, theta, self.geometry, jx, jy, self._scratch)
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
        return measure(q, theta, self.geometry, self._scratch)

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
        return joint_position(x, y, theta, self.robot.axle_offset)


def _state(fx: float, fy: float, jx: list[float], jy: list[float]) -> KinematicState:
    gram_xx, gram_xy, gram_yy, det = gram_of(jx, jy)
    return KinematicState(fx, fy, tuple(jx), tuple(jy), gram_xx, gram_xy, gram_yy, det)
