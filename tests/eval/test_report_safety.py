"""A report is built from stored results alone: a crafted results folder runs no code."""

import io
import os
import shutil
import sys

import numpy as np
import pytest

from mobman.eval.cli import main
from mobman.eval.policies import PolicySpec, parse_policy
from mobman.eval.report import Document, _is_gif, _load_traces, plot_setting, stored_rho_prime
from mobman.eval.results import ResultsFolder
from mobman.eval.runner import evaluate
from mobman.eval.storage import read_json, write_json

ENV = "mobman/Reach3R-v0"
#: A module whose import (or call) leaves a marker file: what a crafted run.json would run.
MARKER_MODULE = "mobman_report_marker"
MARKER_SOURCE = """
from pathlib import Path

MARKER = Path(__file__).with_name("marker")
MARKER.write_text("imported")


def make(env, **params):
    MARKER.write_text("called")
    raise RuntimeError("a policy factory named by a results folder was called")
"""


def _tiny_gif() -> bytes:
    import imageio.v3 as iio

    buffer = io.BytesIO()
    iio.imwrite(buffer, np.zeros((2, 8, 8, 3), dtype=np.uint8), extension=".gif", duration=100.0, loop=0)
    return buffer.getvalue()


@pytest.fixture(scope="module")
def crafted(tmp_path_factory):
    """A results folder whose run.json turns ``pinv`` into a factory of a marker module, then reported.

    The module is importable (its folder is on ``sys.path``), so any import
    or call of it would leave the marker.  The folder also holds a GIF of
    ``hybrid`` from an earlier run and a file named like a GIF of ``pinv``
    that is none.  ``make_env`` and ``build_policy`` are replaced by
    recorders while ``mobman-eval report DIR`` runs.
    """
    root = tmp_path_factory.mktemp("crafted")
    modules = root / "modules"
    modules.mkdir()
    (modules / f"{MARKER_MODULE}.py").write_text(MARKER_SOURCE)
    out = root / "results"
    specs = [parse_policy("hybrid"), parse_policy("pinv")]
    evaluate(ENV, specs, 2, out, env_kwargs={"backend": "kinematic"}, workers=1, progress=False)
    run = read_json(out / "run.json")
    run["policies"]["pinv"] = {"label": "pinv", "kind": "factory", "source": f"{MARKER_MODULE}:make", "params": {}}
    write_json(out / "run.json", run)
    (out / "figures").mkdir(exist_ok=True)
    (out / "figures" / "animation_hybrid.gif").write_bytes(_tiny_gif())
    (out / "figures" / "animation_pinv.gif").write_text("not a gif")

    built = []
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(modules))
        # every name the harness builds envs and policies by (the animation's own too)
        targets = ("mobman.envs.ids.make_env", "mobman.eval.runner.make_env", "mobman.eval.animation.make_env")
        for target in (*targets, "mobman.eval.policies.build_policy"):
            patch.setattr(target, lambda *args, _target=target, **kwargs: built.append(_target))
        status = main(["report", str(out)])
    sys.modules.pop(MARKER_MODULE, None)
    return {"out": out, "status": status, "marker": modules / "marker", "built": built}


def test_report_of_a_crafted_folder_runs_none_of_its_code(crafted):
    assert crafted["status"] == 0
    assert not crafted["marker"].exists()
    assert MARKER_MODULE not in sys.modules


def test_report_builds_no_env_and_no_policy_from_a_folder(crafted):
    assert crafted["built"] == []


def test_report_of_a_crafted_folder_still_has_its_tables_and_figures(crafted):
    out = crafted["out"]
    markdown = (out / "report.md").read_text()
    assert "| pinv |" in markdown and "| hybrid |" in markdown
    for name in ("trajectories.png", "modes_jpinv.png", "distributions.png"):
        assert f"figures/{name}" in markdown, name


def test_report_reuses_gifs_of_an_earlier_run_and_says_where_animations_come_from(crafted):
    out = crafted["out"]
    markdown = (out / "report.md").read_text()
    assert "Animations: made by `mobman-eval run`" in markdown
    assert "figures/animation_hybrid.gif" in markdown and "written by an earlier mobman-eval run" in markdown
    # a file named like a GIF that is none is not embedded
    assert "figures/animation_pinv.gif" not in markdown and "No animation of pinv" in markdown
    assert (out / "report.html").read_text().count('src="data:image/gif;base64,') == 1


def test_report_of_a_folder_naming_a_module_env_id_imports_nothing_and_says_why_figures_are_missing(
    crafted, tmp_path, monkeypatch, capsys
):
    out = tmp_path / "results"
    shutil.copytree(crafted["out"], out)
    run = read_json(out / "run.json")
    run["env_id"] = f"{MARKER_MODULE}:Evil-v0"
    write_json(out / "run.json", run)
    modules = tmp_path / "modules"
    modules.mkdir()
    (modules / f"{MARKER_MODULE}.py").write_text(MARKER_SOURCE)
    monkeypatch.syspath_prepend(str(modules))
    status = main(["report", str(out), "--no-animation"])
    assert status == 0, capsys.readouterr().err
    assert not (modules / "marker").exists()
    markdown = (out / "report.md").read_text()
    assert f"No trajectory figures: env '{MARKER_MODULE}:Evil-v0' is not one of mobman's env ids" in markdown
    assert "figures/distributions.png" in markdown


