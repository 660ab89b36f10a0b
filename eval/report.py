"""``report.md`` and a self-contained ``report.html`` of a results folder.

Contents, in order:

1. the run: env, env kwargs, suite, policies, commands and package versions;
2. the comparison table (mean and 95% interval of the headline metrics, the
   success rate with its Wilson interval), for path-following envs a table of
   the path metrics, and the paired differences against the reference policy;
3. the trajectory in the plane at several instants for one episode per
   policy, like the paper's Fig. 7 (robot in black at the final instant, grey
   at earlier ones, end-effector path, set-point);
4. ``sigma(t)`` and ``||J^dagger||(t)`` of the same episode, like Fig. 8;
4a. for path-following envs: the path with the end-effector and platform
   traces, the steps where the path parameter was held drawn as thick orange
   segments of the end-effector trace, and the tracking error and path
   progress against time with the held intervals shaded;
5. the distribution of every metric per policy;
6. success against the initial distance (binned, Wilson intervals);
7. a short GIF of one episode per policy from the env's ``rgb_array`` frames
   (see below);
8. the full table: every metric's aggregate per policy.

A results folder is data, never code: :func:`write_report` builds no policy
and no env from it, so a crafted ``run.json`` (a ``factory`` policy, an env
id) runs nothing.  The figures need only the stored traces and the robot and
thresholds that :func:`plot_setting` resolves from mobman's own presets.
Animations replay policies, so they are made only from a :class:`Replay` that
the caller takes from its command line (``mobman-eval run``); without one the
report reuses the GIFs an earlier run wrote into ``DIR/figures``.

PNGs and GIFs go to ``DIR/figures``; ``report.md`` links them and
``report.html`` embeds them as base64 data URIs, so the HTML file alone is the
whole report.  Its tables sit in boxes that scroll sideways when they are
wider than the page, so the page itself never does.  Drawing uses
matplotlib's Agg canvas directly (no global backend is set) and the shared
kinematic model for the arm.
"""

from __future__ import annotations

import base64
import html
import inspect
import io
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mobman.eval.metrics import PATH_METRICS
from mobman.eval.records import trace_arrays
from mobman.eval.storage import atomic_write_bytes, atomic_write_text, exclusive_lock, read_json
from mobman.eval.summary import episode_table, write_summary

FIGURES_DIR = "figures"
#: Groups of the headline comparison, one table each so that every table fits a page: (title, metrics).
HEADLINE_GROUPS = (
    ("Outcome", ("time_to_goal", "final_error", "path_ratio")),
    ("Singularity", ("max_jpinv", "max_jpinv_task_space", "share_jpinv_above_rho")),
    ("Constraints", ("min_margin", "share_margin_below_epsilon", "cost")),
    ("Effort and smoothness", ("max_u_ratio", "lipschitz", "total_variation", "max_action_change")),
    ("Modes and compute time", ("switches", "illegal_switches", "max_hold_drift_m", "us_per_action")),
)
#: Metrics of the headline comparison, in table order.
HEADLINE = tuple(name for _, names in HEADLINE_GROUPS for name in names)
#: Readable names with units of the metrics of :mod:`mobman.eval.metrics`; ``{margin}`` is the unit of
#: ``d(q, F^c)`` (see :func:`metric_label`).
METRIC_LABELS = {
    "success": "success rate",
    "time_to_goal": "time to goal [s]",
    "final_error": "final error ||p_e - p*|| [m]",
    "initial_distance": "initial distance ||p_e(0) - p*|| [m]",
    "path_ratio": "path ratio (EE path / distance gained)",
    "rms_tracking_error": "RMS tracking error [m]",
    "max_tracking_error": "max tracking error [m]",
    "share_path_held": "share of steps with the path held",
    "time_to_complete": "time to complete the path [s]",
    "final_path_progress": "final path progress s / L",
    "max_jpinv": "max ||J†|| [1/m]",
    "max_jpinv_task_space": "max ||J†|| under task-space control [1/m]",
    "share_jpinv_above_rho": "share of steps with ||J†|| > ρ",
    "min_margin": "min d(q, F^c) [{margin}]",
    "share_margin_below_epsilon": "share of steps with d(q, F^c) < ε",
    "share_margin_negative": "share of steps with d(q, F^c) < 0",
    "cost": "cost [steps]",
    "max_u_ratio": "max |u| / U",
    "saturation_share": "share of steps with a clipped action",
    "lipschitz": "max |Δu| / (U dt) [1/s]",
    "total_variation": "total variation Σ |Δu| / U",
    "max_action_change": "max |Δa| per step (normalised)",
    "switches": "mode switches",
    "illegal_switches": "illegal mode switches",
    "max_hold_drift_m": "max p_e drift in one m interval [m]",
    "max_hold_drift_p": "max p_e drift in one p interval [m]",
    "us_per_action": "predict time [µs]",
    "steps": "steps",
    "episode_time": "episode time [s]",
    "truncated": "truncated (rate)",
    "physics_error": "physics error (rate)",
}
#: Colour of the steps where the path parameter was held.
HELD_COLOR = "#ff7f0e"
#: Vertical position of each mode in the sigma(t) plot.
MODE_LEVEL = {"p": 0, "m": 1, "t": 2, "e": 3}
#: Frames of one animation at most (the episode is subsampled to fit).
ANIMATION_FRAMES = 60
#: Frame rate of the animations [1/s].
ANIMATION_FPS = 12
COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


