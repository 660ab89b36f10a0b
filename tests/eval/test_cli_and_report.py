import base64
import json

import pytest

from mobman.eval.cli import main
from mobman.eval.storage import read_json

ENV = "mobman/Reach3R-v0"


def run_cli(capsys, *argv):
    status = main(list(argv))
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--policy", "nope"], "unknown policy 'nope'"),
        (["--policy", "pinv", "--env", "mobman/Nope-v0"], "unknown env id 'mobman/Nope-v0'"),
        (["--policy", "pinv", "--env-kwargs", "backend"], "key=value"),
        (["--policy", "pinv", "--env-kwargs", "backend=warp"], "backend"),
        (["--policy", "pinv", "--reference", "dls"], "--reference 'dls'"),
        (["report", "no/such/folder"], "no such directory"),
    ],
)
def test_bad_input_gets_a_message_and_status_2(capsys, tmp_path, argv, message):
    status, _, err = run_cli(capsys, *argv, *(["--out", str(tmp_path / "o")] if argv[0] != "report" else []))
    assert status == 2
    assert message in err and "Traceback" not in err


def test_negative_episode_count_is_refused_by_the_parser(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        main(["--policy", "pinv", "--episodes", "-5", "--out", str(tmp_path)])
    assert exit_info.value.code == 2
    assert "--episodes" in capsys.readouterr().err


def test_a_run_directory_without_a_model_is_refused(capsys, tmp_path):
    (tmp_path / "run").mkdir()
    status, _, err = run_cli(
        capsys, "--policy", str(tmp_path / "run"), "--out", str(tmp_path / "o"), "--env-kwargs", "backend=kinematic"
    )
    assert status == 2 and "no saved model" in err


def test_a_folder_of_another_suite_is_refused_from_the_command_line(capsys, tmp_path):
    common = [
        "--policy",
        "pinv",
        "--episodes",
        "2",
        "--workers",
        "1",
        "--env-kwargs",
        "backend=kinematic",
        "--out",
        str(tmp_path),
        "--no-report",
        "--no-progress",
    ]
    assert run_cli(capsys, *common)[0] == 0
    status, _, err = run_cli(capsys, *common, "--seed", "9")
    assert status == 2 and "different suite" in err


def test_run_writes_results_and_a_self_contained_report(capsys, tmp_path):
    status, out, _ = run_cli(
        capsys,
        "--policy",
        "hybrid",
        "--policy",
        "dls",
        "--episodes",
        "3",
        "--workers",
        "1",
        "--env-kwargs",
        "backend=kinematic",
        "--out",
        str(tmp_path),
        "--no-progress",
        "--reference",
        "dls",
    )
    assert status == 0 and "success" in out
    for name in ("episodes.jsonl", "summary.json", "suite.json", "run.json", "report.md", "report.html"):
        assert (tmp_path / name).is_file(), name
    summary = read_json(tmp_path / "summary.json")
    assert summary["reference"] == "dls" and "paired_vs_reference" in summary["policies"]["hybrid"]
    assert read_json(tmp_path / "run.json")["commands"][0]["argv"][0] == "mobman-eval"
    page = (tmp_path / "report.html").read_text()
    images = page.count('src="data:image/png;base64,')
    assert images >= 4 and 'src="figures' not in page
    gif = page.split('src="data:image/gif;base64,')[1].split('"')[0]
    assert base64.b64decode(gif)[:6] in (b"GIF89a", b"GIF87a")
    markdown = (tmp_path / "report.md").read_text()
    assert "| hybrid |" in markdown and "figures/trajectories.png" in markdown

    # the report subcommand rewrites it from the folder alone, here with another reference
    status, _, _ = run_cli(capsys, "report", str(tmp_path), "--reference", "hybrid", "--no-animation")
    assert status == 0 and read_json(tmp_path / "summary.json")["reference"] == "hybrid"


def test_reproduce_writes_the_paper_example_beside_the_reported_numbers(capsys, tmp_path):
    status, out, _ = run_cli(capsys, "reproduce", "--out", str(tmp_path))
    assert status == 0 and "paper: 1.2 s" in out
    result = json.loads((tmp_path / "reproduce.json").read_text())
    measured = result["measured"]
    assert result["setting"]["params"]["rho_prime"] == 4.0
    assert measured["first_switch_time"] > 0.0
    assert measured["jpinv_at_first_switch"] == pytest.approx(4.0, abs=0.3)
    # the start: p_e(0) = (2, 2) at q*, reached through the shared kinematics
    trace = result["trace"]
    assert trace["ee_pos"][0] == pytest.approx([2.0, 2.0], abs=1e-9)
    assert trace["q"][0] == pytest.approx([0.8, 1.5, 0.5], abs=1e-9)
    for name in ("fig7.png", "fig8.png", "reproduce.md"):
        assert (tmp_path / name).is_file()


def test_a_path_following_run_writes_path_metrics_figures_and_animations(capsys, tmp_path):
    status, out, err = run_cli(
        capsys,
        "--env",
        "mobman/PathFollow3R-v0",
        "--policy",
        "hybrid",
        "--policy",
        "pinv",
        "--episodes",
        "2",
        "--workers",
        "1",
        "--env-kwargs",
        "backend=kinematic",
        "max_episode_steps=80",
        "--out",
        str(tmp_path),
        "--no-progress",
    )
    assert status == 0, err
    lines = [json.loads(line) for line in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert len(lines) == 4 and all("rms_tracking_error" in line and "share_path_held" in line for line in lines)
    # 80 steps of 0.05 s are not enough to cover the path: never completed, recorded as missing
    assert all(line["time_to_complete"] is None and 0.0 < line["final_path_progress"] < 1.0 for line in lines)
    summary = read_json(tmp_path / "summary.json")
    assert summary["policies"]["hybrid"]["aggregates"]["time_to_complete"]["n_missing"] == 2
    markdown = (tmp_path / "report.md").read_text()
    assert "## Path following" in markdown and "| policy | success rate | RMS tracking error [m] |" in markdown
    assert "figures/path_tracking.png" in markdown and "figures/path_tracking_time.png" in markdown
    for name in ("path_tracking.png", "path_tracking_time.png", "animation_hybrid.gif", "animation_pinv.gif"):
        assert (tmp_path / "figures" / name).stat().st_size > 0, name
    page = (tmp_path / "report.html").read_text()
    assert page.count('src="data:image/gif;base64,') == 2 and "Path following" in page
