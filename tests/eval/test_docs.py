"""The results pages are what the generator makes of the stored files, and bad stored files are named."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from mobman.eval import docs as site

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


@pytest.fixture
def copy(tmp_path: Path) -> Path:
    """A copy of the site's stored results and pages, to damage."""
    target = tmp_path / "docs"
    shutil.copytree(DOCS / "results", target / "results")
    return target


def test_every_committed_page_is_what_the_stored_files_give():
    assert site.stale_pages(DOCS) == []
    for name in site.STUDIES:
        assert site.page_path(DOCS, name).read_text(encoding="utf-8") == site.render_page(DOCS, name)


def test_a_hand_edit_of_a_page_is_found(copy: Path):
    page = site.page_path(copy, "section-v")
    page.write_text(page.read_text(encoding="utf-8").replace("| 1.2 s |", "| 1.3 s |"), encoding="utf-8")
    assert site.stale_pages(copy) == [page]
    assert site.build(copy) == [page]
    assert site.stale_pages(copy) == []


def test_a_missing_stored_file_is_named(copy: Path):
    missing = copy / "results" / "section-v" / "reproduce.json"
    missing.unlink()
    with pytest.raises(site.StoredResultsError, match=r"section-v/reproduce\.json: stored result file missing"):
        site.build(copy)


@pytest.mark.parametrize(
    ("study", "name", "content"),
    [
        ("convergence", "convergence.json", b'{"kinematic": [{"env_id": '),  # cut short
        ("comparison", "summary.json", b'{"policies": {}}'),  # keys missing
        ("section-v", "provenance.json", b'{"commit": 3}'),  # keys missing
        ("section-v", "fig7.png", b"not a png"),
        ("section-v", "fig8_equal_length.png", b"not a png"),
        ("speed", "eval-benchmark.txt", b"\xff\xfe\x00"),  # not UTF-8
    ],
)
def test_a_damaged_stored_file_is_named(copy: Path, study: str, name: str, content: bytes):
    (copy / "results" / study / name).write_bytes(content)
    with pytest.raises(site.StoredResultsError, match=rf"{study}/{name}: stored .*damaged"):
        site.render_page(copy, study)


def test_the_batched_headline_states_the_sweeps_worst_figures(copy: Path):
    header = "| env | reached | max one-step action change e / m / p / t | max p_e drift per m- / p-interval [mm] |"
    rows = [
        "| mobman/A-v0 | 9/10 | 0.100 / 0.250 / 0.050 / 0.290 | 1e-05 / 2e-12 | ... |",
        "| mobman/B-v0 | 10/10 | 0.200 / 0.150 / 0.060 / 0.280 | 3e-05 / 1e-12 | ... |",
    ]
    robots = "random robots: 2 of 5 refused; driven starts reaching the set-point 599/600 (99.8 %, ...): PASS"
    sweep = copy / "results" / "batched" / "guarantee-sweep.txt"
    sweep.write_text("\n".join([header, *rows, "", robots, ""]))
    headline = site.headline_batched(sweep.parent)
    assert headline.startswith("19/20 starts over 2 ids reached")
    assert "e / m / p / t 0.200 / 0.250 / 0.060 / 0.290" in headline and "3e-05 / 2e-12 mm" in headline
    assert headline.endswith("random robots: 2 of 5 refused; driven starts reaching the set-point 599/600")
    sweep.write_text("the sweep printed no table\n")
    with pytest.raises(site.StoredResultsError, match=r"batched/guarantee-sweep\.txt: stored .*damaged"):
        site.render_overview(copy)


def test_the_rl_headline_gives_the_largest_folders_lowest_deterministic_seed_per_backend(copy: Path):
    rl = copy / "results" / "rl"
    for folder in rl.glob("*/compare.json"):
        shutil.rmtree(folder.parent)

    def row(backend, algo, seed, success, actions="mode"):
        return {"backend": backend, "algo": algo, "seed": seed, "actions": actions, "success": success}

    small = [row(None, "ppo", 0, 0.5)]
    large = [
        row("kinematic", "ppo", 0, 0.95),
        row("kinematic", "ppo", 1, 0.91),
        row("kinematic", "ppo", 1, 0.2, actions="sampled"),
        row("pymunk", "ppo", 0, 0.97),
        row("kinematic", "sac", 0, 0.99),
    ]
    for name, rows in [("a-small", small), ("b-large", large)]:
        (rl / name).mkdir()
        (rl / name / "compare.json").write_text(json.dumps({"results": rows}))
    headline = site.headline_rl(rl)
    assert headline.startswith(
        "b-large: lowest deterministic success of the seeds (kinematic / pymunk) ppo 0.910 / 0.970, sac 0.990 / -; "
        "1 more compare folder on the page"
    )
    (rl / "b-large" / "compare.json").write_text(json.dumps({"results": [{"algo": "ppo"}]}))
    with pytest.raises(site.StoredResultsError, match=r"b-large/compare\.json"):
        site.headline_rl(rl)


