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
