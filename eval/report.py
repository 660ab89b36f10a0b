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
whole report.  :func:`write_report` builds the document section by section;
the Markdown and HTML forms are :mod:`mobman.eval.document`'s, the figures
:mod:`mobman.eval.figures`' and the animations :mod:`mobman.eval.animation`'s.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from mobman.eval.animation import Replay, record_animation
from mobman.eval.document import TABLE_BOX_CLASS, Document
from mobman.eval.figures import (
    PlotSetting,
    plot_distributions,
    plot_modes,
    plot_path_traces,
    plot_setting,
    plot_success_vs_distance,
    plot_tracking_times,
    plot_trajectories,
    stored_rho_prime,
)
from mobman.eval.metrics import PATH_METRICS
from mobman.eval.records import trace_arrays
from mobman.eval.results import ResultsFolder
from mobman.eval.storage import atomic_write_text, read_json
from mobman.eval.summary import episode_table, write_summary

__all__ = [
    "FIGURES_DIR",
    "HEADLINE",
    "HEADLINE_GROUPS",
    "METRIC_LABELS",
    "TABLE_BOX_CLASS",
    "Document",
    "PlotSetting",
    "Replay",
    "ReportPaths",
    "fmt",
    "fmt_interval",
    "metric_label",
    "plot_setting",
    "stored_rho_prime",
    "write_report",
]

#: Folder of a results folder that holds the report's PNGs and GIFs.
FIGURES_DIR = "figures"


class ReportPaths(TypedDict):
    """The files :func:`write_report` wrote."""

    markdown: Path
    html: Path
    figures: list[Path]


#: Groups of the headline comparison, one table each so that every table fits a page: (title, metrics).
HEADLINE_GROUPS = (
    ("Outcome", ("time_to_goal", "final_error", "path_ratio")),
    ("Singularity", ("max_jpinv", "max_jpinv_task_space", "share_jpinv_above_rho")),
    ("Constraints", ("min_margin", "share_margin_negative", "share_margin_below_epsilon", "cost")),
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
                known = [kinds[joint]] if kinds is not None and 0 <= joint < len(kinds) else None
                unit = _unit_of(known, "rad/s²", "m/s²")
            else:
                return name
            return template.format(c=channel, unit=unit)
    for prefix, template in (("time_in_", "time in mode {m} [s]"), ("intervals_", "intervals of mode {m}")):
        if name.startswith(prefix):
            return template.format(m=name[len(prefix) :])
    return name


# ------------------------------------------------------------ stored files
def _load_traces(out_dir: Path, state) -> dict[str, dict[str, Any]]:
    """The stored trace of episode 0 of each policy that has one, as arrays, with its set-point.

    Raises
    ------
    ValueError
        If a trace is not a regular file (reading a FIFO would block) or
        names an episode that is not in the suite.
    """
    traces = {}
    folder = ResultsFolder(out_dir)
    for label, spec in state.policies.items():
        path = folder.trace_path(spec, 0)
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


# ----------------------------------------------------------------- sections
@dataclass(frozen=True)
class _Inputs:
    """What the sections of a report read: the folder, its run and summary, the episodes, the plot setting.

    ``setting`` is ``None`` when the stored env has none (``setting_error``
    says why); ``path_names`` are the path-following metrics of the summary
    (empty for a reaching env) and ``groups`` the headline groups without
    ``path_ratio`` where there are path metrics.
    """

    out: Path
    state: Any
    summary: Mapping[str, Any]
    table: Mapping[str, Mapping[str, np.ndarray]]
    setting: PlotSetting | None
    setting_error: str | None
    path_names: list[str]
    groups: list[tuple[str, list[str]]]

    @property
    def policies(self) -> Mapping[str, Any]:
        return self.summary["policies"]

    @property
    def joint_kinds(self) -> list[str] | None:
        return [joint.kind for joint in self.setting.robot.joints] if self.setting is not None else None

    @property
    def figures_dir(self) -> Path:
        return self.out / FIGURES_DIR

    @property
    def title(self) -> str:
        return f"Evaluation of {', '.join(self.table)} on {self.state.env_id}"


def _inputs(out: Path, reference: str | None) -> _Inputs:
    """Load the run, refresh ``summary.json`` and gather what the sections read.

    Raises
    ------
    ValueError
        If the folder holds no recorded episode.
    """
    folder = ResultsFolder(out)
    state = folder.load()
    summary = write_summary(out, reference=reference)
    lines = list(folder.completed(state.suite).values())
    table = episode_table(lines)
    table = {label: table[label] for label in state.policies if label in table}
    if not table:
        raise ValueError(f"{out} holds no recorded episodes yet; run an evaluation into it first")
    try:
        setting, setting_error = plot_setting(state.env_id, state.env_kwargs), None
    except ValueError as error:
        setting, setting_error = None, str(error)
    path_names = [name for name in PATH_METRICS if name in summary["metrics"]]
    # path_ratio is undefined for path following (nan), so it leaves the headline there
    groups = [
        (group, [name for name in names if not (path_names and name == "path_ratio")])
        for group, names in HEADLINE_GROUPS
    ]
    return _Inputs(out, state, summary, table, setting, setting_error, path_names, groups)


def _run_section(doc: Document, inputs: _Inputs) -> None:
    """The title and the run: env, kwargs, suite, intervals and the reference policy."""
    state, summary = inputs.state, inputs.summary
    doc.heading(inputs.title, 1)
    doc.paragraph(
        f"Env `{state.env_id}` with kwargs `{state.env_kwargs}`; suite seed {state.suite.seed}, "
        f"{len(state.suite)} initial conditions (fingerprint `{state.suite.fingerprint}`). "
        f"Intervals are {summary['confidence']:.0%}: Wilson for rates, percentile bootstrap for means. "
        f"Reference of the paired differences: `{summary['reference']}`."
    )


def _comparison_section(doc: Document, inputs: _Inputs) -> None:
    """The headline comparison: one table per group of metrics, the episodes and success rate first."""
    policies = inputs.policies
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
        inputs.groups,
        ["policy", "episodes", "success rate"],
        lead,
        lambda label, name: fmt_interval(policies[label]["aggregates"].get(name)),
        inputs.joint_kinds,
    )


