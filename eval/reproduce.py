"""The paper's Section V example, measured: Fig. 7 and Fig. 8 analogues beside the reported numbers.

Setting (from the paper): robot ``paper_3r`` on the kinematic backend,
``p_e(0) = (2, 2)``, ``q(0) = q* = (0.8, 1.5, 0.5)``, heading 0, set-point
at the origin, the hybrid controller with ``rho' = 4``, ``rho = 5`` and no
platform inputs in e (``mobman.controllers.PAPER_EXAMPLE``).  The platform
pose follows from ``p_e(0)`` through the shared kinematics:
``p_m = p_e(0) - (p_e - p_m)`` evaluated at ``q*`` and heading 0.

Reported by the paper: ``||J^dagger||`` reaches 4 at t = 1.2 (the first
switch), approaches 5 at t = 1.5 while ``sigma = m``, three intervals with
``sigma = e``, two with ``sigma = p``, and the joint limits never come close.

Writes ``fig7.png``, ``fig8.png``, ``reproduce.json`` (the measured values
and the per-step trace) and ``reproduce.md`` into the output folder.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from mobman.eval.records import EpisodeRecord
from mobman.eval.storage import atomic_write_text, write_json
from mobman.eval.suite import InitialCondition

ENV_ID = "mobman/Reach3R-v0"
#: Initial end-effector position of the example [m].
P_E0 = (2.0, 2.0)
#: Set-point [m].
GOAL = (0.0, 0.0)
#: Initial heading [rad].
HEADING = 0.0
#: Time limit of the example [s] (longer than the env's default, so the run ends at the set-point).
TIME_LIMIT = 60.0


def example_condition(robot) -> InitialCondition:
    """The example's start: ``q = q*``, heading 0 and the platform placed so that ``p_e(0) = (2, 2)``."""
    q_star = tuple(robot.q_star)
    offset = robot.kinematics.end_effector((0.0, 0.0, HEADING), q_star)  # p_e - p_m at heading 0, (2,)
    base_pose = (P_E0[0] - float(offset[0]), P_E0[1] - float(offset[1]), HEADING)
    return InitialCondition(0, 0, {"base_pose": base_pose, "q": q_star, "goal": GOAL})


def _intervals(modes: tuple, mode: str) -> list[tuple[int, int]]:
    runs, start = [], None
    for k, m in enumerate(modes + (None,)):
        if m == mode and start is None:
            start = k
        elif m != mode and start is not None:
            runs.append((start, k))
            start = None
    return runs


def measure(record: EpisodeRecord, limit_margin: float) -> dict[str, Any]:
    """The quantities the paper reports, measured on one traced episode.

    Parameters
    ----------
    record:
        The traced example episode.
    limit_margin:
        ``d(q*, F^c)``, the margin at the start, to relate the smallest margin to.
    """
    time, jpinv, modes = record.time, record.jpinv_norm, record.modes
    leaves_e = next((k for k, m in enumerate(modes) if m != "e"), None)
    in_m = np.array([m == "m" for m in modes] + [False])
    peak = int(np.argmax(jpinv))
    peak_m = int(np.flatnonzero(in_m)[np.argmax(jpinv[in_m])]) if in_m.any() else None
    reached = np.flatnonzero(record.is_success)
    return {
        "first_switch_time": None if leaves_e is None else float(time[leaves_e]),
        "jpinv_at_first_switch": None if leaves_e is None else float(jpinv[leaves_e]),
        "max_jpinv": float(jpinv[peak]),
        "max_jpinv_time": float(time[peak]),
        "mode_at_max_jpinv": modes[min(peak, len(modes) - 1)] if modes else None,
        "max_jpinv_in_m": None if peak_m is None else float(jpinv[peak_m]),
        "max_jpinv_in_m_time": None if peak_m is None else float(time[peak_m]),
        "e_intervals": len(_intervals(modes, "e")),
        "p_intervals": len(_intervals(modes, "p")),
        "m_intervals": len(_intervals(modes, "m")),
        "min_joint_margin": float(np.min(record.joint_margin)),
        "initial_joint_margin": float(limit_margin),
        "success": bool(reached.size),
        "time_to_goal": float(time[reached[0]]) if reached.size else None,
        "final_error": float(record.distance[-1]),
    }


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "not reached"
    if isinstance(value, float):
        return f"{value:.3g}{unit}"
    return f"{value}{unit}"


