"""Smoke run of experiments/lunar_lander.py (issue 9): train, contributions and report on a few thousand steps."""

import importlib.util
from pathlib import Path

import pandas as pd
import pytest

pytest.importorskip("Box2D")

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "lunar_lander.py"


def _script():
    spec = importlib.util.spec_from_file_location("lunar_lander_experiment", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_lunar_lander_smoke(tmp_path):
    script = _script()
    # the residual schedule's configuration: C = 1000 and learning from step 1000, so merges at 2000 and 3000
    script.train("bdqn_c1000_geo", seed=0, steps=3200, eval_every=3200, out=tmp_path)
    rows = pd.read_csv(tmp_path / "bdqn_c1000_geo-s0.csv")
    assert rows["steps"].tolist() == [3200]
    assert rows["n_members"].iloc[-1] == 2
    script.train("bdqn_c1000_geo", seed=0, steps=3200, eval_every=3200, out=tmp_path)  # finished: not rerun
    script.contributions("bdqn_c1000_geo", 0, tmp_path)
    contributions = pd.read_csv(tmp_path / "bdqn_c1000_geo-s0-contributions.csv")
    assert contributions[contributions["kind"] == "member"]["member"].tolist() == [1, 2, 3]  # 2 members, the residual
    script.report(tmp_path, publish=False)
    assert (tmp_path / "summary.md").exists() and (tmp_path / "beyond_contributions_bdqn_c1000_geo_s0.png").exists()
