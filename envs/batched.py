"""The model's kernels compiled with numba and looped over a batch of robots, for the vector env.

Nothing here restates a formula: the kernels are the plain functions of
:mod:`mobman.envs.kinematics`, :mod:`mobman.envs.kinematic_simulator`,
:mod:`mobman.envs.feasible_set`, :mod:`mobman.envs.observation` and
:mod:`mobman.envs.tasks` that the single env calls on Python floats.  They are
registered with :func:`numba.extending.register_jitable`, which leaves each
one a plain Python function and lets compiled code call it; the loops below
only walk the rows.

Robot parameters enter as arrays (:meth:`KinematicGeometry.arrays`), so one
compiled signature serves every robot.  Compiled code is cached on disk
(numba's ``cache=True``) keyed by :data:`KERNEL_DIGEST`, the SHA-256 of the
kernels' source files: an edited kernel is compiled afresh, never read stale.
:func:`compile_time` reports what the first use in a process costs.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import os
import time

import numba
import numpy as np
from numba.extending import register_jitable

from mobman.envs.feasible_set import box_margin
from mobman.envs.kinematic_simulator import advance, integrate_unicycle, limit_joint, place
from mobman.envs.kinematics import (
    chain_measure,
    frames_into,
    gram_eigenvalues,
    gram_of,
    joint_position,
    jpinv_norm_from_gram,
    measure,
    tree_jacobian_into,
    tree_measure,
)
from mobman.envs.observation import write_goal_features, write_observation, write_path_entries
from mobman.envs.robot import clip_scale, wrap_angle_scalar
from mobman.envs.tasks import goal_distance, is_success, path_task_reward, reach_task_reward, step_outcome

#: Every kernel compiled code may call (each stays a plain Python function).
KERNELS = (
    clip_scale,
    wrap_angle_scalar,
    integrate_unicycle,
    limit_joint,
    advance,
    place,
    box_margin,
    gram_eigenvalues,
    jpinv_norm_from_gram,
    joint_position,
    gram_of,
    chain_measure,
    frames_into,
    tree_jacobian_into,
    tree_measure,
    measure,
    write_observation,
    write_goal_features,
    write_path_entries,
    reach_task_reward,
    path_task_reward,
    goal_distance,
    is_success,
    step_outcome,
)


def source_digest(functions, *, files=(), extra: str = "") -> str:
    """SHA-256 of the source files of ``functions``, of ``files`` and of ``extra``: a key of compiled code.

    Whole files: reading them costs less than cutting each function's lines
    out (``inspect.getsource``), and an edit anywhere in them only means one
    more compile.
    """
    digest = hashlib.sha256()
    for path in sorted({inspect.getfile(function) for function in functions} | set(files)):
        with open(path, "rb") as source:
            digest.update(source.read())
    digest.update(extra.encode())
    return digest.hexdigest()


#: SHA-256 of the source files of the kernels and of this module: the key of the on-disk cache.
KERNEL_DIGEST = source_digest(KERNELS, files=(__file__,))

#: Kernels numba inlines into the row loops: called once or more a row, they would otherwise take the geometry
#: (eight arrays) and the step rule by value at every call.
INLINED = (measure, chain_measure, box_margin, joint_position, advance, step_outcome, write_observation)

for _kernel in KERNELS:
    register_jitable(inline="always")(_kernel) if _kernel in INLINED else register_jitable(_kernel)


def _cache_dir() -> str:
    # numba keys its cache by this file's path and time stamp only; a folder per digest keeps an
    # edited kernel (in another file) from being served stale
    base = os.environ.get("MOBMAN_NUMBA_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "mobman", "numba"
    )
    return os.path.join(base, KERNEL_DIGEST[:16])


if "NUMBA_CACHE_DIR" not in os.environ:
    numba.config.CACHE_DIR = _cache_dir()  # type: ignore[attr-defined]  # numba sets its config attributes at import

_jit = numba.njit(cache=True, nogil=True)


@_jit
def scale_rows(actions, bounds, out) -> int:
    """:func:`~mobman.envs.robot.clip_scale` of every entry into ``out``; the count of rows with a non-finite entry."""
    bad = 0
    for i in range(actions.shape[0]):
        finite = True
        for k in range(actions.shape[1]):
            value = actions[i, k]
            if not math.isfinite(value):
                finite = False
            out[i, k] = clip_scale(value, bounds[k])
        if not finite:
            bad += 1
    return bad


@_jit
def advance_rows(rows, pose, q, u, dt, stop_lower, stop_upper, revolute):
    """:func:`~mobman.envs.kinematic_simulator.advance` on every row where ``rows`` is true."""
    for i in range(pose.shape[0]):
        if rows[i]:
            advance(pose[i], q[i], u[i], dt, stop_lower, stop_upper, revolute)


@_jit
def place_rows(pose, q, stop_lower, stop_upper, revolute):
    """:func:`~mobman.envs.kinematic_simulator.place` on every row."""
    for i in range(pose.shape[0]):
        place(pose[i], q[i], stop_lower, stop_upper, revolute)


@_jit
def measure_rows(
    rows,
    pose,
    q,
    bound,
    measured_pose,
    measured_q,
    geometry,
    axle_offset,
    index,
    lower,
    upper,
    box,
    ee,
    jpinv,
    margin,
    inside,
):
    """Measure every row where ``rows`` is true and the platform is in the workspace ``|x|, |y| <= bound``.

    Such rows copy ``pose``, ``q`` into ``measured_pose``, ``measured_q`` and
    get their end effector, ``||J^dagger||`` and (for a box ``F``)
    ``d(q, F^c)``; ``inside`` says which rows did.
    """
    scratch = np.empty((7, q.shape[1]))
    for i in range(pose.shape[0]):
        x, y, theta = pose[i, 0], pose[i, 1], pose[i, 2]
        inside[i] = rows[i] and abs(x) <= bound and abs(y) <= bound
        if inside[i]:
            measured_pose[i, 0], measured_pose[i, 1], measured_pose[i, 2] = x, y, theta
            for k in range(q.shape[1]):
                measured_q[i, k] = q[i, k]
            fx, fy, norm = measure(q[i], theta, geometry, scratch)
            jx, jy = joint_position(x, y, theta, axle_offset)
            ee[i, 0] = jx + fx
            ee[i, 1] = jy + fy
            jpinv[i] = norm
            if box:
                margin[i] = box_margin(q[i], index, lower, upper)


@_jit
def jpinv_norm_rows(q, geometry, out):
    """``||J^dagger||`` of every row of ``q`` into ``out`` (:func:`~mobman.envs.kinematics.measure` at heading 0)."""
    scratch = np.empty((7, q.shape[1]))
    for i in range(q.shape[0]):
        out[i] = measure(q[i], 0.0, geometry, scratch)[2]


@_jit
def observe_rows(out, pose, q, ee, goal, jpinv, margin):
    """The flat observation of every row (:func:`~mobman.envs.observation.write_observation`) into ``out``."""
    for i in range(out.shape[0]):
        write_observation(
            out[i],
            pose[i, 0],
            pose[i, 1],
            pose[i, 2],
            q[i],
            ee[i, 0],
            ee[i, 1],
            goal[i, 0],
            goal[i, 1],
            jpinv[i],
            margin[i],
        )


@_jit
def goal_features_rows(out, at, pose, ee, goal):
    """The goal features (:func:`~mobman.envs.observation.write_goal_features`) of every row, from index ``at``."""
    for i in range(out.shape[0]):
        write_goal_features(out[i], at, pose[i, 2], ee[i, 0], ee[i, 1], goal[i, 0], goal[i, 1])


def append_goal_features(observations, n: int, path: bool = False) -> np.ndarray:
    """Flat observations written without the goal features, with them appended (``float32``).

    ``observations`` is one observation or a batch (rows) of the flat
    layout of ``n`` joints (``path``: with the path fields) that an env with
    ``goal_features=False`` writes.  The five entries are those of
    :func:`goal_features_rows`, computed from the observation's own heading,
    end effector and set-point: an env with ``goal_features=True`` writes the
    same numbers from its state, up to the ``float32`` rounding of the
    entries read here (about 1e-7 of a position, so 1e-6 of the direction to
    a set-point 0.1 m away).  This lets a model trained with the features act
    on the observations of an env without them.

    Raises
    ------
    ValueError
        If an observation is not of that layout's length.
    """
    from mobman.envs.observation import observation_layout

    layout = observation_layout(n, path)
    rows = np.asarray(observations, dtype=np.float32)
    if rows.ndim not in (1, 2) or rows.shape[-1] != layout.size:
        raise ValueError(
            f"observations of {n} joints{' with a path' if path else ''} without the goal features have "
            f"{layout.size} entries, got shape {rows.shape}"
        )
    batch = rows.reshape(-1, layout.size)
    out = np.zeros((len(batch), observation_layout(n, path, goal_features=True).size), dtype=np.float32)
    out[:, : layout.size] = batch
    heading = batch[:, layout["heading"]].astype(np.float64)
    pose = np.zeros((len(batch), 3))
    pose[:, 2] = np.arctan2(heading[:, 1], heading[:, 0])
    ee = batch[:, layout["ee_pos"]].astype(np.float64)
    goal = batch[:, layout["goal"]].astype(np.float64)
    goal_features_rows(out, layout.size, pose, ee, goal)
    return out if rows.ndim == 2 else out[0]


@_jit
def path_entries_rows(out, n, tangent_x, tangent_y, path_speed, progress):
    """The path-following entries of every row."""
    for i in range(out.shape[0]):
        write_path_entries(out[i], n, tangent_x[i], tangent_y[i], path_speed, progress[i])


@_jit
def outcome_rows(stepped, ee, goal, distance, jpinv, margin, advance, arc, length, dt, rule, elapsed, max_steps, time,
                 reward_task, reward_singularity, reward_constraint, reward, singular, close, success, terminated,
                 truncated):  # fmt: skip
    """:func:`~mobman.envs.tasks.step_outcome` of every stepped row, with its clock and its time limit.

    ``max_steps`` 0 means no limit; rows not stepped get zero rewards and false flags.
    """
    for i in range(stepped.shape[0]):
        if stepped[i]:
            d = goal_distance(ee[i, 0], ee[i, 1], goal[i, 0], goal[i, 1])
            outcome = step_outcome(rule, d, distance[i], jpinv[i], margin[i], advance[i], arc[i], length, dt)
            distance[i] = d
            reward_task[i], reward_singularity[i], reward_constraint[i], reward[i] = outcome[:4]
            singular[i], close[i], success[i], terminated[i] = outcome[4:]
            time[i] += dt
            elapsed[i] += 1
            truncated[i] = max_steps > 0 and elapsed[i] >= max_steps
        else:
            reward_task[i] = reward_singularity[i] = reward_constraint[i] = reward[i] = 0.0
            singular[i] = close[i] = success[i] = terminated[i] = truncated[i] = False


def compile_time() -> float:
    """Seconds the first call of every loop takes in this process (compiling, or reading numba's cache)."""
    from mobman.envs.kinematics import KinematicGeometry
    from mobman.envs.presets import paper_3r

    start = time.perf_counter()
    geometry = KinematicGeometry.of(paper_3r()).arrays()
    n = len(geometry.length)
    rows = np.ones(1, dtype=np.bool_)
    pose, q, u = np.zeros((1, 3)), np.zeros((1, n)), np.zeros((1, n + 2))
    scale_rows(u, np.ones(n + 2), u.copy())
    limits = np.full(n, math.inf)
    advance_rows(rows, pose, q, u, 0.05, -limits, limits, geometry.revolute)
    place_rows(pose, q, -limits, limits, geometry.revolute)
    ee, jpinv, margin, goal = np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros((1, 2))
    measure_rows(
        rows,
        pose,
        q,
        1.0e3,
        pose.copy(),
        q.copy(),
        geometry,
        0.1,
        np.arange(n),
        -limits,
        limits,
        True,
        ee,
        jpinv,
        margin,
        rows.copy(),
    )
    out = np.zeros((1, 17 + n), dtype=np.float32)
    observe_rows(out, pose, q, ee, goal, jpinv, margin)
    path_entries_rows(out, n, jpinv, jpinv, 1.0, jpinv)
    goal_features_rows(np.zeros((1, 22 + n), dtype=np.float32), 17 + n, pose, ee, goal)
    from mobman.envs.tasks import StepRule

    rule = StepRule(False, 0, 0.05, 1.0, 5.0, 0.1, 0.0, 0.0, True, False)
    flags = [np.zeros(1, dtype=np.bool_) for _ in range(5)]
    numbers = [np.zeros(1) for _ in range(4)]
    outcome_rows(rows, ee, goal, jpinv.copy(), jpinv, margin, margin, margin, 0.0, 0.05, rule, np.zeros(1, np.int64), 0,
                 margin.copy(), *numbers, *flags)  # fmt: skip
    return time.perf_counter() - start