# ----------------------------------------------------------------- document
class Document:
    """Blocks rendered both as Markdown and as HTML."""

    def __init__(self) -> None:
        self.blocks: list[tuple[str, Any]] = []

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("heading", (level, text)))

    def paragraph(self, text: str) -> None:
        self.blocks.append(("paragraph", text))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]], caption: str | None = None) -> None:
        """A table with an optional caption (a bold line above it in Markdown, ``<caption>`` in HTML)."""
        self.blocks.append(("table", (list(header), [list(r) for r in rows], caption)))

    def image(self, path: Path, caption: str, mime: str = "image/png") -> None:
        self.blocks.append(("image", (path, caption, mime)))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def markdown(self, base: Path) -> str:
        """The document as Markdown; text that stored data put in it cannot open raw HTML or leave its block."""
        out: list[str] = []
        for kind, value in self.blocks:
            if kind == "heading":
                out.append("#" * value[0] + " " + _markdown_text(value[1]))
            elif kind == "paragraph":
                out.append(_markdown_text(value))
            elif kind == "code":
                longest = max((len(run) for run in re.findall(r"`+", value)), default=0)
                fence = "`" * max(3, longest + 1)
                out.append(f"{fence}\n{value}\n{fence}")
            elif kind == "table":
                header, rows, caption = value
                if caption:
                    out.append(f"**{_markdown_text(caption)}**\n")
                out.append("| " + " | ".join(_markdown_cell(h) for h in header) + " |")
                out.append("| " + " | ".join("---" for _ in header) + " |")
                out.extend("| " + " | ".join(_markdown_cell(c) for c in row) + " |" for row in rows)
            else:
                path, caption, _ = value
                caption = _markdown_text(caption)
                out.append(f"![{caption}]({os.path.relpath(path, base).replace(os.sep, '/')})\n\n*{caption}*")
            out.append("")
        return "\n".join(out)

    def html(self, title: str) -> str:
        out = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{html.escape(title)}</title>",
            f"<style>{_STYLE}</style></head><body>",
        ]
        for kind, value in self.blocks:
            if kind == "heading":
                out.append(f"<h{value[0]}>{html.escape(value[1])}</h{value[0]}>")
            elif kind == "paragraph":
                out.append(f"<p>{_inline_html(value)}</p>")
            elif kind == "code":
                out.append(f"<pre>{html.escape(value)}</pre>")
            elif kind == "table":
                header, rows, caption = value
                out.append(f'<div class="{TABLE_BOX_CLASS}"><table>')
                if caption:
                    out.append(f"<caption>{_inline_html(caption)}</caption>")
                out.append("<tr>" + "".join(f"<th>{_inline_html(h)}</th>" for h in header) + "</tr>")
                out.extend("<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in row) + "</tr>" for row in rows)
                out.append("</table></div>")
            else:
                path, caption, mime = value
                data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
                out.append(
                    f'<figure><img src="data:{mime};base64,{data}" alt="{html.escape(caption)}">'
                    f"<figcaption>{html.escape(caption)}</figcaption></figure>"
                )
        out.append("</body></html>")
        return "\n".join(out)


#: Class of the box around each HTML table: it scrolls sideways when the table is wider than the page.
TABLE_BOX_CLASS = "table-box"
#: Style sheet of ``report.html``: the body is at most 1200 px wide, long words and inline code break rather
#: than widen the page, and a table wider than the body scrolls inside its own box.
_STYLE = (
    "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222;"
    "overflow-wrap:break-word}"
    f".{TABLE_BOX_CLASS}{{overflow-x:auto;max-width:100%;margin:1em 0}}"
    "table{border-collapse:collapse;font-size:0.85em}"
    "caption{text-align:left;font-weight:bold;padding:0 0 0.3em}"
    "th,td{border:1px solid #ccc;padding:3px 6px;text-align:right;white-space:nowrap}"
    "th{background:#f0f0f0;white-space:normal;min-width:6em;vertical-align:bottom}"
    "td:first-child,th:first-child{text-align:left}img{max-width:100%;height:auto}"
    "p code{overflow-wrap:anywhere}"
    "figure{margin:1em 0}figcaption{font-style:italic;color:#555}pre{background:#f6f6f6;padding:0.6em;"
    "overflow-x:auto;font-size:0.8em}"
)


def _markdown_text(text: str) -> str:
    """Text for one Markdown block: on one line, and no ``<`` that could open raw HTML (``<tag``, ``</``, ``<!``).

    Labels and kwargs come from a results folder; a renderer that passes raw
    HTML through must not meet a ``<script>`` there.  ``<`` before a space
    (``d < ε``) cannot open a tag and stays as it is.
    """
    return re.sub(r"<(?=[A-Za-z/!?])", "&lt;", text.replace("\r", " ").replace("\n", " "))


def _markdown_cell(text: str) -> str:
    """A Markdown table cell: :func:`_markdown_text` with ``|`` escaped (``||J†||`` would split the cell)."""
    return _markdown_text(text).replace("|", "\\|")


def _inline_html(text: str) -> str:
    escaped = html.escape(text)
    parts = escaped.split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


# ------------------------------------------------------------------ formats
def fmt(value: float, digits: int = 3) -> str:
    """A number for a table: ``-`` for nan, ``inf`` kept, 3 significant digits by default."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    value = float(value)
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if value != 0.0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
        return f"{value:.{digits - 1}e}"
    return f"{value:.{digits}g}"


def fmt_interval(entry: Mapping[str, Any], key: str = "mean") -> str:
    """``mean [low, high]`` of an aggregate entry."""
    if entry is None:
        return "-"
    centre = _number(entry.get(key))
    if math.isnan(centre):
        return "-"
    return f"{fmt(centre)} [{fmt(_number(entry.get('ci_low')))}, {fmt(_number(entry.get('ci_high')))}]"


def _number(value: Any) -> float:
    if value is None:
        return math.nan
    if isinstance(value, str):
        return float(value)
    return float(value)


def _unit_of(kinds: Sequence[str] | None, revolute: str, prismatic: str) -> str:
    """``revolute`` or ``prismatic`` when every joint is of that kind, both otherwise (or if unknown)."""
    found = set(kinds or ())
    if found == {"revolute"}:
        return revolute
    if found == {"prismatic"}:
        return prismatic
    return f"{revolute} or {prismatic}"


def metric_label(name: str, joint_kinds: Sequence[str] | None = None) -> str:
    """The readable name, with its unit, of a metric of :mod:`mobman.eval.metrics`.

    Parameters
    ----------
    name:
        Metric key, e.g. ``"min_margin"`` or ``"max_du_dt_q2"``.
    joint_kinds:
        ``Joint.kind`` of each arm joint (``"revolute"`` or ``"prismatic"``),
        which sets the units of ``d(q, F^c)`` and of the joint channels;
        ``None`` when the robot is unknown.

    Returns
    -------
    str
        The label; a key it does not know comes back unchanged, so no column goes unnamed.
    """
    kinds = list(joint_kinds) if joint_kinds is not None else None
    if name in METRIC_LABELS:
        return METRIC_LABELS[name].format(margin=_unit_of(kinds, "rad", "m"))
    for prefix, template in (("max_u_ratio_", "max |u_{c}| / U_{c}"), ("max_du_dt_", "max |du_{c}/dt| [{unit}]")):
        if name.startswith(prefix):
            channel = name[len(prefix) :]
            if channel == "v":
                unit = "m/s²"
            elif channel == "omega":
                unit = "rad/s²"
            elif channel.startswith("q") and channel[1:].isdigit():
                joint = int(channel[1:]) - 1
                known = kinds is not None and 0 <= joint < len(kinds)
                unit = _unit_of([kinds[joint]] if known else None, "rad/s²", "m/s²")
            else:
                return name
            return template.format(c=channel, unit=unit)
    for prefix, template in (("time_in_", "time in mode {m} [s]"), ("intervals_", "intervals of mode {m}")):
        if name.startswith(prefix):
            return template.format(m=name[len(prefix) :])
    return name


# ----------------------------------------------------------- stored setting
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
    for i, joint in enumerate(robot.joints):
        ox, oy = origins[i]
        ex, ey = ends[i]
        if i > 0:
            parent = i - 1 if joint.parent is None else joint.parent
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
        ax.set_yticklabels(sorted(MODE_LEVEL, key=MODE_LEVEL.get))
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
            ax.add_collection(
                LineCollection(segments, colors=HELD_COLOR, linewidths=width, capstyle="round", label=label, zorder=3)
            )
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


# ---------------------------------------------------------------- animation
@dataclass(frozen=True)
class Replay:
    """What the animations may replay: an env and policies the user named on a command line.

    Never built from a results folder, whose ``run.json`` is data that anyone
    could have written; :func:`write_report` replays only these.

    Attributes
    ----------
    env_id, env_kwargs:
        The env of the run, as given on the command line.
    policies:
        The :class:`~mobman.eval.policies.PolicySpec` recipes given on the
        command line (matched to the folder's policies by label).
    """

    env_id: str
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    policies: Sequence[Any] = ()


def record_animation(
    path: Path, env_id: str, env_kwargs: Mapping[str, Any], spec, condition, frames: int = ANIMATION_FRAMES
) -> Path:
    """Replay ``condition`` with the policy of ``spec`` and write a GIF of the env's ``rgb_array`` frames.

    This builds the env and the policy, so ``env_id``, ``env_kwargs`` and
    ``spec`` must come from the user's command line (a :class:`Replay`),
    never from a results folder.

    Raises
    ------
    ValueError
        If the env cannot render or the policy cannot be built.
    """
    import imageio.v3 as iio

    from mobman.eval.policies import build_policy, describer
    from mobman.eval.runner import make_env

    env = make_env(env_id, env_kwargs, render_mode="rgb_array")
    try:
        policy = build_policy(spec, env)
        describe = describer(policy)
        observation, _ = env.reset(seed=condition.seed, options=condition.reset_options())
        images = [env.render()]
        state, start = None, np.array([True])
        while True:
            action, state = policy.predict(observation, state=state, episode_start=start, deterministic=True)
            if describe is not None:
                describe(state)
            start = np.array([False])
            observation, _, terminated, truncated, _ = env.step(action)
            images.append(env.render())
            if terminated or truncated:
                break
    except ImportError as error:
        raise ValueError(f"the env cannot render rgb_array frames ({error})") from None
    finally:
        env.close()
    picks = instants(frames, len(images))
    clip = np.stack([np.asarray(images[k])[::2, ::2] for k in picks])
    buffer = io.BytesIO()
    iio.imwrite(buffer, clip, extension=".gif", duration=1000.0 / ANIMATION_FPS, loop=0)
    atomic_write_bytes(path, buffer.getvalue())
    return path


# ------------------------------------------------------------------- report
def _load_traces(out_dir: Path, state) -> dict[str, dict[str, Any]]:
    """The stored trace of episode 0 of each policy that has one, as arrays, with its set-point.

    Raises
    ------
    ValueError
        If a trace is not a regular file (reading a FIFO would block) or
        names an episode that is not in the suite.
    """
    from mobman.eval.runner import trace_path

    traces = {}
    for label, spec in state.policies.items():
        path = trace_path(out_dir, spec, 0)
        if path.exists() and not path.is_file():
            raise ValueError(f"{path} is not a regular file (a trace is a JSON file)")
        if path.exists():
            data = read_json(path)
            index = data.get("episode", 0)
            if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(state.suite):
                raise ValueError(f"{path} names episode {index!r}, not one of the suite's 0..{len(state.suite) - 1}")
            arrays = trace_arrays({k: v for k, v in data.items() if k not in ("policy", "episode")})
            arrays["goal"] = state.suite.conditions[index].goal
            arrays["episode"] = index
            traces[label] = arrays
    return traces


def _is_gif(path: Path) -> bool:
    """Whether ``path`` is a regular file that starts like a GIF (the only animations a report embeds).

    The regular-file test comes first: opening a FIFO put there would block.
    """
    try:
        if not path.is_file():
            return False
        with open(path, "rb") as handle:
            return handle.read(6) in (b"GIF87a", b"GIF89a")
    except OSError:
        return False


def _animations(doc: Document, figures_dir: Path, state, labels: Sequence[str], replay: Replay | None) -> list[Path]:
    """The Animations section: fresh GIFs of the :class:`Replay` policies, else those an earlier run wrote."""
    doc.heading("Animations")
    doc.paragraph(
        "Animations: made by `mobman-eval run` from the policies named on its command line, "
        "not by `mobman-eval report`, which builds no policy from a results folder."
    )
    fresh = {spec.label: spec for spec in replay.policies} if replay is not None else {}
    gifs = []
    for label in labels:
        spec = state.policies[label]
        gif = figures_dir / f"animation_{spec.slug}.gif"
        if label in fresh:
            try:
                record_animation(gif, replay.env_id, replay.env_kwargs, fresh[label], state.suite.conditions[0])
            except ValueError as error:
                doc.paragraph(f"No animation of {label}: {error}")
                continue
            caption = f"{label}, episode 0 (rgb_array frames, subsampled)"
        elif _is_gif(gif):
            caption = f"{label}, episode 0 (rgb_array frames, subsampled; written by an earlier mobman-eval run)"
        else:
            doc.paragraph(f"No animation of {label}: none in `{FIGURES_DIR}/` from an earlier `mobman-eval run`.")
            continue
        gifs.append(gif)
        doc.image(gif, caption, mime="image/gif")
    return gifs


# ------------------------------------------------------------------- report
def _trace_figures(
    doc: Document, figures_dir: Path, state, traces: Mapping[str, Mapping[str, Any]], setting: PlotSetting, path: bool
) -> list[Path]:
    """The Fig. 7 and Fig. 8 analogues and, for path following, the tracking figures, from stored traces."""
    robot, figures = setting.robot, []
    count = len(traces)
    figure = _figure(5.0 * min(count, 3), 4.6 * math.ceil(count / 3))
    for k, (label, trace) in enumerate(traces.items()):
        ax = figure.add_subplot(math.ceil(count / 3), min(count, 3), k + 1)
        plot_trajectory(ax, robot, trace, f"{label}, episode {trace['episode']}")
    figure.tight_layout()
    figures.append(_save(figure, figures_dir / "trajectories.png"))
    doc.heading("Trajectories (Fig. 7 analogue)")
    target = "path to follow (grey)" if path else "set-point (red x)"
    doc.image(
        figures[-1],
        "The robot at four instants (black: last, grey: earlier), end-effector path (blue), "
        f"platform path (green dashed), {target}.",
    )

    figure = _figure(6.0 * min(count, 2), 3.4 * math.ceil(count / 2))
    for k, (label, trace) in enumerate(traces.items()):
        ax = figure.add_subplot(math.ceil(count / 2), min(count, 2), k + 1)
        rho_prime = stored_rho_prime(state.policies[label])
        plot_modes_jpinv(ax, trace, setting.rho, rho_prime, f"{label}, episode {trace['episode']}")
    figure.tight_layout()
    figures.append(_save(figure, figures_dir / "modes_jpinv.png"))
    doc.heading("Mode and ||J†|| against time (Fig. 8 analogue)")
    doc.image(figures[-1], "sigma(t) (black steps, left axis; hybrid policies) and ||J†||(t) (blue, right axis).")

    path_traces = {label: trace for label, trace in traces.items() if "path" in trace and "path_rate" in trace}
    if not path_traces:
        return figures
    count = len(path_traces)
    rows, cols = math.ceil(count / 3), min(count, 3)
    figure = _figure(5.2 * cols, 4.8 * rows)
    for k, (label, trace) in enumerate(path_traces.items()):
        ax = figure.add_subplot(rows, cols, k + 1)
        held = float(np.mean(np.asarray(trace["path_rate"])[1:] == 0.0)) if len(trace["path_rate"]) > 1 else 0.0
        plot_path_tracking(ax, robot, trace, f"{label}, episode {trace['episode']} (held {held:.0%} of steps)")
    figure.tight_layout()
    figures.append(_save(figure, figures_dir / "path_tracking.png"))
    doc.heading("Path following: traces and held intervals")
    doc.image(
        figures[-1],
        "Path r(s) (grey), end-effector trace (blue), platform trace (green dashed), "
        "steps where the path parameter was held (thick orange on both traces, a dot "
        "where each held interval begins), robot at the last state (black).",
    )

    figure = _figure(6.0 * min(count, 2), 3.4 * math.ceil(count / 2))
    for k, (label, trace) in enumerate(path_traces.items()):
        ax = figure.add_subplot(math.ceil(count / 2), min(count, 2), k + 1)
        plot_tracking_against_time(ax, trace, setting.success_tolerance, f"{label}, episode {trace['episode']}")
    figure.tight_layout()
    figures.append(_save(figure, figures_dir / "path_tracking_time.png"))
    doc.image(
        figures[-1],
        "Tracking error (blue, left axis) and path progress s / L (black dotted, right "
        "axis) against time; shaded: intervals where the path parameter was held.",
    )
    return figures


def _group_tables(
    doc: Document,
    groups: Sequence[tuple[str, Sequence[str]]],
    lead: Sequence[str],
    cells: Mapping[str, Sequence[str]],
    values,
    joint_kinds: Sequence[str] | None,
) -> None:
    """One table per group of metrics, so that each fits a page.

    The first table starts with the ``lead`` columns (policy, then e.g. the
    episode count), the others with the first of them only: the policy.
    ``cells[label]`` are the lead cells of a policy's row and
    ``values(label, name)`` the cell of metric ``name``; a group without
    metrics is left out.
    """
    width = len(lead)
    for title, names in groups:
        if not names:
            continue
        header = list(lead[:width]) + [metric_label(name, joint_kinds) for name in names]
        rows = [list(first[:width]) + [values(label, name) for name in names] for label, first in cells.items()]
        doc.table(header, rows, caption=title)
        width = 1


def write_report(
    out_dir: str | os.PathLike,
    reference: str | None = None,
    animation: bool = True,
    replay: Replay | None = None,
) -> dict[str, Path]:
    """Refresh ``summary.json`` and write ``report.md``, ``report.html`` and the figures of a results folder.

    Only stored results are read: no policy and no env is built from the
    folder, so nothing it names (a ``factory`` policy, an env id) is imported
    or run.

    Parameters
    ----------
    out_dir:
        A results folder written by :func:`mobman.eval.runner.evaluate`.
    reference:
        Reference policy of the paired differences (default: the summary's).
    animation:
        Include the Animations section.
    replay:
        The env and policies the caller's user named (``mobman-eval run``):
        their GIFs are recorded afresh.  The other policies of the folder
        (all of them when ``None``) get the GIF an earlier run wrote into
        ``DIR/figures``, or a note that there is none.

    Returns
    -------
    dict
        ``{"markdown": path, "html": path, "figures": [paths]}``.
    """
    if not Path(out_dir).is_dir():
        raise ValueError(f"{out_dir} is not a results folder (there is no such folder)")
    with exclusive_lock(out_dir, "results folder"):
        return _write_report(out_dir, reference, animation, replay)


def _write_report(
    out_dir: str | os.PathLike, reference: str | None, animation: bool, replay: Replay | None
) -> dict[str, Path]:
    from mobman.eval.runner import RUN_FILE, completed, load_run

    out = Path(out_dir)
    state = load_run(out)
    summary = write_summary(out, reference=reference)
    lines = list(completed(out, state.suite).values())
    table = episode_table(lines)
    table = {label: table[label] for label in state.policies if label in table}
    if not table:
        raise ValueError(f"{out} holds no recorded episodes yet; run an evaluation into it first")
    try:
        setting, setting_error = plot_setting(state.env_id, state.env_kwargs), None
    except ValueError as error:
        setting, setting_error = None, str(error)
    joint_kinds = [joint.kind for joint in setting.robot.joints] if setting is not None else None
    figures_dir = out / FIGURES_DIR
    figures: list[Path] = []
    doc = Document()
    title = f"Evaluation of {', '.join(table)} on {state.env_id}"
    doc.heading(title, 1)
    doc.paragraph(
        f"Env `{state.env_id}` with kwargs `{state.env_kwargs}`; suite seed {state.suite.seed}, "
        f"{len(state.suite)} initial conditions (fingerprint `{state.suite.fingerprint}`). "
        f"Intervals are {summary['confidence']:.0%}: Wilson for rates, percentile bootstrap for means. "
        f"Reference of the paired differences: `{summary['reference']}`."
    )

    path_names = [name for name in PATH_METRICS if name in summary["metrics"]]
    # path_ratio is undefined for path following (nan), so it leaves the headline there
    groups = [
        (group, [name for name in names if not (path_names and name == "path_ratio")])
        for group, names in HEADLINE_GROUPS
    ]
    policies = summary["policies"]
    doc.heading("Comparison")
    doc.paragraph(
        "Each cell: mean over episodes [95% interval]; `-` where the metric is undefined (no modes, "
        "no success). One table per group of metrics; definitions: `mobman.eval.metrics`. "
        "Cost: steps with ||J†|| > ρ or d(q, F^c) < ε."
    )
    lead = {
        label: [label, str(entry["episodes"]), fmt_interval(entry["success_rate"], "value")]
        for label, entry in policies.items()
    }
    _group_tables(
        doc,
        groups,
        ["policy", "episodes", "success rate"],
        lead,
        lambda label, name: fmt_interval(policies[label]["aggregates"].get(name)),
        joint_kinds,
    )

    if path_names:
        doc.heading("Path following")
        rows = []
        for label, entry in policies.items():
            row = [label, fmt_interval(entry["success_rate"], "value")]
            row += [fmt_interval(entry["aggregates"].get(name)) for name in path_names]
            row.append(str(entry["aggregates"].get("time_to_complete", {}).get("n", "-")))
            rows.append(row)
        header = ["policy", "success rate"] + [metric_label(name, joint_kinds) for name in path_names]
        doc.table(header + ["episodes completed"], rows)
        doc.paragraph(
            "Tracking error `||p_e - r(s)||` [m] over the steps that advance the path parameter; "
            "path held: path rate 0; time to complete [s]: when the path "
            "parameter reaches the end (mean over the episodes that got there); success also asks for "
            "the end effector within the tolerance at the end."
        )

    paired = {
        label: entry["paired_vs_reference"] for label, entry in policies.items() if "paired_vs_reference" in entry
    }
    if paired:
        doc.heading(f"Paired differences against {summary['reference']}")
        doc.paragraph("Mean of (policy - reference) over the episodes both ran from the same initial condition.")
        outcome, *rest = groups
        paired_groups = [(outcome[0], ["success", *outcome[1]]), ("Path following", path_names), *rest]

        def difference(label: str, name: str) -> str:
            entry = paired[label].get(name)
            return "-" if entry is None else fmt_interval(entry, "mean_difference")

        _group_tables(doc, paired_groups, ["policy"], {label: [label] for label in paired}, difference, joint_kinds)

    traces = _load_traces(out, state)
    if traces and setting is None:
        doc.paragraph(f"No trajectory figures: {setting_error}.")
    elif traces:
        figures += _trace_figures(doc, figures_dir, state, traces, setting, bool(path_names))

    names = [n for n in summary["metrics"]]
    path = plot_distributions(figures_dir / "distributions.png", table, names)
    if path is not None:
        figures.append(path)
        doc.heading("Distributions of every metric")
        doc.image(path, "Box: quartiles and median over episodes; dots: episodes.")
    xlabel = "initial tracking error ||p_e(0) - r(0)|| [m]" if path_names else None
    path = plot_success_vs_distance(figures_dir / "success_vs_distance.png", table, xlabel=xlabel)
    if path is not None:
        figures.append(path)
        doc.heading("Success against initial distance")
        what = "tracking error" if path_names else "end-effector distance"
        doc.image(path, f"Success rate per bin of initial {what}, with Wilson 95% intervals.")

    if animation:
        figures += _animations(doc, figures_dir, state, list(table), replay)

    doc.heading("All metrics")
    header = ["metric", "key"] + list(table)
    rows = []
    for name in summary["metrics"]:
        row = [metric_label(name, joint_kinds), f"`{name}`"]
        for label in table:
            entry = policies[label]
            row.append(
                fmt_interval(entry["rates"][name], "value")
                if name in entry["rates"]
                else fmt_interval(entry["aggregates"].get(name))
            )
        rows.append(row)
    doc.table(header, rows)

    doc.heading("Commands and versions")
    run = read_json(out / RUN_FILE)
    for command in run.get("commands", []):
        versions = ", ".join(f"{k} {v}" for k, v in command.get("versions", {}).items() if v)
        doc.code(" ".join(command.get("argv", [])) + f"\n# {command.get('started', '')}; {versions}")

    markdown, page = out / "report.md", out / "report.html"
    atomic_write_text(markdown, doc.markdown(out))
    atomic_write_text(page, doc.html(title))
    return {"markdown": markdown, "html": page, "figures": figures}
