"""The paper's Section V example, measured: Fig. 7 and Fig. 8 analogues beside the reported numbers.

Setting (from the paper): a 3R arm (``-2pi/3 <= q2, q3 <= 2pi/3``, ``q1``
free, ``q* = (0.8, 1.5, 0.5)``) on the kinematic backend,
``p_e(0) = (2, 2)``, ``q(0) = q*``, set-point at the origin, the hybrid
controller with ``rho' = 4``, ``rho = 5`` and no platform inputs in e
(``mobman.controllers.PAPER_EXAMPLE``).  The platform pose follows from
``p_e(0)`` through the shared kinematics: ``p_m = p_e(0) - (p_e - p_m)``
evaluated at ``q*`` and the initial heading.

Reported by the paper: ``||J^dagger||`` reaches 4 at t = 1.2 (the first
switch), approaches 5 at t = 1.5 while ``sigma = m``, three intervals with
``sigma = e``, two with ``sigma = p``, and the joint limits never come close.

What the paper leaves open -- the link lengths, the initial heading, the
gains of its e-law -- decides the sequence, so two examples run side by side:

* :data:`SEARCHED`, the reproduction: unequal link lengths, a heading and
  ``Delta tau^t = 0.1 s`` found by the random search recorded in
  :data:`SEARCH`, whose mode sequence is the paper's ``e m p m e m p m e``
  with the first switch near 1.2 s, when ``||J^dagger||`` reaches ``rho'``
  (the predictive guard fires a step early), and ``d(q, F^c)`` never below
  its value at ``q*``.  Its ``Delta tau^t`` is shorter than the default
  chosen for the rate bound of :mod:`mobman.controllers.hybrid`, so its
  actions change by up to ``1 / K = 0.5`` per step in t;
* :data:`EQUAL_LENGTH`, the ``paper_3r`` preset (0.5 m links), heading 0 and
  the default gains, kept for comparison.

"``||J^dagger||`` approaches 5 while ``sigma = m``" does not follow from an
m-law that drives ``q`` straight to ``q*``: m starts where ``||J^dagger||``
is about ``rho'`` and moves ``q`` back toward ``q*``, where it is
``||J^dagger(q*)||`` (below ``rho'``); it can only overshoot ``rho'`` by what
the ramp-down of ``e -> t -> m`` adds.  The report says so beside the
measured value.

Writes ``fig7.png``, ``fig8.png`` (the searched example),
``fig7_equal_length.png``, ``fig8_equal_length.png``, ``reproduce.json``
(the measured values of both and the per-step trace of the searched one) and
``reproduce.md`` into the output folder.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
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
#: Initial heading of the equal-length example [rad].
HEADING = 0.0
#: Time limit of the example [s] (longer than the env's default, so the run ends at the set-point).
TIME_LIMIT = 60.0


@dataclass(frozen=True)
class Example:
    """One run of the Section V setting: what the paper leaves open, fixed.

    Attributes
    ----------
    label:
        Short name used in file names and tables.
    link_lengths:
        Lengths of the three links [m]; ``None`` keeps the ``paper_3r`` preset's.
    heading:
        Initial heading ``theta(0)`` [rad].
    params:
        Hybrid-controller parameters on top of ``PAPER_EXAMPLE``.
    """

    label: str
    link_lengths: tuple[float, float, float] | None
    heading: float
    params: dict[str, Any] = field(default_factory=dict)

    def robot(self, base):
        """``base`` (the ``paper_3r`` preset) with this example's link lengths."""
        if self.link_lengths is None:
            return base
        joints = tuple(
            dataclasses.replace(joint, length=float(length)) for joint, length in zip(base.joints, self.link_lengths)
        )
        return dataclasses.replace(base, joints=joints, name="paper_3r_section_v")


#: How :data:`SEARCHED` was found (recorded so the choice can be re-derived).
SEARCH = (
    "random search over what the paper leaves open, default gains otherwise: first link lengths uniform in "
    "[0.3, 1] m and any heading (with the default Delta tau^t = 0.25 s the sequence e m p m e m p m e appeared "
    "only for headings near +-pi, with the first switch at 2.85 s or later, which the e-law's speed does not "
    "move: the cap near rho' sets it), then lengths in [0.4, 0.75] x [0.3, 0.65] x [0.3, 0.6] m, headings within "
    "0.85 rad of pi and Delta tau^t in {0.1, 0.15, 0.2} s, keeping starts whose first switch falls in "
    "[1.05, 1.35] s; the candidate (0.71, 0.37, 0.43) m, heading -2.91, Delta tau^t = 0.1 s gave the sequence, "
    "and shortening the first link to 0.70 m moved its first switch to 1.2 s"
)
#: The reproduction: lengths, heading and ``Delta tau^t`` from :data:`SEARCH`.
SEARCHED = Example("searched", (0.7, 0.37, 0.43), -2.91, {"delta_tau_t": 0.1})
#: Today's equal-length example: the ``paper_3r`` preset, heading 0, default gains.
EQUAL_LENGTH = Example("equal_length", None, HEADING, {})