def test_a_trace_naming_an_episode_outside_the_suite_is_refused_by_name(crafted, tmp_path):
    out = tmp_path / "results"
    shutil.copytree(crafted["out"], out)
    trace = out / "traces" / "hybrid-00000.json"
    write_json(trace, {**read_json(trace), "episode": 7})
    with pytest.raises(ValueError, match="hybrid-00000.json names episode 7, not one of the suite's 0..1"):
        _load_traces(out, ResultsFolder(out).load())


def test_report_help_says_it_makes_no_animations(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["report", "--help"])
    assert exit_info.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "makes no animations" in text and "mobman-eval run" in text


def test_plot_setting_refuses_an_env_id_that_is_not_mobmans_without_importing_it(tmp_path, monkeypatch):
    (tmp_path / f"{MARKER_MODULE}.py").write_text(MARKER_SOURCE)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ValueError, match=f"{MARKER_MODULE}:Evil-v0"):
        plot_setting(f"{MARKER_MODULE}:Evil-v0", {})
    assert not (tmp_path / "marker").exists()


def test_plot_setting_reads_the_robot_and_thresholds_from_stored_kwargs_and_env_defaults():
    setting = plot_setting("mobman/ReachRPR-v0", {"backend": "kinematic", "rho": 6.0})
    assert setting.robot.name == "rpr" and setting.rho == 6.0
    assert setting.success_tolerance == 0.05


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"robot": {"name": "rpr"}}, "robot must be a preset name"), ({"rho": "5"}, "rho"), ({"robot": "nope"}, "nope")],
)
def test_plot_setting_refuses_stored_kwargs_that_are_not_plain_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        plot_setting(ENV, kwargs)


def test_stored_rho_prime_comes_from_the_recipe_or_the_default_without_a_policy():
    assert stored_rho_prime(PolicySpec("h", "controller", "hybrid", {"rho_prime": 3.5})) == 3.5
    assert stored_rho_prime(PolicySpec("h", "controller", "hybrid-paper")) == 4.0
    assert stored_rho_prime(PolicySpec("p", "controller", "pinv")) is None
    assert stored_rho_prime(PolicySpec("f", "factory", f"{MARKER_MODULE}:make")) is None
    with pytest.raises(ValueError, match="rho_prime of policy 'h'"):
        stored_rho_prime(PolicySpec("h", "controller", "hybrid", {"rho_prime": "4"}))


def test_markdown_of_stored_text_opens_no_raw_html_and_no_code_fence_breaks_out(tmp_path):
    doc = Document()
    label = "<script>alert(1)</script>"
    doc.heading(f"Evaluation of {label}\n<img src=x onerror=alert(1)>")
    doc.paragraph(f"policy `{label}` and d < ε")
    doc.table(["policy", "max ||J†||"], [[label, "1"]], caption=label)
    doc.code("mobman-eval --policy x\n```\n<script>alert(2)</script>")
    markdown = doc.markdown(tmp_path)
    assert "<script" not in markdown.replace("```\n<script>alert(2)", "") and "<img" not in markdown
    assert "d < ε" in markdown and "&lt;script>" in markdown
    # the stored text stays inside a fence longer than any backtick run in it
    assert "````\nmobman-eval --policy x\n```\n<script>alert(2)</script>\n````" in markdown
    assert "| &lt;script>alert(1)&lt;/script> | 1 |" in markdown


def test_only_regular_files_that_start_like_a_gif_count_as_stored_animations(tmp_path):
    (tmp_path / "real.gif").write_bytes(_tiny_gif())
    (tmp_path / "fake.gif").write_text("GIF but not")
    os.mkfifo(tmp_path / "pipe.gif")  # opening it would block until a writer came
    assert _is_gif(tmp_path / "real.gif")
    assert not _is_gif(tmp_path / "fake.gif") and not _is_gif(tmp_path / "pipe.gif")
    assert not _is_gif(tmp_path / "missing.gif")


def test_a_trace_that_is_not_a_regular_file_is_refused_by_name(crafted, tmp_path):
    out = tmp_path / "results"
    shutil.copytree(crafted["out"], out)
    trace = out / "traces" / "hybrid-00000.json"
    trace.unlink()
    os.mkfifo(trace)
    with pytest.raises(ValueError, match="hybrid-00000.json is not a regular file"):
        _load_traces(out, ResultsFolder(out).load())


def test_a_report_is_refused_while_another_process_writes_the_folder(crafted, tmp_path):
    import subprocess

    from mobman.eval.report import write_report
    from mobman.eval.storage import FolderLockedError

    out = crafted["out"]
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom mobman.eval.storage import exclusive_lock\n"
            "with exclusive_lock(sys.argv[1], 'results folder'):\n    print('held', flush=True)\n    time.sleep(60)\n",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        before = sorted(p.name for p in out.iterdir())
        with pytest.raises(FolderLockedError, match="in use by another process"):
            write_report(out)
        assert sorted(p.name for p in out.iterdir()) == before
    finally:
        holder.kill()
        holder.wait()


def test_a_report_of_a_missing_folder_creates_nothing(tmp_path):
    from mobman.eval.report import write_report

    with pytest.raises(ValueError, match="no such folder"):
        write_report(tmp_path / "missing")
    assert not (tmp_path / "missing").exists()
