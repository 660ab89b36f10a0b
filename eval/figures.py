"""The report's figures, drawn from stored traces and episode tables alone.

* :func:`plot_trajectory` -- the robot at several instants, the end-effector
  and platform paths and the set-point (the paper's Fig. 7);
* :func:`plot_modes_jpinv` -- ``sigma(t)`` and ``||J^dagger||(t)`` (Fig. 8);
* :func:`plot_path_tracking`, :func:`plot_tracking_against_time` -- a
  path-following episode, with the steps where the path parameter was held;
* :func:`plot_trajectories`, :func:`plot_modes`, :func:`plot_path_traces`,
  :func:`plot_tracking_times` -- one panel of these per policy on a grid
  (:func:`panel_grid`);
* :func:`plot_distributions`, :func:`plot_success_vs_distance` -- every
  metric per policy, and success against the initial distance.

What they draw besides the traces (the robot and the env's thresholds) is a
:class:`PlotSetting`, resolved by :func:`plot_setting` from mobman's own
presets without building the env.  Drawing uses matplotlib's Agg canvas
directly (no global backend is set) and the shared kinematic model for the
arm.
"""

from __future__ import annotations

import inspect
import io
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mobman.eval.storage import atomic_write_bytes

#: Colour of the steps where the path parameter was held.
HELD_COLOR = "#ff7f0e"
#: Vertical position of each mode in the sigma(t) plot.
MODE_LEVEL = {"p": 0, "m": 1, "t": 2, "e": 3}
#: Colour of each policy, in the order of the tables.
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


@dataclass(frozen=True)
class PlotSetting:
    """What the figures draw besides the traces: the robot and the env's thresholds.

    Attributes
    ----------
    robot:
        The robot description of the env (a :mod:`mobman.envs.presets` preset).
    rho:
        Threshold on ``||J^dagger||`` of the env [1/m].
    success_tolerance:
        Distance under which the task counts as done [m].
    """

    robot: Any
    rho: float
    success_tolerance: float


def plot_setting(env_id: str, env_kwargs: Mapping[str, Any]) -> PlotSetting:
    """Resolve the robot and thresholds of a stored env configuration without building the env.

    A results folder is data: building its env would run whatever its env id
    names.  Here the id must be one of mobman's own registered ids, the robot
    a preset name, and ``rho`` and ``success_tolerance`` numbers; a value the
    kwargs do not set takes the env's default (read from the signature of
    :class:`~mobman.envs.MobileManipulatorEnv`, so there is one copy of it).

    Raises
    ------
    ValueError
        For an env id that is not mobman's, a robot that is not a preset name,
        or a threshold that is not a finite positive number, naming the value.
    """
    from mobman.envs import ENV_IDS, MobileManipulatorEnv, get_robot
    from mobman.envs.robot import check_number

    if env_id not in ENV_IDS:
        raise ValueError(f"env {env_id!r} is not one of mobman's env ids {sorted(ENV_IDS)}")
    kwargs = {**ENV_IDS[env_id][1], **dict(env_kwargs)}
    defaults = inspect.signature(MobileManipulatorEnv.__init__).parameters

    def value(name: str) -> Any:
        return kwargs.get(name, defaults[name].default)

    robot = value("robot")
    if not isinstance(robot, str):
        raise ValueError(f"stored env kwarg robot must be a preset name, got {robot!r}")
    return PlotSetting(
        get_robot(robot),
        check_number("rho", value("rho")),
        check_number("success_tolerance", value("success_tolerance")),
    )


def stored_rho_prime(spec) -> float | None:
    """``rho'`` of a stored hybrid-controller recipe (its parameter, else the default), ``None`` for others.

    Read from the recipe and :class:`~mobman.controllers.HybridParameters`
    alone: no policy is built from a results folder.

    Raises
    ------
    ValueError
        If the stored ``rho_prime`` is not a finite positive number.
    """
    if spec.kind != "controller" or not spec.source.startswith("hybrid"):
        return None
    from mobman.controllers import HybridParameters
    from mobman.envs.robot import check_number

    return check_number(f"rho_prime of policy {spec.label!r}", spec.params.get("rho_prime", HybridParameters.rho_prime))


