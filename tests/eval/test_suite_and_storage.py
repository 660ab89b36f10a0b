import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mobman.envs.ids import make_env
from mobman.eval import storage
from mobman.eval.storage import JsonLines, read_json, write_json
from mobman.eval.suite import InitialCondition, Suite, generate_suite, reset_seeds

ENV = "mobman/Reach3R-v0"


def test_suite_is_a_prefix_of_a_longer_suite_from_the_same_seed():
    short, long = generate_suite(ENV, 3, seed=7), generate_suite(ENV, 6, seed=7)
    assert long.conditions[:3] == short.conditions
    assert generate_suite(ENV, 3, seed=8).conditions != short.conditions
    assert reset_seeds(7, 3) == reset_seeds(7, 6)[:3]


def test_replaying_a_condition_reproduces_the_recorded_start_on_both_backends():
    suite = generate_suite(ENV, 2, seed=1)
    for backend in ("kinematic", "pymunk"):
        env = make_env(ENV, {"backend": backend})
        for condition in suite.conditions:
            _, info = env.reset(seed=condition.seed, options=condition.reset_options())
            np.testing.assert_allclose(info["base_pose"], condition.base_pose, atol=1e-9)
            np.testing.assert_allclose(info["q"], condition.q, atol=1e-9)
            np.testing.assert_allclose(info["goal"], condition.goal, atol=1e-12)
        env.close()


def test_suite_round_trips_through_json_and_detects_tampering(tmp_path):
    suite = generate_suite(ENV, 2, seed=3, env_kwargs={"backend": "kinematic"})
    assert "backend" not in suite.env_kwargs
    suite.save(tmp_path / "suite.json")
    assert Suite.load(tmp_path / "suite.json") == suite
    data = read_json(tmp_path / "suite.json")
    data["conditions"][1]["options"]["goal"][0] += 1.0
    write_json(tmp_path / "suite.json", data)
    with pytest.raises(ValueError, match="fingerprint"):
        Suite.load(tmp_path / "suite.json")


def test_suite_refuses_bad_input():
    with pytest.raises(ValueError, match="episodes"):
        reset_seeds(0, -1)
    with pytest.raises(ValueError, match="cannot be stored"):
        generate_suite(ENV, 1, seed=0, env_kwargs={"robot": object()})


def test_log_ignores_and_trims_a_partial_last_line(tmp_path):
    path = tmp_path / "episodes.jsonl"
    with JsonLines(path) as log:
        log.append({"policy": "a", "episode": 0, "value": float("nan"), "big": float("inf")})
        log.append({"policy": "a", "episode": 1, "value": 1.5})
    with open(path, "ab") as stream:
        stream.write(b'{"policy": "a", "epis')  # a run killed mid-write
    lines = JsonLines(path).read()
    assert [line["episode"] for line in lines] == [0, 1]
    assert lines[0]["value"] is None and lines[0]["big"] == "inf"
    with JsonLines(path) as log:
        log.append({"policy": "a", "episode": 2})
    assert [json.loads(line)["episode"] for line in path.read_text().splitlines()] == [0, 1, 2]


