"""
A plain install as a new user gets it: the wheel of this checkout in a new virtual environment (after torch, the CPU
build), no extras. ``sb3-bdqn train``, ``enjoy`` and ``record-video`` and the quickstart work there; the heavy
dependencies of the research and of Box2D are not installed, and what needs them says which extra to install.
"""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# A tiny, quickly trained BDQN
TINY = ["policy_kwargs:dict(net_arch=[8])", "target_update_interval:100", "learning_starts:32", "batch_size:32"]

pytestmark = pytest.mark.slow


def _run(*args: str | Path, cwd: Path, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    # Only the new environment: nothing from this checkout on the path
    env = {key: value for key, value in os.environ.items() if key not in ("PYTHONPATH", "VIRTUAL_ENV")}
    result = subprocess.run([str(arg) for arg in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    if check and result.returncode != 0:
        raise AssertionError(f"{args} exited with {result.returncode}:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}")
    return result


@pytest.fixture(scope="module")
def venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A new virtual environment with torch (CPU) and this checkout's wheel, nothing else."""
    work = tmp_path_factory.mktemp("install")
    _run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", work, REPO, cwd=work)
    (wheel,) = work.glob("sb3_bdqn-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert any(name.endswith(".dist-info/licenses/LICENSE") for name in names), names
    # the algorithm only: the research (research/, its tests) stays in the repository
    assert not [name for name in names if name.startswith(("research/", "tests/")) or "/experiments/" in name], names
    _run(sys.executable, "-m", "venv", work / "venv", cwd=work)
    pip = [work / "venv" / "bin" / "python", "-m", "pip", "install", "-q"]
    _run(*pip, "torch==2.13.0", cwd=work)  # the CPU build, before anything can ask for another one
    _run(*pip, wheel, cwd=work)
    return work / "venv"


def test_plain_install_is_light(venv: Path, tmp_path: Path) -> None:
    listing = _run(venv / "bin" / "python", "-m", "pip", "list", "--format", "json", cwd=tmp_path).stdout
    installed = {entry["name"].lower() for entry in json.loads(listing)}
    assert {"sb3-bdqn", "stable_baselines3", "rl_zoo3", "requests", "matplotlib", "tensorboard"} <= installed
    assert not {"scipy", "pandas", "ray", "box2d", "seaborn", "rliable"} & installed
    license_text = _run(venv / "bin" / "python", "-c", _LICENSE, cwd=tmp_path).stdout
    assert license_text.startswith("MIT License")
    location = _run(venv / "bin" / "python", "-c", "import sb3_bdqn; print(sb3_bdqn.__file__)", cwd=tmp_path).stdout
    assert location.startswith(str(venv))


_LICENSE = "from importlib.metadata import distribution; d = distribution('sb3-bdqn'); print(d.read_text('licenses/LICENSE'))"


def test_train_enjoy_record_video(venv: Path, tmp_path: Path) -> None:
    command = venv / "bin" / "sb3-bdqn"
    common = ["--algo", "bdqn", "--env", "CartPole-v1", "-f", tmp_path / "logs"]
    _run(command, "train", *common, "-n", "300", "--seed", "0", "--eval-freq", "-1", "-params", *TINY, cwd=tmp_path)
    assert (tmp_path / "logs" / "bdqn" / "CartPole-v1_1" / "CartPole-v1.zip").is_file()
    enjoy = _run(command, "enjoy", *common, "-n", "300", "--no-render", cwd=tmp_path).stdout
    assert "Episode Reward" in enjoy
    _run(command, "record-video", *common, "-n", "20", "-o", tmp_path / "videos", cwd=tmp_path)
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert video.stat().st_size > 1000
    # The experiments run from a clone of the repository: one line that says so
    result = _run(command, "experiment", "--list", cwd=tmp_path, check=False)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "python -m research" in result.stderr
    # What needs an extra says which, in one line
    result = _run(command, "plot_train", *common, cwd=tmp_path, check=False)
    assert result.stderr.strip().splitlines()[-1].endswith("pip install 'sb3-bdqn[plots]'")


def test_quickstart(venv: Path, tmp_path: Path) -> None:
    args = ["--out", tmp_path / "quickstart", "--n-timesteps", "400", "--n-eval-episodes", "1", "--no-progress-bar"]
    output = _run(venv / "bin" / "python", "-m", "sb3_bdqn.quickstart", *args, cwd=tmp_path).stdout
    assert "greedy score" in output
    summary = json.loads((tmp_path / "quickstart" / "summary.json").read_text())
    assert summary["n_timesteps"] == 400 and summary["n_members"] == 2
    assert (tmp_path / "quickstart" / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"
