"""
Smoke run of experiments/lunar_lander.py (docs/beyond_the_thesis.md): train, contributions and report on a few
thousand steps.
"""

import importlib.util
import json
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
    # a longer final evaluation extends the 20-episode one (the same 20 environments, more episodes each)
    longer = script.final_evaluation("bdqn_c1000_geo", 0, tmp_path, episodes=40)
    assert len(longer["returns"]) == 40 and (tmp_path / "bdqn_c1000_geo-s0-final40.json").exists()
    first = json.loads((tmp_path / "bdqn_c1000_geo-s0-final.json").read_text())["returns"]
    assert set(first) <= set(longer["returns"])
    with pytest.raises(ValueError, match="multiple of 20"):
        script.final_evaluation("bdqn_c1000_geo", 0, tmp_path, episodes=30)
    script.contributions("bdqn_c1000_geo", 0, tmp_path)
    contributions = pd.read_csv(tmp_path / "bdqn_c1000_geo-s0-contributions.csv")
    assert contributions[contributions["kind"] == "member"]["member"].tolist() == [1, 2, 3]  # 2 members, the residual
    script.report(tmp_path, publish=False)
    assert (tmp_path / "summary.md").exists() and (tmp_path / "beyond_contributions_bdqn_c1000_geo_s0.png").exists()


def test_reported_configurations_are_the_zoo_blocks():
    # what docs/beyond_the_thesis.md reports on seeds 0-4 is what `sb3-bdqn train --env LunarLander-v3` runs
    from sb3_bdqn.experiments import RunSpec, resolve_hyperparams

    script = _script()
    assert script.REPORTED == ("bdqn_c2500_g16", "bdqn_c2500_g8", "dqn_g4")
    bdqn = script._kwargs("bdqn_zoo")[3]
    # the same settings; the Zoo block leaves exploration_schedule_type at its default, "linear"
    assert {**bdqn, "exploration_schedule_type": "linear"} == script._kwargs(script.REPORTED[0])[3]
    assert bdqn["gradient_steps"] == 16 and bdqn["target_update_interval"] == 2500
    _, dqn_block, _ = resolve_hyperparams(RunSpec("dqn_baseline", env_id="LunarLander-v3"))
    dqn = script._kwargs("dqn_g4")[3]
    assert {**dqn_block, "exploration_schedule_type": "linear"} == dqn
    shared = ("learning_rate", "batch_size", "buffer_size", "gamma", "exploration_fraction", "policy_kwargs")
    assert {key: bdqn[key] for key in shared} == {key: dqn[key] for key in shared}


def test_report_goal_plot(tmp_path):
    script = _script()
    rows = [
        dict(
            config=config,
            seed=seed,
            steps=steps,
            score=score + seed,
            score_min=0.0,
            score_max=0.0,
            n_members=1,
            landings=0,
            wall_time_s=1.0,
            train_time_s=1.0,
        )
        for config, score in (("bdqn_c2500_g16", 100.0), ("dqn_g4", 150.0))
        for seed in (0, 1, 100)
        for steps in (10_000, 20_000)
    ]
    out = tmp_path / "runs"
    out.mkdir()
    pd.DataFrame(rows).to_csv(out / "all-s0.csv", index=False)
    script.report(out, publish=False)
    summary = (out / "summary.md").read_text()
    # the search seed in a table of its own, never averaged with the reporting seeds
    search, others = summary.split("## Other seeds")
    assert "## Search seed (100)" in search and "| bdqn_c2500_g16 | 100 | 20000 |" in search
    assert "| bdqn_c2500_g16 | 0 1 | 20000 |" in others
    # the search seed's curves and the reporting seeds' (0 and 1 of 0-4 here)
    assert (out / "beyond_lunar_search.png").exists() and (out / "beyond_lunar_lander.png").exists()