def _path_following_section(doc: Document, inputs: _Inputs) -> None:
    """The path metrics per policy, with the count of episodes that completed the path (path envs only)."""
    if not inputs.path_names:
        return
    doc.heading("Path following")
    rows = []
    for label, entry in inputs.policies.items():
        row = [label, fmt_interval(entry["success_rate"], "value")]
        row += [fmt_interval(entry["aggregates"].get(name)) for name in inputs.path_names]
        row.append(str(entry["aggregates"].get("time_to_complete", {}).get("n", "-")))
        rows.append(row)
    header = ["policy", "success rate"] + [metric_label(name, inputs.joint_kinds) for name in inputs.path_names]
    doc.table(header + ["episodes completed"], rows)
    doc.paragraph(
        "Tracking error `||p_e - r(s)||` [m] over the steps that advance the path parameter; "
        "path held: path rate 0; time to complete [s]: when the path "
        "parameter reaches the end (mean over the episodes that got there); success also asks for "
        "the end effector within the tolerance at the end."
    )


def _paired_section(doc: Document, inputs: _Inputs) -> None:
    """The paired differences against the reference policy, grouped like the comparison."""
    reference = inputs.summary["reference"]
    paired = {
        label: entry["paired_vs_reference"]
        for label, entry in inputs.policies.items()
        if "paired_vs_reference" in entry
    }
    if not paired:
        return
    doc.heading(f"Paired differences against {reference}")
    doc.paragraph("Mean of (policy - reference) over the episodes both ran from the same initial condition.")
    outcome, *rest = inputs.groups
    paired_groups = [(outcome[0], ["success", *outcome[1]]), ("Path following", inputs.path_names), *rest]

    def difference(label: str, name: str) -> str:
        entry = paired[label].get(name)
        return "-" if entry is None else fmt_interval(entry, "mean_difference")

    _group_tables(doc, paired_groups, ["policy"], {label: [label] for label in paired}, difference, inputs.joint_kinds)


def _trace_sections(doc: Document, inputs: _Inputs) -> list[Path]:
    """The Fig. 7 and Fig. 8 analogues and, for path following, the tracking figures, from stored traces."""
    traces = _load_traces(inputs.out, inputs.state)
    if not traces:
        return []
    setting = inputs.setting
    if setting is None:
        doc.paragraph(f"No trajectory figures: {inputs.setting_error}.")
        return []
    figures_dir = inputs.figures_dir
    figures = [plot_trajectories(figures_dir / "trajectories.png", setting.robot, traces)]
    doc.heading("Trajectories (Fig. 7 analogue)")
    target = "path to follow (grey)" if inputs.path_names else "set-point (red x)"
    doc.image(
        figures[-1],
        "The robot at four instants (black: last, grey: earlier), end-effector path (blue), "
        f"platform path (green dashed), {target}.",
    )

    rho_primes = {label: stored_rho_prime(inputs.state.policies[label]) for label in traces}
    figures.append(plot_modes(figures_dir / "modes_jpinv.png", traces, setting.rho, rho_primes))
    doc.heading("Mode and ||J†|| against time (Fig. 8 analogue)")
    doc.image(figures[-1], "sigma(t) (black steps, left axis; hybrid policies) and ||J†||(t) (blue, right axis).")

    path_traces = {label: trace for label, trace in traces.items() if "path" in trace and "path_rate" in trace}
    if not path_traces:
        return figures
    figures.append(plot_path_traces(figures_dir / "path_tracking.png", setting.robot, path_traces))
    doc.heading("Path following: traces and held intervals")
    doc.image(
        figures[-1],
        "Path r(s) (grey), end-effector trace (blue), platform trace (green dashed), "
        "steps where the path parameter was held (thick orange on both traces, a dot "
        "where each held interval begins), robot at the last state (black).",
    )
    figures.append(plot_tracking_times(figures_dir / "path_tracking_time.png", path_traces, setting.success_tolerance))
    doc.image(
        figures[-1],
        "Tracking error (blue, left axis) and path progress s / L (black dotted, right "
        "axis) against time; shaded: intervals where the path parameter was held.",
    )
    return figures


