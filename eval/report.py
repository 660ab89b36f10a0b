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
   (replayed from the suite; skipped with a note if the env cannot render);
8. the full table: every metric's aggregate per policy.

PNGs and GIFs go to ``DIR/figures``; ``report.md`` links them and
``report.html`` embeds them as base64 data URIs, so the HTML file alone is the
whole report.  Drawing uses matplotlib's Agg canvas directly (no global
backend is set) and the shared kinematic model for the arm.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mobman.eval.metrics import PATH_METRICS
from mobman.eval.records import trace_arrays
from mobman.eval.storage import atomic_write_bytes, atomic_write_text, read_json
from mobman.eval.summary import episode_table, write_summary

FIGURES_DIR = "figures"
#: Metrics of the headline comparison table.
HEADLINE = (
    "time_to_goal",
    "final_error",
    "path_ratio",
    "max_jpinv",
    "max_jpinv_task_space",
    "share_jpinv_above_rho",
    "min_margin",
    "share_margin_below_epsilon",
    "cost",
    "max_u_ratio",
    "lipschitz",
    "total_variation",
    "switches",
    "illegal_switches",
    "us_per_action",
)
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

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def image(self, path: Path, caption: str, mime: str = "image/png") -> None:
        self.blocks.append(("image", (path, caption, mime)))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    def markdown(self, base: Path) -> str:
        out: list[str] = []
        for kind, value in self.blocks:
            if kind == "heading":
                out.append("#" * value[0] + " " + value[1])
            elif kind == "paragraph":
                out.append(value)
            elif kind == "code":
                out.append("```\n" + value + "\n```")
            elif kind == "table":
                header, rows = value
                out.append("| " + " | ".join(header) + " |")
                out.append("| " + " | ".join("---" for _ in header) + " |")
                out.extend("| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows)
            else:
                path, caption, _ = value
                out.append(f"![{caption}]({os.path.relpath(path, base).replace(os.sep, '/')})\n\n*{caption}*")
            out.append("")
        return "\n".join(out)

    def html(self, title: str) -> str:
        out = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{html.escape(title)}</title>",
            "<style>body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
            "table{border-collapse:collapse;font-size:0.85em;margin:1em 0}"
            "th,td{border:1px solid #ccc;padding:3px 6px;text-align:right}th{background:#f0f0f0}"
            "td:first-child,th:first-child{text-align:left}img{max-width:100%}"
            "figure{margin:1em 0}figcaption{font-style:italic;color:#555}pre{background:#f6f6f6;padding:0.6em;"
            "overflow-x:auto;font-size:0.8em}</style></head><body>",
        ]
        for kind, value in self.blocks:
            if kind == "heading":
                out.append(f"<h{value[0]}>{html.escape(value[1])}</h{value[0]}>")
            elif kind == "paragraph":
                out.append(f"<p>{_inline_html(value)}</p>")
            elif kind == "code":
                out.append(f"<pre>{html.escape(value)}</pre>")
            elif kind == "table":
                header, rows = value
                out.append("<table><tr>" + "".join(f"<th>{_inline_html(h)}</th>" for h in header) + "</tr>")
                out.extend("<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in row) + "</tr>" for row in rows)
                out.append("</table>")
            else:
                path, caption, mime = value
                data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
                out.append(
                    f'<figure><img src="data:{mime};base64,{data}" alt="{html.escape(caption)}">'
                    f"<figcaption>{html.escape(caption)}</figcaption></figure>"
                )
        out.append("</body></html>")
        return "\n".join(out)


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
def record_animation(
    path: Path, env_id: str, env_kwargs: Mapping[str, Any], spec, condition, frames: int = ANIMATION_FRAMES
) -> Path:
    """Replay ``condition`` with the policy of ``spec`` and write a GIF of the env's ``rgb_array`` frames.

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
    from mobman.eval.runner import trace_path

    traces = {}
    for label, spec in state.policies.items():
        path = trace_path(out_dir, spec, 0)
        if path.exists():
            data = read_json(path)
            index = int(data.get("episode", 0))
            arrays = trace_arrays({k: v for k, v in data.items() if k not in ("policy", "episode")})
            arrays["goal"] = state.suite.conditions[index].goal
            arrays["episode"] = index
            traces[label] = arrays
    return traces


def _rho_prime(env_id: str, env_kwargs: Mapping[str, Any], spec) -> float | None:
    if spec.kind != "controller" or not spec.source.startswith("hybrid"):
        return None
    from mobman.eval.policies import build_policy
    from mobman.eval.runner import make_env

    env = make_env(env_id, env_kwargs)
    try:
        policy = build_policy(spec, env)
    finally:
        env.close()
    parameters = getattr(policy, "params", None)
    value = getattr(parameters, "rho_prime", None)
    return float(value) if value is not None else None


def write_report(out_dir: str | os.PathLike, reference: str | None = None, animation: bool = True) -> dict[str, Path]:
    """Refresh ``summary.json`` and write ``report.md``, ``report.html`` and the figures of a results folder.

    Parameters
    ----------
    out_dir:
        A results folder written by :func:`mobman.eval.runner.evaluate`.
    reference:
        Reference policy of the paired differences (default: the summary's).
    animation:
        Replay one episode per policy to write GIFs.

    Returns
    -------
    dict
        ``{"markdown": path, "html": path, "figures": [paths]}``.
    """
    from mobman.eval.runner import RUN_FILE, completed, load_run

    out = Path(out_dir)
    state = load_run(out)
    summary = write_summary(out, reference=reference)
    lines = list(completed(out, state.suite).values())
    table = episode_table(lines)
    table = {label: table[label] for label in state.policies if label in table}
    if not table:
        raise ValueError(f"{out} holds no recorded episodes yet; run an evaluation into it first")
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
    headline = [name for name in HEADLINE if not (path_names and name == "path_ratio")]
    doc.heading("Comparison")
    header = ["policy", "episodes", "success rate"] + headline
    rows = []
    for label, entry in summary["policies"].items():
        rate = entry["success_rate"]
        row = [label, str(entry["episodes"]), fmt_interval(rate, "value")]
        row += [fmt_interval(entry["aggregates"].get(name)) for name in headline]
        rows.append(row)
    doc.table(header, rows)
    doc.paragraph(
        "Each cell: mean over episodes [95% interval]; `-` where the metric is undefined (no modes, "
        "no success). Definitions and units: `mobman.eval.metrics`."
    )

    if path_names:
        doc.heading("Path following")
        rows = []
        for label, entry in summary["policies"].items():
            row = [label, fmt_interval(entry["success_rate"], "value")]
            row += [fmt_interval(entry["aggregates"].get(name)) for name in path_names]
            row.append(str(entry["aggregates"].get("time_to_complete", {}).get("n", "-")))
            rows.append(row)
        doc.table(["policy", "success rate"] + path_names + ["episodes completed"], rows)
        doc.paragraph(
            "Tracking error `||p_e - r(s)||` [m] over the steps that advance the path parameter; "
            "`share_path_held`: share of steps with path rate 0; `time_to_complete` [s]: when the path "
            "parameter reaches the end (mean over the episodes that got there); success also asks for "
            "the end effector within the tolerance at the end."
        )

    paired = [
        (label, entry["paired_vs_reference"])
        for label, entry in summary["policies"].items()
        if "paired_vs_reference" in entry
    ]
    if paired:
        doc.heading(f"Paired differences against {summary['reference']}")
        names = ["success"] + path_names + headline
        rows = []
        for label, differences in paired:
            row = [label]
            for name in names:
                entry = differences.get(name)
                row.append("-" if entry is None else fmt_interval(entry, "mean_difference"))
            rows.append(row)
        doc.table(["policy"] + names, rows)
        doc.paragraph("Mean of (policy - reference) over the episodes both ran from the same initial condition.")

    traces = _load_traces(out, state)
    if traces:
        from mobman.eval.runner import make_env

        env = make_env(state.env_id, state.env_kwargs)
        robot, rho = env.unwrapped.robot, float(env.unwrapped.rho)
        tolerance = float(env.unwrapped.task.success_tolerance)
        env.close()
        count = len(traces)
        figure = _figure(5.0 * min(count, 3), 4.6 * math.ceil(count / 3))
        for k, (label, trace) in enumerate(traces.items()):
            ax = figure.add_subplot(math.ceil(count / 3), min(count, 3), k + 1)
            plot_trajectory(ax, robot, trace, f"{label}, episode {trace['episode']}")
        figure.tight_layout()
        figures.append(_save(figure, figures_dir / "trajectories.png"))
        doc.heading("Trajectories (Fig. 7 analogue)")
        target = "path to follow (grey)" if path_names else "set-point (red x)"
        doc.image(
            figures[-1],
            "The robot at four instants (black: last, grey: earlier), end-effector path (blue), "
            f"platform path (green dashed), {target}.",
        )

        figure = _figure(6.0 * min(count, 2), 3.4 * math.ceil(count / 2))
        for k, (label, trace) in enumerate(traces.items()):
            ax = figure.add_subplot(math.ceil(count / 2), min(count, 2), k + 1)
            rho_prime = _rho_prime(state.env_id, state.env_kwargs, state.policies[label])
            plot_modes_jpinv(ax, trace, rho, rho_prime, f"{label}, episode {trace['episode']}")
        figure.tight_layout()
        figures.append(_save(figure, figures_dir / "modes_jpinv.png"))
        doc.heading("Mode and ||J†|| against time (Fig. 8 analogue)")
        doc.image(figures[-1], "sigma(t) (black steps, left axis; hybrid policies) and ||J†||(t) (blue, right axis).")

        path_traces = {label: trace for label, trace in traces.items() if "path" in trace and "path_rate" in trace}
        if path_traces:
            count = len(path_traces)
            rows_, cols_ = math.ceil(count / 3), min(count, 3)
            figure = _figure(5.2 * cols_, 4.8 * rows_)
            for k, (label, trace) in enumerate(path_traces.items()):
                ax = figure.add_subplot(rows_, cols_, k + 1)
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
                plot_tracking_against_time(ax, trace, tolerance, f"{label}, episode {trace['episode']}")
            figure.tight_layout()
            figures.append(_save(figure, figures_dir / "path_tracking_time.png"))
            doc.image(
                figures[-1],
                "Tracking error (blue, left axis) and path progress s / L (black dotted, right "
                "axis) against time; shaded: intervals where the path parameter was held.",
            )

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
        doc.heading("Animations")
        for label, spec in state.policies.items():
            if label not in table:
                continue
            try:
                gif = record_animation(
                    figures_dir / f"animation_{spec.slug}.gif",
                    state.env_id,
                    state.env_kwargs,
                    spec,
                    state.suite.conditions[0],
                )
            except ValueError as error:
                doc.paragraph(f"No animation of {label}: {error}")
                continue
            figures.append(gif)
            doc.image(gif, f"{label}, episode 0 (rgb_array frames, subsampled)", mime="image/gif")

    doc.heading("All metrics")
    header = ["metric"] + list(table)
    rows = []
    for name in summary["metrics"]:
        row = [name]
        for label in table:
            entry = summary["policies"][label]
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
