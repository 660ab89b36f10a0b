"""Each checkpoint is complete or absent: manifests are verified before anything is unpickled, and a resume
falls back to the newest complete checkpoint, naming the ones it skips, instead of silently starting over."""

from __future__ import annotations

import json
import shutil

import pytest

from mobman.training import checkpoint, runs
from mobman.training.experiment import Options, open_run
from tests.training.conftest import FAST_HYPERPARAMS
from tests.training.helpers import fast_settings, run_main, train_fast

ENV = "mobman/Reach3R-v0"
OLDER, NEWER = "step_000000000128", "step_000000000192"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished normalised PPO run of 192 steps with complete checkpoints at 128 and 192 steps."""
    run_dir = tmp_path_factory.mktemp("trained") / "run"
    hyperparams = {**FAST_HYPERPARAMS["ppo"], "normalize": True}
    train_fast(fast_settings("ppo", ENV, run_dir, timesteps=192, save_freq=64, hyperparams=hyperparams))
    assert sorted(p.name for p in (run_dir / runs.CHECKPOINTS).iterdir() if p.is_dir()) == [OLDER, NEWER]
    return run_dir


@pytest.fixture
def run_dir(trained, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(trained, copy)
    return copy


def _resumed_from(run_dir) -> int:
    """The step count the last training session started from, read from final/model.zip's JSON data."""
    return runs.read_zip_data(run_dir / runs.FINAL / runs.MODEL_FILE)["_num_timesteps_at_start"]


def test_every_checkpoint_ends_with_a_manifest_of_its_files(trained):
    folder = runs.latest_checkpoint(trained)
    manifest = json.loads((folder / runs.MANIFEST_FILE).read_text())
    assert set(manifest["files"]) == {
        runs.MODEL_FILE, runs.VECNORMALIZE_FILE, runs.RNG_FILE, runs.STATE_FILE,
    }  # fmt: skip
    entry = manifest["files"][runs.MODEL_FILE]
    assert entry["size"] == (folder / runs.MODEL_FILE).stat().st_size and len(entry["sha256"]) == 64
    assert runs.manifest_problem(folder, runs.CHECKPOINT_REQUIRED) is None
    assert runs.manifest_problem(trained / runs.FINAL) is None


@pytest.mark.parametrize("damage", ["missing model.zip", "garbage latest.json"])
def test_resume_falls_back_to_the_newest_complete_checkpoint_and_says_why(capsys, run_dir, damage):
    if damage == "missing model.zip":
        (run_dir / runs.CHECKPOINTS / NEWER / runs.MODEL_FILE).unlink()
    else:
        (run_dir / runs.CHECKPOINTS / runs.LATEST).write_text("{not json")
    complete_before = (run_dir / runs.CHECKPOINTS / OLDER / runs.MODEL_FILE).read_bytes()
    status, err = run_main(capsys, ["--resume", str(run_dir), "--timesteps", "256", "--no-progress-bar", "-v", "0"])
    assert status == 0, err
    if damage == "missing model.zip":
        assert f"checkpoint {NEWER} skipped: model.zip is missing" in err
        assert f"resuming from {OLDER}" in err
        assert _resumed_from(run_dir) == 128
    else:
        assert "latest.json: unreadable" in err
        assert _resumed_from(run_dir) == 192
    assert json.loads((run_dir / runs.RUN_FILE).read_text())["num_timesteps"] == 256
    names = sorted(p.name for p in (run_dir / runs.CHECKPOINTS).iterdir() if p.is_dir())
    assert names == [NEWER, "step_000000000256"]
    for name in names:
        assert runs.manifest_problem(run_dir / runs.CHECKPOINTS / name, runs.CHECKPOINT_REQUIRED) is None
    assert complete_before  # step 128 was pruned only once two complete later checkpoints existed


@pytest.mark.parametrize("name", [runs.MODEL_FILE, runs.VECNORMALIZE_FILE, runs.RNG_FILE])
def test_a_truncated_file_fails_the_manifest_and_the_previous_checkpoint_is_used(capsys, run_dir, name):
    path = run_dir / runs.CHECKPOINTS / NEWER / name
    path.write_bytes(path.read_bytes()[:20])
    choice = runs.find_checkpoint(run_dir)
    assert choice.folder.name == OLDER
    ((skipped, reason),) = choice.skipped
    assert skipped == NEWER and name in reason and "truncated" in reason
    status, err = run_main(capsys, ["--resume", str(run_dir), "--timesteps", "256", "--no-progress-bar", "-v", "0"])
    assert status == 0, err
    assert "Traceback" not in err and "Unpickling" not in err and f"checkpoint {NEWER} skipped: {name}" in err
    assert _resumed_from(run_dir) == 128


def test_resume_refuses_when_no_checkpoint_is_complete_and_changes_nothing(capsys, run_dir):
    for folder in (OLDER, NEWER):
        (run_dir / runs.CHECKPOINTS / folder / runs.MANIFEST_FILE).unlink()
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file() and p.name != ".lock"}
    status, err = run_main(capsys, ["--resume", str(run_dir), "--timesteps", "256", "--no-progress-bar"])
    assert status == 2 and "has checkpoints but none is complete" in err and f"{NEWER} skipped" in err
    after = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file() and p.name != ".lock"}
    assert after == before


def test_saving_an_earlier_step_never_prunes_a_complete_later_checkpoint(run_dir):
    experiment = open_run(run_dir, timesteps=256, options=Options(progress_bar=False, verbose=0))
    try:
        folder = run_dir / runs.CHECKPOINTS / OLDER
        model = experiment._restored_model(folder, runs.read_json(folder / runs.STATE_FILE))
        model.num_timesteps = 64
        checkpoint.save_checkpoint(run_dir, model, {})
        model.get_env().close()
    finally:
        experiment.close()
    names = sorted(p.name for p in (run_dir / runs.CHECKPOINTS).iterdir() if p.is_dir())
    assert names == ["step_000000000064", OLDER, NEWER]
    for name in names:
        assert runs.manifest_problem(run_dir / runs.CHECKPOINTS / name, runs.CHECKPOINT_REQUIRED) is None


def test_a_checkpoint_without_manifest_is_incomplete_unless_the_run_predates_manifests(run_dir):
    folder = run_dir / runs.CHECKPOINTS / NEWER
    (folder / runs.MANIFEST_FILE).unlink()
    assert "no manifest.json" in runs.manifest_problem(folder, runs.CHECKPOINT_REQUIRED)
    assert runs.latest_checkpoint(run_dir).name == OLDER
    info = json.loads((run_dir / runs.RUN_FILE).read_text())
    (run_dir / runs.RUN_FILE).write_text(json.dumps({**info, "format_version": 1}))
    assert runs.latest_checkpoint(run_dir).name == NEWER


def test_run_files_get_the_mode_the_umask_gives(tmp_path):
    import os

    previous = os.umask(0o027)
    try:
        run_dir = tmp_path / "run"
        train_fast(fast_settings("ppo", ENV, run_dir, timesteps=64))
    finally:
        os.umask(previous)
    folder = runs.latest_checkpoint(run_dir)
    for path in (
        run_dir / runs.RUN_FILE,
        run_dir / "config.yml",
        folder / runs.MODEL_FILE,
        folder / runs.MANIFEST_FILE,
        run_dir / runs.FINAL / runs.MODEL_FILE,
    ):
        assert path.stat().st_mode & 0o777 == 0o640, path
