"""The results pages are what the generator makes of the stored files, and bad stored files are named."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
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
        ("speed", "eval-benchmark.txt", b"\xff\xfe\x00"),  # not UTF-8
    ],
)
def test_a_damaged_stored_file_is_named(copy: Path, study: str, name: str, content: bytes):
    (copy / "results" / study / name).write_bytes(content)
    with pytest.raises(site.StoredResultsError, match=rf"{study}/{name}: stored .*damaged"):
        site.render_page(copy, study)


def test_the_command_line_names_the_bad_file_and_fails(copy: Path, capsys):
    (copy / "results" / "fidelity" / "fidelity.txt").unlink()
    assert site.main(["--docs", str(copy), "build"]) == 1
    assert "fidelity/fidelity.txt: stored result file missing" in capsys.readouterr().err
    assert site.main(["--docs", str(copy), "check"]) == 1


def test_stored_results_name_no_path_of_the_machine_that_ran_them():
    for path in (DOCS / "results").rglob("*"):
        if path.suffix in (".json", ".txt", ".md"):
            text = path.read_text(encoding="utf-8")
            for prefix in ("/work/", "/tmp/", "/home/", "/root/"):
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