def test_section_v_without_its_equal_length_example_is_named_damaged(copy: Path):
    path = copy / "results" / "section-v" / "reproduce.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    del data["equal_length"]
    path.write_text(json.dumps(data), encoding="utf-8")
    with pytest.raises(site.StoredResultsError, match=r"section-v/reproduce\.json: stored .*damaged.*equal_length"):
        site.render_page(copy, "section-v")


def _table_rows(page: str, heading: str) -> list[str]:
    """The rows of the first table under ``heading`` (header and divider left out)."""
    section = page.split(f"\n{heading}\n", 1)[1]
    rows = []
    for line in section.splitlines():
        if line.startswith("| "):
            rows.append(line)
        elif rows:
            break
    return rows[2:]


def test_section_v_page_shows_both_examples_with_their_settings_tables_and_figures():
    data = json.loads((DOCS / "results" / "section-v" / "reproduce.json").read_text(encoding="utf-8"))
    page = site.page_path(DOCS, "section-v").read_text(encoding="utf-8")
    examples = {
        "## Searched lengths and heading (the reproduction)": (data, ""),
        "## Equal lengths (the `paper_3r` preset)": (data["equal_length"], "_equal_length"),
    }
    assert "| quantity | paper | measured | matches the paper |" in page
    for heading, (example, suffix) in examples.items():
        setting = example["setting"]
        section = page.split(heading, 1)[1]
        assert f"Robot `{setting['robot']}` (links {site._tuple(setting['link_lengths'])} m)" in section
        assert f"heading {setting['heading']:g} rad" in section
        rows = _table_rows(page, heading)
        assert len(rows) == len(example["comparison"])
        for row, stored in zip(rows, example["comparison"]):
            cells = [site._escape(stored[key]) for key in ("quantity", "paper", "measured", "matches")]
            assert row == "| " + " | ".join(cells) + " |"
        for figure in ("fig7", "fig8"):
            assert f"(section-v/{figure}{suffix}.png)" in section
    # only the searched example says how it was found, and the page says it
    assert "how_found" not in data["equal_length"]["setting"]
    assert f"were found: {data['setting']['how_found']}." in page
    searched = page.split("## Equal lengths", 1)[0]
    assert "| mode sequence (t left out) | e m p m e m p m e (Fig. 8) |" in searched


def test_section_v_stores_no_per_step_trace():
    path = DOCS / "results" / "section-v" / "reproduce.json"
    data = json.loads(path.read_text(encoding="utf-8"))
    assert "trace" not in data and "trace" not in data["equal_length"]
    assert path.stat().st_size < 20_000


def test_running_section_v_keeps_four_figures_and_drops_the_traces(tmp_path: Path, monkeypatch):
    png = site.PNG_SIGNATURE + b"figure"
    figures = ("fig7.png", "fig8.png", "fig7_equal_length.png", "fig8_equal_length.png")

    def reproduce(argv, cwd):  # what `mobman-eval reproduce --out paper` writes, in miniature
        assert argv[-3:] == ["reproduce", "--out", "paper"]
        out = Path(cwd) / "paper"
        out.mkdir()
        example = {"setting": {"robot": "r"}, "measured": {}, "comparison": [], "trace": {"time": [0.0] * 1000}}
        result = {**example, "equal_length": dict(example), "versions": {}}
        (out / "reproduce.json").write_text(json.dumps(result), encoding="utf-8")
        for name in figures:
            (out / name).write_bytes(png)
        (out / "reproduce.md").write_text("report", encoding="utf-8")
        return ""

    monkeypatch.setattr(site, "_run_child", reproduce)
    recorder = site.Recorder(tmp_path)
    site.run_section_v(recorder, tmp_path / "stored", None)
    stored = json.loads((tmp_path / "stored" / "reproduce.json").read_text(encoding="utf-8"))
    assert "trace" not in stored and "trace" not in stored["equal_length"]
    assert stored["equal_length"]["setting"] == {"robot": "r"}
    assert sorted(p.name for p in (tmp_path / "stored").iterdir()) == sorted([*figures, "reproduce.json"])
    assert all((tmp_path / "stored" / name).read_bytes() == png for name in figures)
    assert [c["command"] for c in recorder.commands] == ["mobman-eval reproduce --out results/paper"]


def test_the_command_line_names_the_bad_file_and_fails(copy: Path, capsys):
    (copy / "results" / "fidelity" / "fidelity.txt").unlink()
    assert site.main(["--docs", str(copy), "build"]) == 1
    assert "fidelity/fidelity.txt: stored result file missing" in capsys.readouterr().err
    assert site.main(["--docs", str(copy), "check"]) == 1


#: Folders of the machine that may not appear in stored results: the checkout's parent, home, temp.
MACHINE_PATHS = tuple(
    {str(Path(folder).resolve()) + os.sep for folder in (DOCS.parent.parent, Path.home(), tempfile.gettempdir())}
)


def test_stored_results_name_no_path_of_the_machine_that_ran_them():
    for path in (DOCS / "results").rglob("*"):
        if path.suffix in (".json", ".txt", ".md"):
            text = path.read_text(encoding="utf-8")
            for prefix in MACHINE_PATHS:
                assert prefix not in text, f"{path} names {prefix}"