# -------------------------------------------------------------------- plots
def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(figure)
    return figure


def _save(figure, path: Path) -> Path:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())
    return path


def draw_robot(ax, robot, base_pose: Sequence[float], q: Sequence[float], color: str, alpha: float = 1.0) -> None:
    """Draw platform (chassis rectangle, heading tick) and arm at one state on a matplotlib axis.

    Joint positions come from ``robot.kinematics.frames`` and
    ``joint_position``, the model every other part of the package uses.
    """
    x, y, theta = (float(v) for v in base_pose)
    c, s = math.cos(theta), math.sin(theta)
    half_length, half_width = 0.5 * robot.platform.length, 0.5 * robot.platform.width
    corners = [(-half_length, -half_width), (half_length, -half_width), (half_length, half_width)]
    corners.append((-half_length, half_width))
    xs = [x + c * a - s * b for a, b in corners] + [x + c * corners[0][0] - s * corners[0][1]]
    ys = [y + s * a + c * b for a, b in corners] + [y + s * corners[0][0] + c * corners[0][1]]
    ax.plot(xs, ys, color=color, alpha=alpha, lw=1.2)
    ax.plot([x, x + c * half_length], [y, y + s * half_length], color=color, alpha=alpha, lw=1.0)
    kinematics = robot.kinematics
    jx, jy = kinematics.joint_position(x, y, theta)
    origins, _, ends = kinematics.frames(q, theta)
    for i, parent in enumerate(kinematics.geometry.parent):
        ox, oy = origins[i]
        ex, ey = ends[i]
        if parent >= 0:
            px, py = ends[parent]
            if (px, py) != (ox, oy):
                ax.plot([jx + px, jx + ox], [jy + py, jy + oy], color=color, alpha=alpha, lw=1.0, ls=":")
        ax.plot([jx + ox, jx + ex], [jy + oy, jy + ey], color=color, alpha=alpha, lw=2.2, solid_capstyle="round")
        ax.plot([jx + ox], [jy + oy], "o", color=color, alpha=alpha, ms=3.5)
    ee = kinematics.end_effector((x, y, theta), q)
    ax.plot([ee[0]], [ee[1]], "s", color=color, alpha=alpha, ms=3.5)


def instants(count: int, states: int) -> list[int]:
    """``count`` state indices spread evenly over an episode of ``states`` states, the last one included."""
    if states <= 0:
        return []
    return sorted({int(round(v)) for v in np.linspace(0, states - 1, max(1, count))})


def plot_trajectory(ax, robot, trace: Mapping[str, Any], title: str, count: int = 4) -> None:
    """Fig. 7 analogue: the robot at ``count`` instants (grey earlier, black last), EE path and set-point."""
    pose, q, ee = trace["base_pose"], trace["q"], trace["ee_pos"]
    picks = instants(count, len(pose))
    for rank, k in enumerate(picks):
        last = rank == len(picks) - 1
        shade = "black" if last else str(0.45 + 0.4 * (1 - rank / max(1, len(picks) - 1)))
        draw_robot(ax, robot, pose[k], q[k], color=shade)
        ax.annotate(
            f"t={trace['time'][k]:.1f}",
            (pose[k][0], pose[k][1]),
            fontsize=7,
            color=shade,
            xytext=(4, -10),
            textcoords="offset points",
        )
    path = trace.get("path")
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], color="0.6", lw=3.0, alpha=0.5, solid_capstyle="round", label="path")
    ax.plot(ee[:, 0], ee[:, 1], color="#1f77b4", lw=1.0, label="end effector")
    ax.plot(pose[:, 0], pose[:, 1], color="#2ca02c", lw=0.8, ls="--", label="platform")
    goal = trace.get("goal")
    if goal is not None:
        ax.plot([goal[0]], [goal[1]], "x", color="#d62728", ms=9, mew=2, label="set-point")
    _finish_plane(ax, title)


def _finish_plane(ax, title: str) -> None:
    """Equal-aspect x-y axes in metres with a title, grid and legend (the trajectory plots)."""
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="best")