def example_condition(robot, heading: float = HEADING) -> InitialCondition:
    """The example's start: ``q = q*``, the given heading and the platform placed so that ``p_e(0) = (2, 2)``."""
    q_star = tuple(robot.q_star)
    offset = robot.kinematics.end_effector((0.0, 0.0, heading), q_star)  # p_e - p_m at this heading, (2,)
    base_pose = (P_E0[0] - float(offset[0]), P_E0[1] - float(offset[1]), heading)
    return InitialCondition(0, 0, (("base_pose", base_pose), ("q", q_star), ("goal", GOAL)))


def _intervals(modes: tuple, mode: str) -> list[tuple[int, int]]:
    runs, start = [], None
    for k, m in enumerate(modes + (None,)):
        if m == mode and start is None:
            start = k
        elif m != mode and start is not None:
            runs.append((start, k))
            start = None
    return runs


def mode_sequence(modes, transitions) -> list[str]:
    """The modes visited, in order, without t.

    A mode passed through in no time (``p -> t -> m -> t -> e`` where the
    first step of m already meets guard (16)) is listed, as the switches it
    makes are.
    """
    sequence: list[str] = []
    previous = None
    for mode, transition in zip(modes, transitions):
        if mode == "t" and transition is not None:
            visited = transition if (mode, transition) != previous else ()
        else:
            visited = (mode,)
        for name in visited:
            if not sequence or sequence[-1] != name:
                sequence.append(name)
        previous = (mode, transition)
    return sequence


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
        "sequence": mode_sequence(modes, record.transitions),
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
    """Rows ``{quantity, paper, measured, matches}`` of the paper-versus-measured table.

    ``matches`` says whether the measurement matches the paper's statement:
    ``yes``, ``no``, or why it cannot (``not implied``).
    """
    first = measured["first_switch_time"]
    margin, initial = measured["min_joint_margin"], measured["initial_joint_margin"]
    return [
        {
            "quantity": "t of the first switch (||J†|| reaches rho' = 4)",
            "paper": "1.2 s",
            "measured": f"{_fmt(first, ' s')} (||J†|| = {_fmt(measured['jpinv_at_first_switch'])})",
            "matches": _yes(first is not None and abs(first - 1.2) <= 0.1 and measured["jpinv_at_first_switch"] >= 3.5),
        },
        {
            "quantity": "largest ||J†|| while sigma = m, and when",
            "paper": "approaches 5 at 1.5 s",
            "measured": f"{_fmt(measured['max_jpinv_in_m'])} at {_fmt(measured['max_jpinv_in_m_time'], ' s')}",
            "matches": "not implied: m drives q straight back to q*, where ||J†|| < rho'",
        },
        {
            "quantity": "largest ||J†|| overall, when, mode",
            "paper": "about 5, in m",
            "measured": f"{_fmt(measured['max_jpinv'])} at {_fmt(measured['max_jpinv_time'], ' s')}, "
            f"sigma = {measured['mode_at_max_jpinv']}",
            "matches": "not implied (as above)",
        },
        {
            "quantity": "intervals with sigma = e",
            "paper": "3",
            "measured": str(measured["e_intervals"]),
            "matches": _yes(measured["e_intervals"] == 3),
        },
        {
            "quantity": "intervals with sigma = p",
            "paper": "2",
            "measured": str(measured["p_intervals"]),
            "matches": _yes(measured["p_intervals"] == 2),
        },
        {
            "quantity": "mode sequence (t left out)",
            "paper": "e m p m e m p m e (Fig. 8)",
            "measured": " ".join(measured["sequence"]),
            "matches": _yes(measured["sequence"] == list("empmempme")),
        },
        {
            "quantity": "smallest d(q, F^c) (joint limits)",
            "paper": "never close",
            "measured": f"{_fmt(margin)} rad (d(q*, F^c) = {_fmt(initial)} rad)",
            "matches": _yes(margin >= 0.5 * initial),
        },
        {
            "quantity": "set-point reached",
            "paper": "yes",
            "measured": "yes" if measured["success"] else f"no (final error {_fmt(measured['final_error'], ' m')})",
            "matches": _yes(measured["success"]),
        },
        {
            "quantity": "time to reach it",
            "paper": "not given",
            "measured": _fmt(measured["time_to_goal"], " s"),
            "matches": "-",
        },
    ]


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


