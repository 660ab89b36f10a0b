"""The report's tables: readable grouped columns with units, and a page that never scrolls sideways.

The layout checks open ``report.html`` in a real headless Chromium (Debian:
``apt-get install -y chromium``) and read the page's widths back from the DOM
that a small script writes; they skip where no Chromium is installed.
"""

import html
import json
import re
import shutil
import subprocess

import pytest

from mobman.eval.metrics import MetricContext, metric_names
from mobman.eval.policies import PolicySpec
from mobman.eval.report import TABLE_BOX_CLASS, Document, metric_label, write_report
from mobman.eval.runner import evaluate

ENV = "mobman/Reach3R-v0"
#: Viewport of the layout checks [px].
VIEWPORT = (1280, 2000)
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium found (install it: apt-get install -y chromium); the layout check needs it"
)
#: Appended to a copy of the page: writes the widths the checks need into a <pre> once the page has loaded.
MEASURE = """<script>
window.addEventListener("load", function () {
  var root = document.documentElement, boxes = [];
  document.querySelectorAll(".BOX_CLASS").forEach(function (box) {
    boxes.push({scrollWidth: box.scrollWidth, clientWidth: box.clientWidth,
                right: box.getBoundingClientRect().right, overflowX: getComputedStyle(box).overflowX});
  });
  var out = document.createElement("pre");
  out.id = "layout-measurement";
  out.textContent = JSON.stringify({scrollWidth: root.scrollWidth, clientWidth: root.clientWidth,
                                    innerWidth: window.innerWidth, tables: document.querySelectorAll("table").length,
                                    boxes: boxes});
  document.body.appendChild(out);
});
</script>""".replace("BOX_CLASS", TABLE_BOX_CLASS)


def measure_layout(page, tmp_path):
    """Open ``page`` (a copy with :data:`MEASURE`) in headless Chromium at :data:`VIEWPORT`; the widths [px]."""
    probe = tmp_path / "measured.html"
    probe.write_text(page.read_text().replace("</body>", MEASURE + "</body>"))
    command = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'chromium-profile'}",
        f"--window-size={VIEWPORT[0]},{VIEWPORT[1]}",
        "--dump-dom",
        probe.as_uri(),
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    found = re.search(r'<pre id="layout-measurement">(.*?)</pre>', done.stdout, re.S)
    assert found, f"Chromium wrote no measurement (status {done.returncode}): {done.stderr[-2000:]}"
    return json.loads(html.unescape(found.group(1)))


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A report of two policies, one with a label as long as a saved run's, without animations."""
    out = tmp_path_factory.mktemp("report")
    specs = [PolicySpec("sb3:tqc-kinematic-seed0-2000000-steps:sampled", "controller", "pinv")]
    specs.append(PolicySpec("hybrid", "controller", "hybrid"))
    evaluate(ENV, specs, 2, out, env_kwargs={"backend": "kinematic"}, workers=1, progress=False, reference="hybrid")
    paths = write_report(out, animation=False)
    return paths


def _markdown_tables(markdown, section):
    """The tables of ``## section`` as lists of rows of cells (cells split on unescaped pipes)."""
    body = markdown.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    tables, current = [], []
    for line in body.splitlines() + [""]:
        if line.startswith("|"):
            current.append([cell.strip() for cell in re.split(r"(?<!\\)\|", line)[1:-1]])
        elif current:
            tables.append(current)
            current = []
    return tables


def test_metric_labels_are_readable_names_with_units():
    assert metric_label("min_margin", ["revolute"] * 3) == "min d(q, F^c) [rad]"
    assert metric_label("min_margin", ["revolute", "prismatic", "revolute"]) == "min d(q, F^c) [rad or m]"
    assert metric_label("max_jpinv") == "max ||J†|| [1/m]"
    assert metric_label("time_to_goal") == "time to goal [s]"
    assert metric_label("max_du_dt_q2", ["revolute", "prismatic", "revolute"]) == "max |du_q2/dt| [m/s²]"
    assert metric_label("max_du_dt_omega") == "max |du_omega/dt| [rad/s²]"
    assert metric_label("time_in_m") == "time in mode m [s]"
    # a metric added later keeps its key rather than losing its column
    assert metric_label("a_new_metric") == "a_new_metric"


def test_every_metric_of_the_harness_gets_a_readable_label():
    context = MetricContext(0.05, 5.0, 0.1, (1.0, 1.0, 1.0, 1.0, 1.0), 0.05, 30.0, path_following=True)
    raw = [name for name in metric_names(context) if metric_label(name, ["revolute"] * 3) == name]
    assert raw == ["steps"]


def test_comparison_is_grouped_tables_of_readable_columns(report):
    markdown = report["markdown"].read_text()
    tables = _markdown_tables(markdown, "Comparison")
    assert len(tables) == 5
    for title in ("Outcome", "Singularity", "Constraints", "Effort and smoothness", "Modes and compute time"):
        assert f"**{title}**" in markdown
    headers = [cell for table in tables for cell in table[0]]
    labels = ("time to goal [s]", "min d(q, F^c) [rad]", r"max \|\|J†\|\| [1/m]", "predict time [µs]")
    for label in (*labels, "share of steps with d(q, F^c) < 0"):
        assert label in headers, label
    for table in tables:
        assert len(table[0]) <= 6
        # escaped pipes keep every row as wide as its header
        assert all(len(row) == len(table[0]) for row in table)
        assert not any(re.fullmatch(r"[a-z]+(_[a-z]+)+", cell) for cell in table[0]), table[0]


def test_paired_differences_are_grouped_like_the_comparison(report):
    tables = _markdown_tables(report["markdown"].read_text(), "Paired differences against hybrid")
    assert len(tables) == 5 and tables[0][0][:2] == ["policy", "success rate"]
    assert all(len(table[0]) <= 6 for table in tables)


def test_every_html_table_sits_in_a_box_that_scrolls_sideways(report):
    page = report["html"].read_text()
    assert page.count("<table>") == page.count(f'<div class="{TABLE_BOX_CLASS}"><table>') > 0
    assert f".{TABLE_BOX_CLASS}{{overflow-x:auto" in page
    assert "<th>time to goal [s]</th>" in page and "<th>time_to_goal</th>" not in page


@needs_chromium
def test_report_page_does_not_scroll_sideways_at_1280_px(report, tmp_path):
    layout = measure_layout(report["html"], tmp_path)
    assert layout["innerWidth"] == VIEWPORT[0]
    assert layout["scrollWidth"] <= layout["innerWidth"], layout
    assert len(layout["boxes"]) == layout["tables"] > 0
    assert all(box["right"] <= layout["innerWidth"] for box in layout["boxes"]), layout["boxes"]


@needs_chromium
def test_a_table_wider_than_the_page_scrolls_inside_its_own_box(tmp_path):
    doc = Document()
    doc.heading("Wide", 1)
    header = ["policy"] + [f"max |du_q{i}/dt| [rad/s²]" for i in range(40)]
    doc.table(header, [["a-long-policy-label"] + ["1.23e+03 [4.56e+02, 7.89e+03]"] * 40], caption="Forty columns")
    page = tmp_path / "wide.html"
    page.write_text(doc.html("Wide"))
    layout = measure_layout(page, tmp_path)
    (box,) = layout["boxes"]
    assert box["scrollWidth"] > box["clientWidth"] and box["overflowX"] == "auto"
    assert box["right"] <= layout["innerWidth"]
    assert layout["scrollWidth"] <= layout["innerWidth"], layout