def test_atomic_write_leaves_no_temporary_files(tmp_path):
    write_json(tmp_path / "x.json", {"a": 1})
    write_json(tmp_path / "x.json", {"a": 2})
    assert read_json(tmp_path / "x.json") == {"a": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


PATH_ENV = "mobman/PathFollow3R-v0"
DATA = Path(__file__).parent / "data"


def test_a_path_suite_records_and_replays_the_envs_initial_condition_exactly():
    suite = generate_suite(PATH_ENV, 2, seed=4)
    env = make_env(PATH_ENV, {"backend": "kinematic"})
    for condition in suite.conditions:
        assert set(condition.reset_options()) == {"base_pose", "q", "path_origin", "path_angle"}
        assert condition.goal is None
        _, drawn = env.reset(seed=condition.seed)
        drawn_path = env.unwrapped.render_state()["path"].copy()
        # replayed with another seed: the options alone must give the same start and the same placed path
        _, info = env.reset(seed=condition.seed + 1, options=condition.reset_options())
        assert info["initial_condition"] == drawn["initial_condition"] == condition.reset_options()
        np.testing.assert_array_equal(env.unwrapped.render_state()["path"], drawn_path)
        np.testing.assert_array_equal(info["goal"], drawn["goal"])
    env.close()


def test_a_format_1_suite_is_still_read_with_its_fingerprint_checked(tmp_path):
    # written by the format-1 code for Reach3R-v0, seed 5, two episodes
    old = Suite.load(DATA / "suite_format1.json")
    assert old == generate_suite(ENV, 2, seed=5)
    old.save(tmp_path / "suite.json")
    assert read_json(tmp_path / "suite.json")["format"] == 2 and Suite.load(tmp_path / "suite.json") == old
    data = read_json(DATA / "suite_format1.json")
    data["conditions"][0]["q"][0] += 0.1
    with pytest.raises(ValueError, match="fingerprint"):
        Suite.from_json(data)


def test_an_unknown_suite_format_or_malformed_options_are_refused():
    data = generate_suite(ENV, 1, seed=0).to_json()
    with pytest.raises(ValueError, match="unknown suite format 99"):
        Suite.from_json({**data, "format": 99})
    data["conditions"][0]["options"]["q"][0] = float("nan")
    with pytest.raises(ValueError, match="'q' must be finite"):
        Suite.from_json(data)
    with pytest.raises(ValueError, match="no reset options"):
        InitialCondition(0, 1, {})


def test_atomic_writes_respect_the_umask(tmp_path):
    previous = os.umask(0o027)
    try:
        storage.write_json(tmp_path / "a.json", {"x": 1})
        storage.atomic_write_bytes(tmp_path / "b.bin", b"x")
    finally:
        os.umask(previous)
    assert stat.S_IMODE(os.stat(tmp_path / "a.json").st_mode) == 0o640
    assert stat.S_IMODE(os.stat(tmp_path / "b.bin").st_mode) == 0o640


def test_a_second_process_cannot_take_a_held_folder_lock(tmp_path):
    script = (
        "import sys\nfrom mobman.eval import storage\n"
        "try:\n    with storage.exclusive_lock(sys.argv[1], 'results folder'):\n        pass\n"
        "except storage.FolderLockedError as error:\n    print(error)\n    sys.exit(3)\n"
    )
    with storage.exclusive_lock(tmp_path, "results folder"):
        held = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True)
    assert held.returncode == 3, held.stderr
    assert str(tmp_path) in held.stdout and f"pid {os.getpid()}" in held.stdout
    free = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True)
    assert free.returncode == 0, free.stdout + free.stderr


def test_every_file_of_a_results_folder_gets_the_mode_the_umask_gives(tmp_path):
    from mobman.eval.policies import parse_policy
    from mobman.eval.results import EPISODES_FILE, ResultsFolder
    from mobman.eval.runner import evaluate

    out = tmp_path / "out"
    previous = os.umask(0o027)
    try:
        evaluate(ENV, [parse_policy("pinv")], 2, out, env_kwargs={"backend": "kinematic"}, workers=1, progress=False)
        with open(out / EPISODES_FILE, "ab") as stream:
            stream.write(b"null\n")
        ResultsFolder(out).repair()  # writes episodes.damaged.jsonl and rewrites the log
    finally:
        os.umask(previous)
    files = [p for p in out.rglob("*") if p.is_file()]
    names = {p.relative_to(out).as_posix() for p in files}
    assert {".lock", "run.json", "suite.json", "episodes.jsonl", "episodes.damaged.jsonl", "summary.json"} <= names
    assert any(name.startswith("traces/") for name in names)
    assert {p.relative_to(out).as_posix(): oct(stat.S_IMODE(p.stat().st_mode)) for p in files} == {
        name: oct(0o640) for name in names
    }


def test_the_folder_lock_is_reentrant_in_one_process_and_released_by_the_outermost_block(tmp_path):
    script = (
        "import sys\nfrom mobman.eval import storage\n"
        "try:\n    with storage.exclusive_lock(sys.argv[1]):\n        pass\n"
        "except storage.FolderLockedError:\n    sys.exit(3)\n"
    )

    def other_process():
        return subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True).returncode

    with storage.exclusive_lock(tmp_path, "results folder"):
        with storage.exclusive_lock(os.path.relpath(tmp_path), "results folder"):  # spelled otherwise
            pass
        assert other_process() == 3  # the inner block's end released nothing
    assert other_process() == 0