def plot_modes_jpinv(ax, trace: Mapping[str, Any], rho: float, rho_prime: float | None, title: str) -> None:
    """Fig. 8 analogue: ``sigma(t)`` (left axis, when reported) and ``||J^dagger||(t)`` (right axis)."""
    time = trace["time"]
    modes = trace["modes"]
    jpinv = np.minimum(trace["jpinv_norm"], 1e3)
    modal = any(m is not None for m in modes)
    right = ax.twinx() if modal else ax
    if modal:
        levels = [MODE_LEVEL.get(m, np.nan) if m is not None else np.nan for m in modes]
        ax.step(time[:-1], levels, where="post", color="black", lw=1.2, label="sigma")
        ax.set_yticks(sorted(MODE_LEVEL.values()))
        ax.set_yticklabels(sorted(MODE_LEVEL, key=MODE_LEVEL.__getitem__))
        ax.set_ylim(-0.5, 3.5)
        ax.set_ylabel("sigma")
    right.plot(time, jpinv, color="#1f77b4", lw=1.2, label="||J†||")
    right.axhline(rho, color="#d62728", lw=0.8, ls="--", label=f"rho = {rho:g}")
    if rho_prime is not None:
        right.axhline(rho_prime, color="#ff7f0e", lw=0.8, ls=":", label=f"rho' = {rho_prime:g}")
    top = float(np.nanmax(jpinv)) if jpinv.size else rho
    right.set_ylim(0, max(rho * 1.3, min(top * 1.05, 4 * rho)))
    right.set_ylabel("||J†|| [1/m]")
    ax.set_xlabel("t [s]")
    ax.set_title(title, fontsize=9)
    right.legend(fontsize=7, loc="upper right")


def held_steps(path_rate: np.ndarray) -> np.ndarray:
    """Indices ``k >= 1`` of the states reached by a step that held the path parameter (rate 0)."""
    rate = np.asarray(path_rate, dtype=float)
    return np.flatnonzero(rate[1:] == 0.0) + 1


def intervals(indices: np.ndarray) -> list[tuple[int, int]]:
    """Runs of consecutive integers as ``(first, last)`` pairs, e.g. ``[3, 4, 5, 9] -> [(3, 5), (9, 9)]``."""
    runs: list[tuple[int, int]] = []
    for k in (int(i) for i in indices):
        if runs and k == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], k)
        else:
            runs.append((k, k))
    return runs


def plot_path_tracking(ax, robot, trace: Mapping[str, Any], title: str) -> None:
    """The path, the end-effector and platform traces, and the steps where the path parameter was held.

    Held steps (path rate 0) are thick orange segments of the end-effector
    and platform traces, with a dot on the end-effector trace where each held
    interval begins; the robot is drawn at the last state.
    """
    from matplotlib.collections import LineCollection

    path, ee, pose = trace["path"], trace["ee_pos"], trace["base_pose"]
    ax.plot(path[:, 0], path[:, 1], color="0.55", lw=4.0, alpha=0.35, solid_capstyle="round", label="path r(s)")
    ax.plot([path[0, 0]], [path[0, 1]], ">", color="0.35", ms=7, label="path start")
    ax.plot([path[-1, 0]], [path[-1, 1]], "s", color="0.35", ms=6, mfc="none", mew=1.5, label="path end")
    ax.plot(pose[:, 0], pose[:, 1], color="#2ca02c", lw=0.9, ls="--", label="platform")
    ax.plot(ee[:, 0], ee[:, 1], color="#1f77b4", lw=1.0, label="end effector")
    held = held_steps(trace["path_rate"])
    if held.size:
        # while the reference is held the platform repositions (modes m and p): mark both traces
        for points, width, label in ((ee, 3.2, "path held (rate 0)"), (pose[:, :2], 2.6, None)):
            segments = np.stack((points[held - 1], points[held]), axis=1)  # (k, 2, 2)
            # matplotlib's stub asks for a sequence of segments; an array of them is what it documents and takes
            collection = LineCollection(
                segments,  # type: ignore[arg-type]
                colors=HELD_COLOR,
                linewidths=width,
                capstyle="round",
                label=label,
                zorder=3,
            )
            ax.add_collection(collection)
        starts = np.array([first for first, _ in intervals(held)]) - 1
        ax.plot(
            ee[starts, 0],
            ee[starts, 1],
            "o",
            color=HELD_COLOR,
            ms=5,
            mec="black",
            mew=0.6,
            zorder=4,
            label="hold begins",
        )
    draw_robot(ax, robot, pose[-1], trace["q"][-1], color="black", alpha=0.8)
    _finish_plane(ax, title)


