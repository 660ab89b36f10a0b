"""The wheel holds every sub-package under the one mobman namespace, and nothing at the top level."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = {
    "envs": "mobman/envs",
    "controllers": "mobman/controllers",
    "training": "mobman/training",
    "eval": "mobman/eval",
}


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (wheel,) = out.glob("mobman-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        return set(archive.namelist())


def test_every_package_folder_on_disk_is_in_the_wheel(wheel_names):
    for folder, package in FOLDERS.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            relative = init.relative_to(ROOT / folder).as_posix()
            assert f"{package}/{relative}" in wheel_names, f"{folder}/{relative} is missing from the wheel"
        for module in (ROOT / folder).rglob("*.py"):
            relative = module.relative_to(ROOT / folder).as_posix()
            assert f"{package}/{relative}" in wheel_names, f"{folder}/{relative} is missing from the wheel"


def test_no_top_level_envs_or_eval_package_and_data_files_ship(wheel_names):
    tops = {name.split("/")[0] for name in wheel_names}
    assert not tops & {"envs", "controllers", "training", "eval", "tests"}
    assert any(name.startswith("mobman/training/hyperparams/") and name.endswith(".yml") for name in wheel_names)
