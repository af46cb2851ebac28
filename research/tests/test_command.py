"""``python -m research`` from the repository root: the experiments' listing, and a closed pipe."""

import os
import subprocess
import sys
from pathlib import Path

from research.harness.registry import EXPERIMENTS

ROOT = Path(__file__).resolve().parents[2]


def test_list_from_the_repository_root() -> None:
    done = subprocess.run([sys.executable, "-m", "research", "--list"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    listed = {line.split()[0] for line in done.stdout.splitlines() if line.strip()}
    assert set(EXPERIMENTS) <= listed


def test_list_into_a_closed_pipe() -> None:
    # `python -m research --list | head -1`: the reader is gone before the listing is written
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        result = subprocess.run(
            [sys.executable, "-m", "research", "--list"], cwd=ROOT, stdout=write_end, stderr=subprocess.PIPE, timeout=120
        )
    finally:
        os.close(write_end)
    assert result.returncode == 0 and b"BrokenPipeError" not in result.stderr, result.stderr.decode()


def test_without_the_research_extra_a_message_and_status_2(tmp_path: Path) -> None:
    # pandas hidden, as where the extra is not installed
    blocker = tmp_path / "sitecustomize.py"
    blocker.write_text("import sys\nsys.modules['pandas'] = None\n")  # find_spec sees no pandas, import fails
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"}
    done = subprocess.run(
        [sys.executable, "-m", "research", "--list"], cwd=ROOT, capture_output=True, text=True, timeout=120, env=env
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert done.stderr.strip() == (
        "python -m research needs the 'research' extra (no module 'pandas'): pip install 'sb3-bdqn[research]' "
        "(or make study, which sets up .venv)"
    )