def plot_tracking_against_time(ax, trace: Mapping[str, Any], tolerance: float, title: str) -> None:
    """Tracking error (left axis) and path progress (right axis) against time, held intervals shaded."""
    time = trace["time"]
    right = ax.twinx()
    for first, last in intervals(held_steps(trace["path_rate"])):
        # state k was reached by the step over [t_{k-1}, t_k)
        ax.axvspan(time[first - 1], time[last], color=HELD_COLOR, alpha=0.25, lw=0)
    ax.plot(time, trace["distance"], color="#1f77b4", lw=1.1, label="tracking error")
    ax.axhline(tolerance, color="#d62728", lw=0.8, ls="--", label=f"tolerance = {tolerance:g} m")
    right.plot(time, trace["path_progress"], color="black", lw=1.0, ls=":", label="progress s / L")
    right.set_ylim(-0.02, 1.05)
    right.set_ylabel("s / L")
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||p_e - r(s)|| [m]")
    ax.set_title(title, fontsize=9)
    handles = ax.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    from matplotlib.patches import Patch

    handles.append(Patch(color=HELD_COLOR, alpha=0.25, label="path held"))
    ax.legend(handles=handles, fontsize=7, loc="center right")


# ------------------------------------------------------------- panel grids
def panel_grid(
    path: Path,
    panels: Mapping[str, Any],
    draw: Callable[[Any, str, Any], None],
    columns: int,
    size: tuple[float, float],
) -> Path:
    """One panel per entry of ``panels``, at most ``columns`` a row, saved as a PNG at ``path``.

    ``draw(ax, label, value)`` draws the panel of each ``label: value``;
    ``size`` is one panel's ``(width, height)`` [in], and the figure has
    ``min(len(panels), columns)`` columns and as many rows as the panels need.
    """
    count = len(panels)
    rows, cols = math.ceil(count / columns), min(count, columns)
    figure = _figure(size[0] * cols, size[1] * rows)
    for k, (label, value) in enumerate(panels.items()):
        draw(figure.add_subplot(rows, cols, k + 1), label, value)
    figure.tight_layout()
    return _save(figure, path)


def _episode_title(label: str, trace: Mapping[str, Any]) -> str:
    return f"{label}, episode {trace['episode']}"


def plot_trajectories(path: Path, robot, traces: Mapping[str, Mapping[str, Any]]) -> Path:
    """:func:`plot_trajectory` of each policy's trace, three panels a row."""

    def draw(ax, label: str, trace: Mapping[str, Any]) -> None:
        plot_trajectory(ax, robot, trace, _episode_title(label, trace))

    return panel_grid(path, traces, draw, 3, (5.0, 4.6))


def plot_modes(
    path: Path, traces: Mapping[str, Mapping[str, Any]], rho: float, rho_primes: Mapping[str, float | None]
) -> Path:
    """:func:`plot_modes_jpinv` of each policy's trace (``rho_primes[label]``: its ``rho'``), two panels a row."""

    def draw(ax, label: str, trace: Mapping[str, Any]) -> None:
        plot_modes_jpinv(ax, trace, rho, rho_primes[label], _episode_title(label, trace))

    return panel_grid(path, traces, draw, 2, (6.0, 3.4))