def test_provenance_states_commit_machine_versions_and_commands():
    for name in site.STUDIES:
        path = DOCS / "results" / name / site.PROVENANCE_FILE
        if name == "rl" and not path.exists():
            continue
        data = json.loads(path.read_text(encoding="utf-8"))
        assert len(data["commit"]) == 40
        assert data["machine"]["cpu"] and data["machine"]["cores"] >= 1 and data["machine"]["os"]
        assert data["python"] and data["packages"]["mobman"]
        assert data["commands"] and all(c["command"] and c["wall_s"] >= 0 for c in data["commands"])


def test_the_site_builds_with_warnings_as_errors(tmp_path: Path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("material")
    pytest.importorskip("mkdocstrings_handlers.python")
    done = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
        check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "site" / "results" / "section-v" / "index.html").is_file()


def test_a_compare_folder_with_backends_is_stored_and_paged_per_backend(copy: Path, tmp_path: Path):
    """``run rl --compare DIR`` of a ``compare --backends`` folder: one summary per backend, one section each."""
    stored = copy / "results" / "rl" / "compare-ppo-kinematic"
    log = json.loads((stored / "compare.json").read_text())
    folder = tmp_path / "compare-backends"
    rows, targets = [], []
    for backend in ("kinematic", "pymunk"):
        (folder / "eval" / backend).mkdir(parents=True)
        shutil.copy(stored / "summary.json", folder / "eval" / backend / "summary.json")
        rows += [{**row, "backend": backend} for row in log["results"]]
        targets += [{**target, "backend": backend} for target in log["targets"]]
    commands = {backend: ["mobman-eval", f"backend={backend}"] for backend in ("kinematic", "pymunk")}
    compare_log = {**log, "command": "python -m mobman.training.compare --backends kinematic pymunk"}
    compare_log.update(results=rows, targets=targets, eval_commands=commands)
    (folder / "compare.json").write_text(json.dumps(compare_log))
    site.run_rl(site.Recorder(ROOT), copy / "results" / "rl", None, [str(folder)])
    target = copy / "results" / "rl" / "compare-backends"
    assert sorted(p.name for p in target.iterdir()) == ["compare.json", "summary-kinematic.json", "summary-pymunk.json"]
    page = "\n".join(site.page_rl(copy / "results" / "rl"))
    assert "#### The kinematic backend" in page and "#### The pymunk backend" in page
    assert "pymunk     ppo" in page and "--backends kinematic pymunk" in page
    (folder / "eval" / "pymunk" / "summary.json").unlink()
    with pytest.raises(ValueError, match=r"pymunk/summary\.json is missing"):
        site.run_rl(site.Recorder(ROOT), copy / "results" / "rl", None, [str(folder)])


def test_a_compare_folder_s_sessions_are_stored_and_give_the_page_its_whole_wall_time(copy: Path, tmp_path: Path):
    stored = copy / "results" / "rl" / "compare-ppo-kinematic"
    log = json.loads((stored / "compare.json").read_text())
    folder = tmp_path / "compare-sessions"
    (folder / "eval").mkdir(parents=True)
    shutil.copy(stored / "summary.json", folder / "eval" / "summary.json")
    command = f"python -m mobman.training.compare --out {folder.resolve()}"
    sessions = [
        {"command": command, "seconds": 600.0, "training_seconds": 600.0, "scoring_seconds": 0.0, "status": 130},
        {"command": command, "seconds": 900.0, "training_seconds": 700.0, "scoring_seconds": 200.0, "status": 0},
    ]
    (folder / "compare.json").write_text(json.dumps({**log, "command": command, "sessions": sessions}))
    recorder = site.Recorder(ROOT)
    site.run_rl(recorder, copy / "results" / "rl", None, [str(folder)])
    kept = json.loads((copy / "results" / "rl" / "compare-sessions" / "compare.json").read_text())
    assert [entry["command"] for entry in kept["sessions"]] == [
        "python -m mobman.training.compare --out results/compare-sessions"
    ] * 2
    (entry,) = recorder.commands
    assert entry["wall_s"] == 1500.0 and "wall time: the command's sessions'" in entry["how"]
    page = "\n".join(site.page_rl(copy / "results" / "rl"))
    assert "command wall time: 1,500 s (0.42 h) over 2 sessions (1 stopped): training 1,300 s, scoring 200 s" in page
    sessions.append({**sessions[0], "started": "2026-01-02T00:00:00+00:00"})
    (folder / "compare.json").write_text(json.dumps({**log, "command": command, "sessions": sessions}))
    with pytest.raises(ValueError, match=r"its last session \(started 2026-01-02T00:00:00\+00:00\) did not finish"):
        site.run_rl(site.Recorder(ROOT), copy / "results" / "rl", None, [str(folder)])
    sessions.pop()
    sessions[1]["seconds"] = "long"
    (folder / "compare.json").write_text(json.dumps({**log, "command": command, "sessions": sessions}))
    with pytest.raises(ValueError, match=r"compare-sessions/compare\.json is damaged"):
        site.run_rl(site.Recorder(ROOT), copy / "results" / "rl", None, [str(folder)])
