"""examples/minatar_breakout.py (docs/results_images.md): a run's scores, resumption, the figure and its data."""

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("minatar")

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "minatar_breakout.py"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _example():
    spec = importlib.util.spec_from_file_location("minatar_breakout_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_minatar_example(tmp_path):
    example = _example()
    args = ["--steps", "200", "--seeds", "0", "--eval-every", "100", "--eval-episodes", "2", "--out", str(tmp_path)]
    example.main(args)
    results = {algo: json.loads((tmp_path / f"{algo}_0.json").read_text()) for algo in ("bdqn", "dqn")}
    for algo, result in results.items():
        # greedy scores at step 0 and every 100 steps; Breakout's returns are whole bricks
        assert result["algo"] == algo and result["seed"] == 0 and result["steps"] == [0, 100, 200]
        assert len(result["scores"]) == 3 and all(score >= 0 and (2 * score).is_integer() for score in result["scores"])
    # BDQN merges every C = 2000 steps of the Zoo block: none yet; DQN has no members
    assert results["bdqn"]["members"] == [0, 0, 0] and results["dqn"]["members"] == [0, 0, 0]
    stamp = (tmp_path / "bdqn_0.json").stat().st_mtime_ns
    example.main(args)  # finished runs are skipped
    assert (tmp_path / "bdqn_0.json").stat().st_mtime_ns == stamp
    example.main(["--plot", "--out", str(tmp_path)])
    assert (tmp_path / "minatar_breakout.png").read_bytes().startswith(PNG_MAGIC)
    combined = json.loads((tmp_path / "minatar_breakout.json").read_text())
    assert [(run["algo"], run["seed"]) for run in combined] == [("bdqn", 0), ("dqn", 0)]
    example.main(["--plot", "--out", str(tmp_path)])  # the combined file is not read back as a run
    assert len(json.loads((tmp_path / "minatar_breakout.json").read_text())) == 2