def plot_path_traces(path: Path, robot, traces: Mapping[str, Mapping[str, Any]]) -> Path:
    """:func:`plot_path_tracking` of each policy's path-following trace, titled with its share of held steps."""

    def draw(ax, label: str, trace: Mapping[str, Any]) -> None:
        held = float(np.mean(np.asarray(trace["path_rate"])[1:] == 0.0)) if len(trace["path_rate"]) > 1 else 0.0
        plot_path_tracking(ax, robot, trace, f"{_episode_title(label, trace)} (held {held:.0%} of steps)")

    return panel_grid(path, traces, draw, 3, (5.2, 4.8))


def plot_tracking_times(path: Path, traces: Mapping[str, Mapping[str, Any]], tolerance: float) -> Path:
    """:func:`plot_tracking_against_time` of each policy's path-following trace, two panels a row."""

    def draw(ax, label: str, trace: Mapping[str, Any]) -> None:
        plot_tracking_against_time(ax, trace, tolerance, _episode_title(label, trace))

    return panel_grid(path, traces, draw, 2, (6.0, 3.4))


# ------------------------------------------------------------ metric figures
def plot_distributions(path: Path, table: Mapping[str, Mapping[str, np.ndarray]], names: Sequence[str]) -> Path | None:
    """One panel per metric: a box per policy with the episodes as jittered points."""
    labels = list(table)
    shown = []
    for name in names:
        columns = [np.asarray(table[label].get(name, np.array([])), dtype=float) for label in labels]
        finite = [c[np.isfinite(c)] for c in columns]
        if any(f.size for f in finite):
            shown.append((name, finite))
    if not shown:
        return None
    cols = 5
    rows = math.ceil(len(shown) / cols)
    figure = _figure(3.2 * cols, 2.4 * rows)
    rng = np.random.default_rng(0)
    for i, (name, finite) in enumerate(shown):
        ax = figure.add_subplot(rows, cols, i + 1)
        data = [f if f.size else np.array([np.nan]) for f in finite]
        ax.boxplot(data, showfliers=False, widths=0.5)
        for k, values in enumerate(finite):
            if values.size:
                jitter = rng.uniform(-0.18, 0.18, values.size)
                ax.plot(k + 1 + jitter, values, ".", ms=2, alpha=0.35, color=COLORS[k % len(COLORS)])
        ax.set_xticks(range(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=7, rotation=20)
        ax.set_title(name, fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
        positive = [f for f in finite if f.size]
        if name.startswith("max_jpinv") and positive and min(float(f.min()) for f in positive) > 0.0:
            ax.set_yscale("log")
    figure.tight_layout()
    return _save(figure, path)


def plot_success_vs_distance(
    path: Path, table: Mapping[str, Mapping[str, np.ndarray]], bins: int = 6, xlabel: str | None = None
) -> Path | None:
    """Success rate against the initial end-effector distance, binned, with Wilson intervals."""
    from mobman.eval.stats import wilson_interval

    distances = np.concatenate([np.asarray(c["initial_distance"]) for c in table.values() if "initial_distance" in c])
    distances = distances[np.isfinite(distances)]
    if distances.size == 0:
        return None
    edges = np.linspace(distances.min(), distances.max() + 1e-9, bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    figure = _figure(6.4, 3.6)
    ax = figure.add_subplot(1, 1, 1)
    width = (edges[1] - edges[0]) * 0.7 / max(1, len(table))
    for k, (label, columns) in enumerate(table.items()):
        d, success = np.asarray(columns["initial_distance"]), np.asarray(columns["success"]) > 0.5
        which = np.clip(np.digitize(d, edges) - 1, 0, bins - 1)
        rates, lows, highs, xs = [], [], [], []
        for b in range(bins):
            inside = which == b
            if inside.any():
                n, s = int(inside.sum()), int(success[inside].sum())
                low, high = wilson_interval(s, n)
                rates.append(s / n)
                lows.append(s / n - low)
                highs.append(high - s / n)
                xs.append(centres[b] + (k - (len(table) - 1) / 2) * width)
        ax.errorbar(
            xs, rates, yerr=[lows, highs], fmt="o-", ms=4, capsize=3, color=COLORS[k % len(COLORS)], label=label
        )
    ax.set_xlabel(xlabel or "initial distance ||p_e(0) - p*|| [m]")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.05, 1.05)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(figure, path)
