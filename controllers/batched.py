"""The controllers' kernels compiled with numba and looped over a batch of observations.

Nothing here restates a law: the kernels are the plain functions of
:mod:`mobman.controllers.base`, :mod:`mobman.controllers.laws`,
:mod:`mobman.controllers.parameters`, :mod:`mobman.controllers.baselines` and
:mod:`mobman.controllers.hybrid` that one env's ``predict`` calls on Python
floats.  They are registered with :func:`numba.extending.register_jitable`
(importing :mod:`mobman.envs.batched` registers the model's kernels they
call); the loops below only decode each observation row, run the row's law and
guards, and write its action and state.

One dispatch is compiled code's own: :func:`~mobman.controllers.laws.joint_margin`
receives the box ``(index, lower, upper)`` of ``F`` and returns
:func:`~mobman.envs.feasible_set.box_margin`, so the compiled path serves robots
whose ``F`` is a box (``FeasibleSet.box_only``); :func:`predict_rows` answers
``None`` for any other, and ``predict`` then takes the Python path.

Compiled code is cached on disk in a folder keyed by :data:`KERNEL_DIGEST`, the
SHA-256 of the source files of the controllers' kernels, this module and the model's
:data:`~mobman.envs.batched.KERNEL_DIGEST`: an edited kernel is compiled
afresh, never read stale.  :func:`compile_time` reports what the first use in
a process costs.
"""

from __future__ import annotations

import os
import time
import warnings
import weakref

import numba
import numpy as np
from numba.core.errors import NumbaIRAssumptionWarning
from numba.extending import overload, register_jitable

from mobman.controllers import base, baselines, hybrid, laws, parameters
from mobman.envs import batched as envs_batched
from mobman.envs.feasible_set import box_margin
from mobman.envs.observation import flat_layouts

#: Every controller kernel compiled code may call (each stays a plain Python function).
KERNELS = (
    base.bound_factor,
    base.scale_into,
    base.normalise_into,
    base.decode_row,
    laws.planar_norm,
    laws.frame_into,
    laws.body_offset_into,
    laws.body_offset_of,
    laws.end_effector_velocity,
    laws.tracking_velocity,
    laws.platform_velocity,
    laws.residual,
    laws.task_space_kernel,
    laws.resolved_rate_into,
    laws.held_inputs,
    parameters.transition_gain,
    parameters.residual_cap,
    baselines.adaptive_damping_squared,
    baselines.limit_gradient_into,
    baselines.joint_rates_into,
    baselines.resolved_rate_control,
    hybrid.offset_in_p_region,
    hybrid.distance_to_q_star,
    hybrid.hybrid_law_e,
    hybrid.bearing_rate_q1,
    hybrid.held_into,
    hybrid.hold_end_effector,
    hybrid.hybrid_law_m,
    hybrid.hybrid_law_p,
    hybrid.hybrid_law,
    hybrid.leave_e,
    hybrid.hybrid_guard,
    hybrid.hybrid_control,
)


#: SHA-256 of the controllers' kernels, this module and the model's kernels: the key of the on-disk cache.
KERNEL_DIGEST = envs_batched.source_digest(
    (*KERNELS, laws.joint_margin), files=(__file__,), extra=envs_batched.KERNEL_DIGEST
)

#: Kernels numba inlines into their callers: the per-row orchestration of the hybrid step, whose calls
#: would otherwise pass the laws and the geometry (over a hundred words) by value several times a row.
#: It takes a quarter off the batched hybrid at the cost of a longer first compile.
INLINED = (hybrid.hybrid_law_e, hybrid.hybrid_law, hybrid.leave_e, hybrid.hybrid_guard)

for _kernel in KERNELS:
    if _kernel in INLINED:
        register_jitable(inline="always")(_kernel)
    else:
        register_jitable(_kernel)

# inlining trips a pedantic check of numba's own IR (a variable "not in scope" after SSA renaming) that
# reports a warning and changes nothing; the tests compare every compiled row with the Python path
warnings.filterwarnings("ignore", category=NumbaIRAssumptionWarning, module=r".*controllers[./\\]batched")


@overload(laws.joint_margin)
def _joint_margin_of_a_box(q, feasible_set):
    def margin(q, feasible_set):
        return box_margin(q, feasible_set[0], feasible_set[1], feasible_set[2])

    return margin


def _cache_dir() -> str:
    # numba keys its cache by this file's path and time stamp only; a folder per digest keeps an
    # edited kernel (in another file) from being served stale
    base_dir = os.environ.get("MOBMAN_NUMBA_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "mobman", "numba"
    )
    return os.path.join(base_dir, "controllers-" + KERNEL_DIGEST[:16])


_jit = numba.njit(cache=True, nogil=True)
_model_cache_dir = numba.config.CACHE_DIR  # type: ignore[attr-defined]  # numba sets its config attributes at import
if "NUMBA_CACHE_DIR" not in os.environ:
    # read when each loop below is decorated
    numba.config.CACHE_DIR = _cache_dir()  # type: ignore[attr-defined]  # numba sets its config attributes at import