def _metric_sections(doc: Document, inputs: _Inputs) -> list[Path]:
    """The distribution of every metric per policy, and success against the initial distance."""
    figures = []
    path = plot_distributions(inputs.figures_dir / "distributions.png", inputs.table, list(inputs.summary["metrics"]))
    if path is not None:
        figures.append(path)
        doc.heading("Distributions of every metric")
        doc.image(path, "Box: quartiles and median over episodes; dots: episodes.")
    xlabel = "initial tracking error ||p_e(0) - r(0)|| [m]" if inputs.path_names else None
    path = plot_success_vs_distance(inputs.figures_dir / "success_vs_distance.png", inputs.table, xlabel=xlabel)
    if path is not None:
        figures.append(path)
        doc.heading("Success against initial distance")
        what = "tracking error" if inputs.path_names else "end-effector distance"
        doc.image(path, f"Success rate per bin of initial {what}, with Wilson 95% intervals.")
    return figures


def _animation_section(doc: Document, inputs: _Inputs, replay: Replay | None) -> list[Path]:
    """The Animations section: fresh GIFs of the :class:`Replay` policies, else those an earlier run wrote."""
    doc.heading("Animations")
    doc.paragraph(
        "Animations: made by `mobman-eval run` from the policies named on its command line, "
        "not by `mobman-eval report`, which builds no policy from a results folder."
    )
    state = inputs.state
    fresh = {spec.label: spec for spec in replay.policies} if replay is not None else {}
    gifs = []
    for label in inputs.table:
        spec = state.policies[label]
        gif = inputs.figures_dir / f"animation_{spec.slug}.gif"
        if replay is not None and label in fresh:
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


def _all_metrics_section(doc: Document, inputs: _Inputs) -> None:
    """Every metric's aggregate (rates and means with their intervals) per policy."""
    doc.heading("All metrics")
    header = ["metric", "key"] + list(inputs.table)
    rows = []
    for name in inputs.summary["metrics"]:
        row = [metric_label(name, inputs.joint_kinds), f"`{name}`"]
        for label in inputs.table:
            entry = inputs.policies[label]
            row.append(
                fmt_interval(entry["rates"][name], "value")
                if name in entry["rates"]
                else fmt_interval(entry["aggregates"].get(name))
            )
        rows.append(row)
    doc.table(header, rows)


def _commands_section(doc: Document, inputs: _Inputs) -> None:
    """The commands that wrote the folder, each with its start time and package versions."""
    doc.heading("Commands and versions")
    run = read_json(ResultsFolder(inputs.out).run_file)
    for command in run.get("commands", []):
        versions = ", ".join(f"{k} {v}" for k, v in command.get("versions", {}).items() if v)
        doc.code(" ".join(command.get("argv", [])) + f"\n# {command.get('started', '')}; {versions}")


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


# ------------------------------------------------------------------- report
def write_report(
    out_dir: str | os.PathLike,
    reference: str | None = None,
    animation: bool = True,
    replay: Replay | None = None,
) -> ReportPaths:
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
    with ResultsFolder(out_dir).lock():
        return _write_report(out_dir, reference, animation, replay)


def _write_report(
    out_dir: str | os.PathLike, reference: str | None, animation: bool, replay: Replay | None
) -> ReportPaths:
    out = Path(out_dir)
    inputs = _inputs(out, reference)
    doc = Document()
    _run_section(doc, inputs)
    _comparison_section(doc, inputs)
    _path_following_section(doc, inputs)
    _paired_section(doc, inputs)
    figures = _trace_sections(doc, inputs)
    figures += _metric_sections(doc, inputs)
    if animation:
        figures += _animation_section(doc, inputs, replay)
    _all_metrics_section(doc, inputs)
    _commands_section(doc, inputs)
    markdown, page = out / "report.md", out / "report.html"
    atomic_write_text(markdown, doc.markdown(out))
    atomic_write_text(page, doc.html(inputs.title))
    return {"markdown": markdown, "html": page, "figures": figures}