def run_example(example: Example) -> dict[str, Any]:
    """Run one example; returns ``setting``, ``measured``, ``comparison``, the traced record and the robot."""
    import mobman.controllers as controllers
    from mobman.envs.ids import make_env
    from mobman.envs.presets import paper_3r
    from mobman.eval.runner import run_episode

    robot = example.robot(paper_3r())
    probe = make_env(ENV_ID, {"backend": "kinematic", "robot": robot})
    steps = int(round(TIME_LIMIT / probe.unwrapped.dt))
    probe.close()
    env = make_env(ENV_ID, {"backend": "kinematic", "robot": robot}, max_episode_steps=steps)
    params = {**controllers.PAPER_EXAMPLE, **example.params}
    try:
        condition = example_condition(robot, example.heading)
        policy = controllers.make("hybrid", env, **params)
        record = run_episode(env, policy, condition, trace=True)
        rho = float(env.unwrapped.rho)
    finally:
        env.close()
    measured = measure(record, robot.feasible_set.margin(np.asarray(robot.q_star)))
    setting = {
        "env_id": ENV_ID,
        "backend": "kinematic",
        "robot": robot.name,
        "link_lengths": [joint.length for joint in robot.joints],
        "p_e0": P_E0,
        "q0": list(robot.q_star),
        "heading": example.heading,
        "base_pose": list(condition.get("base_pose")),
        "goal": GOAL,
        "controller": "hybrid",
        "params": params,
        "time_limit": TIME_LIMIT,
    }
    return {
        "setting": setting,
        "measured": measured,
        "comparison": comparison(measured),
        "record": record,
        "robot": robot,
        "rho": rho,
        "rho_prime": float(params["rho_prime"]),
    }


def _figures(run: dict[str, Any], out: Path, suffix: str, title: str) -> tuple[Path, Path]:
    from mobman.eval.figures import _figure, _save, plot_modes_jpinv, plot_trajectory

    record = run["record"]
    trace = record.trace()
    arrays = {
        key: np.asarray(value) if key not in ("modes", "transitions") else tuple(value) for key, value in trace.items()
    }
    arrays["jpinv_norm"] = record.jpinv_norm
    arrays["goal"] = GOAL
    figure = _figure(6.4, 5.6)
    ax = figure.add_subplot(1, 1, 1)
    plot_trajectory(ax, run["robot"], arrays, f"{title}: robot at four instants (black: last)")
    fig7 = _save(figure, out / f"fig7{suffix}.png")
    figure = _figure(7.5, 3.6)
    ax = figure.add_subplot(1, 1, 1)
    plot_modes_jpinv(ax, arrays, run["rho"], run["rho_prime"], f"{title}: sigma(t) and ||J†||(t)")
    fig8 = _save(figure, out / f"fig8{suffix}.png")
    return fig7, fig8


def reproduce(out_dir: str | os.PathLike) -> dict[str, Any]:
    """Run both examples, write the figures and tables into ``out_dir``; return measured values and the tables.

    The top-level ``setting``, ``measured``, ``comparison`` and ``trace`` are
    the searched example's; ``equal_length`` holds the other's (no trace).
    """
    from mobman.eval.document import Document
    from mobman.eval.machine import package_versions

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    searched, equal = run_example(SEARCHED), run_example(EQUAL_LENGTH)
    figures = {
        "searched": _figures(searched, out, "", "Section V, searched lengths and heading"),
        "equal_length": _figures(equal, out, "_equal_length", "Section V, equal lengths"),
    }
    result = {
        "setting": {**searched["setting"], "how_found": SEARCH},
        "measured": searched["measured"],
        "comparison": searched["comparison"],
        "equal_length": {key: equal[key] for key in ("setting", "measured", "comparison")},
        "versions": package_versions(),
        "trace": searched["record"].trace(),
    }
    write_json(out / "reproduce.json", result)
    doc = Document()
    doc.heading("Section V numerical example: paper and measurement", 1)
    doc.paragraph(
        "The paper gives neither the link lengths nor the initial heading nor the gains of its e-law, and they "
        "decide the mode sequence. Two runs of the same setting: the searched one, whose lengths, heading and "
        f"parameters were found by a search ({SEARCH}), and the equal-length preset with heading 0."
    )
    for key, run, label in (("searched", searched, "Searched"), ("equal_length", equal, "Equal lengths")):
        setting = run["setting"]
        doc.heading(label, 2)
        doc.paragraph(
            f"Robot `{setting['robot']}` (links {tuple(round(v, 3) for v in setting['link_lengths'])} m, kinematic "
            f"backend), p_e(0) = {P_E0}, q(0) = q* = {tuple(setting['q0'])}, heading {setting['heading']}, "
            f"platform at ({setting['base_pose'][0]:.3f}, {setting['base_pose'][1]:.3f}), set-point {GOAL}; "
            f"controller `hybrid` with `{setting['params']}`."
        )
        doc.table(
            ["quantity", "paper", "measured", "matches the paper"],
            [[r["quantity"], r["paper"], r["measured"], r["matches"]] for r in run["comparison"]],
        )
        fig7, fig8 = figures[key]
        doc.image(
            fig7, f"Fig. 7 analogue ({label.lower()}): the robot at four instants, end-effector and platform paths"
        )
        doc.image(fig8, f"Fig. 8 analogue ({label.lower()}): sigma(t) (left axis) and ||J†||(t) (right axis)")
    doc.paragraph(
        "||J†|| approaching 5 while sigma = m (the paper's Fig. 8) does not follow from an m-law that drives q "
        "straight to q*: m begins near ||J†|| = rho' and moves q back toward q*, where ||J†|| is below rho', so "
        "||J†|| falls in m; it exceeds rho' only by what the ramp-down of e -> t -> m adds."
    )
    atomic_write_text(out / "reproduce.md", doc.markdown(out))
    return result
