import sys
import uuid

import pytest

from mobman.envs.ids import make_env, resolve_env_id, split_env_id
from mobman.eval.cli import main
from mobman.eval.policies import parse_policy
from mobman.eval.results import EPISODES_FILE, ResultsFolder
from mobman.eval.runner import evaluate
from mobman.eval.storage import JsonLines, read_json
from mobman.eval.summary import write_summary
from mobman.training.environment import check_env_kwargs, default_vec_env

KINEMATIC = {"backend": "kinematic"}


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """A module of the user's on ``sys.path`` that registers its own id wrapping a mobman entry point.

    Importing it appends a line to ``imports.txt``, so a test can tell whether something imported it.
    """
    name = f"user_envs_{uuid.uuid4().hex[:8]}"
    env_name = f"{name}/MyReach-v0"
    marker = tmp_path / "imports.txt"
    (tmp_path / "modules").mkdir()
    (tmp_path / "modules" / f"{name}.py").write_text(
        "import gymnasium as gym\n"
        "import mobman.envs\n"
        f"with open({str(marker)!r}, 'a') as stream:\n"
        "    stream.write('imported\\n')\n"
        "spec = gym.spec('mobman/Reach3R-v0')\n"
        f"gym.register(id={env_name!r}, entry_point=spec.entry_point, kwargs=dict(spec.kwargs),\n"
        "             max_episode_steps=40)\n"
    )
    (tmp_path / "modules" / "broken_envs_mod.py").write_text("raise RuntimeError('boom in user code')\n")
    monkeypatch.syspath_prepend(str(tmp_path / "modules"))
    yield name, env_name, marker
    sys.modules.pop(name, None)
    sys.modules.pop("broken_envs_mod", None)
    import gymnasium as gym

    gym.registry.pop(env_name, None)


def test_a_users_module_id_is_resolved_by_the_harness_and_by_training(user_module):
    name, env_name, _ = user_module
    spec = resolve_env_id(f"{name}:{env_name}")
    assert spec.id == env_name and spec.max_episode_steps == 40
    assert default_vec_env(f"{name}:{env_name}") == "dummy"  # training resolves it too (no vector entry point)
    observation_space, _ = check_env_kwargs(f"{name}:{env_name}", KINEMATIC)
    assert observation_space.shape == make_env("mobman/Reach3R-v0", KINEMATIC).observation_space.shape
    env = make_env(f"{name}:{env_name}", KINEMATIC)
    assert env.spec.id == env_name
    env.close()


def test_bad_ids_name_the_module_or_the_id_and_list_the_mobman_ids(user_module):
    with pytest.raises(ValueError, match="cannot import module 'no_such_user_module'"):
        resolve_env_id("no_such_user_module:my/Id-v0")
    with pytest.raises(ValueError, match="module 'broken_envs_mod'.*boom in user code"):
        make_env("broken_envs_mod:my/Id-v0")
    with pytest.raises(ValueError, match="registers no such id.*mobman/Reach3R-v0"):
        default_vec_env("mobman.envs:my/Nope-v0")
    with pytest.raises(ValueError, match="unknown env id 'my/Nope-v0'.*mobman/Reach3R-v0"):
        check_env_kwargs("my/Nope-v0", {})
    for bad in ("a:b:c", ":x", "x:", "", None):
        with pytest.raises(ValueError, match="env id"):
            split_env_id(bad)


def test_mobman_eval_runs_a_users_id_and_stores_it_as_given(user_module, tmp_path, capsys):
    name, env_name, _ = user_module
    out = tmp_path / "out"
    argv = ["--policy", "pinv", "--env", f"{name}:{env_name}", "--episodes", "2", "--workers", "1"]
    argv += ["--env-kwargs", "backend=kinematic", "--out", str(out), "--no-report", "--no-progress"]
    status = main(argv)
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert read_json(out / "run.json")["env_id"] == f"{name}:{env_name}"
    assert read_json(out / "suite.json")["env_id"] == f"{name}:{env_name}"
    assert len(JsonLines(out / EPISODES_FILE).read()) == 2


def test_reading_a_results_folder_back_imports_no_module(user_module, tmp_path):
    name, env_name, marker = user_module
    env_id = f"{name}:{env_name}"
    evaluate(env_id, [parse_policy("pinv")], 2, tmp_path / "out", env_kwargs=KINEMATIC, workers=1, progress=False)
    assert marker.read_text().count("imported") == 1
    sys.modules.pop(name)
    marker.unlink()
    state = ResultsFolder(tmp_path / "out").load()
    assert state.env_id == env_id
    assert len(ResultsFolder(tmp_path / "out").completed(state.suite)) == 2
    write_summary(tmp_path / "out")
    assert name not in sys.modules and not marker.exists()