@_jit
def resolved_rate_rows(
    observations, goals, n, goal_conditioned, path, feedforward, fresh, state, geometry, controller_laws, actions
):
    """:func:`~mobman.controllers.baselines.resolved_rate_control` on every row, normalised into ``actions``."""
    count = len(controller_laws.bounds)
    work = np.empty((baselines.WORK_ROWS, n))
    q = np.empty(n)
    u = np.zeros(count)
    for i in range(observations.shape[0]):
        if fresh[i]:
            state[i, :] = 0.0
        x, y, theta, goal_x, goal_y, velocity_x, velocity_y = base.decode_row(
            observations[i], goals[i], n, goal_conditioned, path, q
        )
        baselines.resolved_rate_control(
            x, y, theta, q, (goal_x, goal_y), feedforward, (velocity_x, velocity_y), geometry, controller_laws, u, work
        )
        base.scale_into(u, count, controller_laws.bounds)
        base.normalise_into(actions[i], u, controller_laws.bounds)


@_jit
def hybrid_rows(
    observations,
    goals,
    n,
    goal_conditioned,
    path,
    feedforward,
    fresh,
    state,
    geometry,
    feasible_set,
    controller_laws,
    actions,
):
    """:func:`~mobman.controllers.hybrid.hybrid_control` on every row, state updated, normalised into ``actions``."""
    count = len(controller_laws.bounds)
    work = np.empty((hybrid.WORK_ROWS, n))
    inputs = np.empty((hybrid.INPUT_ROWS, count))
    q = np.empty(n)
    u = np.zeros(count)
    for i in range(observations.shape[0]):
        x, y, theta, goal_x, goal_y, velocity_x, velocity_y = base.decode_row(
            observations[i], goals[i], n, goal_conditioned, path, q
        )
        for k in range(count):
            u[k] = 0.0
        hybrid.hybrid_control(
            state[i], fresh[i], x, y, theta, q, (goal_x, goal_y), feedforward, (velocity_x, velocity_y),
            geometry, feasible_set, controller_laws, u, work, inputs,
        )  # fmt: skip
        base.scale_into(u, count, controller_laws.bounds)
        base.normalise_into(actions[i], u, controller_laws.bounds)


numba.config.CACHE_DIR = _model_cache_dir  # type: ignore[attr-defined]  # numba sets its config attributes at import


#: Per policy: its compiled loop and the arrays it reads, or ``()`` for the Python path (kept off the
#: policy, which stays as picklable as it was).
_ARGUMENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _arguments(policy) -> tuple | None:
    """The compiled loop and the arrays it reads for ``policy`` (built once), or ``None`` for the Python path."""
    cached = _ARGUMENTS.get(policy)
    if cached is not None:
        return cached or None
    arguments: tuple = ()
    kind = type(policy)
    geometry = policy.kinematics.geometry.arrays()
    if isinstance(policy, hybrid.HybridController) and kind.control is hybrid.HybridController.control:
        feasible_set = policy.feasible_set
        if feasible_set.box_only:
            box = (
                np.array(feasible_set.box_index, dtype=np.int64),
                np.array(feasible_set.box_lower, dtype=np.float64),
                np.array(feasible_set.box_upper, dtype=np.float64),
            )
            arguments = (hybrid_rows, (geometry, box, policy.laws.arrays()))
    elif (
        isinstance(policy, baselines.ResolvedRateController)
        and kind.control is baselines.ResolvedRateController.control
    ):
        arguments = (resolved_rate_rows, (geometry, policy.laws.arrays()))
    _ARGUMENTS[policy] = arguments
    return arguments or None


def predict_rows(policy, observations, goals, goal_conditioned: bool, state, fresh) -> np.ndarray | None:
    """Normalised actions of ``policy`` for every row, ``state`` updated in place; ``None`` where not compiled.

    Parameters
    ----------
    observations:
        ``(N, 14 + n)`` or ``(N, 17 + n)`` flat rows, or ``(N, 8 + n)`` goal-conditioned
        ``observation`` rows; float64, C-contiguous, finite.
    goals:
        ``(N, 2)`` ``desired_goal`` rows when ``goal_conditioned`` (else ignored).
    state:
        ``(N, STATE_SIZE)`` float64, C-contiguous.
    fresh:
        ``(N,)`` booleans: rows that start an episode.
    """
    arguments = _arguments(policy)
    if arguments is None:
        return None
    rows, extra = arguments
    n = policy.n
    path = not goal_conditioned and flat_layouts(n)[observations.shape[1]].path
    feedforward = policy.path_following and path
    if not goal_conditioned:
        goals = observations
    actions = np.empty((observations.shape[0], len(policy.bounds)), dtype=np.float32)
    rows(observations, goals, n, goal_conditioned, path, feedforward, fresh, state, *extra, actions)
    return actions


def compile_time() -> float:
    """Seconds the first batched ``predict`` of each compiled loop takes here (compiling, or reading the cache)."""
    import gymnasium as gym

    import mobman.controllers as controllers
    import mobman.envs  # noqa: F401

    start = time.perf_counter()
    env = gym.make("mobman/Reach3R-v0", backend="kinematic")
    observation, _ = env.reset(seed=0)
    batch = np.tile(observation, (base.BATCH_THRESHOLD, 1))
    for name in ("hybrid", "pinv"):
        controllers.make(name, env).predict(batch)
    return time.perf_counter() - start