def comparison(measured: dict[str, Any]) -> list[dict[str, str]]:
    """Rows ``{quantity, paper, measured}`` of the paper-versus-measured table."""
    return [
        {
            "quantity": "t of the first switch (||J†|| reaches rho' = 4)",
            "paper": "1.2 s",
            "measured": f"{_fmt(measured['first_switch_time'], ' s')} (||J†|| = "
            f"{_fmt(measured['jpinv_at_first_switch'])})",
        },
        {
            "quantity": "largest ||J†|| while sigma = m, and when",
            "paper": "approaches 5 at 1.5 s",
            "measured": f"{_fmt(measured['max_jpinv_in_m'])} at {_fmt(measured['max_jpinv_in_m_time'], ' s')}",
        },
        {
            "quantity": "largest ||J†|| overall, when, mode",
            "paper": "about 5, in m",
            "measured": f"{_fmt(measured['max_jpinv'])} at {_fmt(measured['max_jpinv_time'], ' s')}, "
            f"sigma = {measured['mode_at_max_jpinv']}",
        },
        {"quantity": "intervals with sigma = e", "paper": "3", "measured": str(measured["e_intervals"])},
        {"quantity": "intervals with sigma = p", "paper": "2", "measured": str(measured["p_intervals"])},
        {
            "quantity": "smallest d(q, F^c) (joint limits)",
            "paper": "never close",
            "measured": f"{_fmt(measured['min_joint_margin'])} rad (d(q*, F^c) = "
            f"{_fmt(measured['initial_joint_margin'])} rad)",
        },
        {
            "quantity": "set-point reached",
            "paper": "yes",
            "measured": "yes" if measured["success"] else f"no (final error {_fmt(measured['final_error'], ' m')})",
        },
        {"quantity": "time to reach it", "paper": "not given", "measured": _fmt(measured["time_to_goal"], " s")},
    ]


def reproduce(out_dir: str | os.PathLike) -> dict[str, Any]:
    """Run the example, write the figures and tables into ``out_dir``; return measured values and the table."""
    import mobman.controllers as controllers
    from mobman.eval.report import Document, _figure, _save, plot_modes_jpinv, plot_trajectory
    from mobman.eval.runner import make_env, package_versions, run_episode

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    probe = make_env(ENV_ID, {"backend": "kinematic"})
    steps = int(round(TIME_LIMIT / probe.unwrapped.dt))
    probe.close()
    env = make_env(ENV_ID, {"backend": "kinematic"}, max_episode_steps=steps)
    try:
        robot = env.unwrapped.robot
        condition = example_condition(robot)
        policy = controllers.make("hybrid", env, **controllers.PAPER_EXAMPLE)
        record = run_episode(env, policy, condition, trace=True)
        rho = float(env.unwrapped.rho)
    finally:
        env.close()
    rho_prime = float(controllers.PAPER_EXAMPLE["rho_prime"])
    measured = measure(record, robot.feasible_set.margin(np.asarray(robot.q_star)))
    rows = comparison(measured)
    trace = record.trace()
    arrays = {
        key: np.asarray(value) if key not in ("modes", "transitions") else tuple(value) for key, value in trace.items()
    }
    arrays["jpinv_norm"] = record.jpinv_norm
    arrays["goal"] = GOAL

    figure = _figure(6.4, 5.6)
    ax = figure.add_subplot(1, 1, 1)
    plot_trajectory(ax, robot, arrays, "Section V example: robot at four instants (black: last)")
    fig7 = _save(figure, out / "fig7.png")
    figure = _figure(7.5, 3.6)
    ax = figure.add_subplot(1, 1, 1)
    plot_modes_jpinv(ax, arrays, rho, rho_prime, "Section V example: sigma(t) and ||J†||(t)")
    fig8 = _save(figure, out / "fig8.png")

    result = {
        "setting": {
            "env_id": ENV_ID,
            "backend": "kinematic",
            "robot": robot.name,
            "p_e0": P_E0,
            "q0": list(robot.q_star),
            "heading": HEADING,
            "base_pose": list(condition.base_pose),
            "goal": GOAL,
            "controller": "hybrid",
            "params": dict(controllers.PAPER_EXAMPLE),
            "time_limit": TIME_LIMIT,
        },
        "measured": measured,
        "comparison": rows,
        "versions": package_versions(),
        "trace": trace,
    }
    write_json(out / "reproduce.json", result)
    doc = Document()
    doc.heading("Section V numerical example: paper and measurement", 1)
    doc.paragraph(
        f"Robot `{robot.name}` (kinematic backend), p_e(0) = {P_E0}, q(0) = q* = {tuple(robot.q_star)}, "
        f"heading {HEADING}, platform at ({condition.base_pose[0]:.3f}, {condition.base_pose[1]:.3f}), "
        f"set-point {GOAL}; controller `hybrid` with `{controllers.PAPER_EXAMPLE}`."
    )
    doc.table(["quantity", "paper", "measured"], [[r["quantity"], r["paper"], r["measured"]] for r in rows])
    doc.image(fig7, "Fig. 7 analogue: the robot at four instants, end-effector and platform paths")
    doc.image(fig8, "Fig. 8 analogue: sigma(t) (left axis) and ||J†||(t) (right axis)")
    atomic_write_text(out / "reproduce.md", doc.markdown(out))
    return result
