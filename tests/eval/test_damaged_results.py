import json
import shutil

import pytest

from mobman.eval.cli import main
from mobman.eval.policies import parse_policy
from mobman.eval.results import DAMAGED_FILE, EPISODES_FILE, ResultsFolder
from mobman.eval.runner import evaluate
from mobman.eval.storage import DamagedLogError, JsonLines
from mobman.eval.summary import write_summary

ENV = "mobman/Reach3R-v0"
KINEMATIC = {"backend": "kinematic"}
PINV = parse_policy("pinv")
EPISODES = 4


def run(out):
    return evaluate(ENV, [PINV], EPISODES, out, seed=3, env_kwargs=KINEMATIC, workers=1, progress=False)


@pytest.fixture(scope="module")
def clean_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "out"
    run(out)
    return out


def without_timing(line):
    return {k: v for k, v in line.items() if k != "us_per_action"}


def with_a_field(key, value):
    def damage(raw):
        record = json.loads(raw)
        record[key] = value
        return json.dumps(record).encode() + b"\n"

    return damage


def without_policy(raw):
    record = json.loads(raw)
    del record["policy"]
    return json.dumps(record).encode() + b"\n"


DAMAGE = {
    "cut mid-line": (lambda raw: raw[: len(raw) // 2] + b"\n", "not valid JSON"),
    "binary garbage": (lambda raw: b"\x80\xfe\x00\x13garbage\xff\n", "not UTF-8"),
    "null": (lambda raw: b"null\n", "a JSON null, not an object"),
    "a list": (lambda raw: b"[1, 2, 3]\n", "a JSON list, not an object"),
    "no policy": (without_policy, "no 'policy'"),
    "a metric of the wrong type": (with_a_field("success", "yes"), "metric 'success' is 'yes'"),
    "an episode of the wrong type": (with_a_field("episode", "1"), "'episode' is '1'"),
}


def damaged_copy(clean_folder, tmp_path, kind):
    out = tmp_path / "out"
    shutil.copytree(clean_folder, out)
    log = out / EPISODES_FILE
    raws = log.read_bytes().splitlines(keepends=True)
    damage, _ = DAMAGE[kind]
    raws[1] = damage(raws[1])
    log.write_bytes(b"".join(raws))
    return out, raws


@pytest.mark.parametrize("kind", list(DAMAGE))
def test_every_reader_names_the_file_the_line_and_the_damage(clean_folder, tmp_path, kind):
    out, _ = damaged_copy(clean_folder, tmp_path, kind)
    expected = DAMAGE[kind][1]

    def files():  # the lock file records its latest holder, which is no result
        return {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and p.name != ".lock"}

    before = files()
    readers = {
        "completed": lambda: ResultsFolder(out).completed(ResultsFolder(out).load().suite),
        "summary": lambda: write_summary(out),
        "resume": lambda: run(out),
    }
    for name, read in readers.items():
        with pytest.raises(DamagedLogError) as error:
            read()
        message = str(error.value)
        assert f"{out / EPISODES_FILE}: line 2 is damaged" in message, name
        assert expected in message, name
        assert f"mobman-eval repair {out}" in message, name
    assert files() == before


@pytest.mark.parametrize("kind", ["binary garbage", "no policy"])
def test_repair_keeps_the_damaged_line_and_a_resume_reruns_exactly_that_episode(clean_folder, tmp_path, kind):
    out, raws = damaged_copy(clean_folder, tmp_path, kind)
    original = JsonLines(clean_folder / EPISODES_FILE).read()
    result = ResultsFolder(out).repair()
    assert result["damaged"] == [2] and result["kept"] == EPISODES - 1
    assert (out / DAMAGED_FILE).read_bytes() == raws[1]
    assert (out / EPISODES_FILE).read_bytes() == b"".join(raws[:1] + raws[2:])
    run(out)
    resumed = JsonLines(out / EPISODES_FILE).read()
    assert [line["episode"] for line in resumed] == [0, 2, 3, 1]
    assert (out / EPISODES_FILE).read_bytes().startswith(b"".join(raws[:1] + raws[2:]))
    assert without_timing(resumed[-1]) == without_timing(original[1])
    # a second repair of a clean log moves nothing and keeps what was moved before
    assert ResultsFolder(out).repair()["damaged"] == []
    assert (out / DAMAGED_FILE).read_bytes() == raws[1]


def test_a_partial_last_line_is_still_no_damage_and_repair_sets_it_aside(clean_folder, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(clean_folder, out)
    log = out / EPISODES_FILE
    raws = log.read_bytes().splitlines(keepends=True)
    log.write_bytes(b"".join(raws[:-1]) + raws[-1][:20])  # a run killed mid-write
    assert len(ResultsFolder(out).completed(ResultsFolder(out).load().suite)) == EPISODES - 1
    result = ResultsFolder(out).repair()
    assert result == {**result, "damaged": [], "partial_last_line": True, "kept": EPISODES - 1}
    assert (out / DAMAGED_FILE).read_bytes() == raws[-1][:20] + b"\n"
    assert log.read_bytes() == b"".join(raws[:-1])


def test_the_command_line_reports_damage_and_repairs_it(clean_folder, tmp_path, capsys):
    out, _ = damaged_copy(clean_folder, tmp_path, "null")
    argv = ["--policy", "pinv", "--episodes", str(EPISODES), "--seed", "3", "--workers", "1"]
    argv += ["--env-kwargs", "backend=kinematic", "--out", str(out), "--no-report", "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "line 2 is damaged: a JSON null" in err and "mobman-eval repair" in err and "Traceback" not in err
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "line 2 is damaged: a JSON null" in err and "mobman-eval repair" in err
    assert main(["repair", str(out)]) == 0
    assert "moved damaged lines 2" in capsys.readouterr().out
    assert main(argv) == 0
    assert len(JsonLines(out / EPISODES_FILE).read()) == EPISODES
    assert main(["repair", str(tmp_path / "nowhere")]) == 2
    assert "no such directory" in capsys.readouterr().err
    assert not (tmp_path / "nowhere").exists()


def test_reading_a_damaged_log_names_the_file_and_line(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_bytes(b'{"a": 1}\n[]\n{"a": 2}\n{"a"\n')
    with pytest.raises(ValueError, match=r"log.jsonl: line 2 is damaged: a JSON list.*1 more damaged lines: 4"):
        JsonLines(path).read()
