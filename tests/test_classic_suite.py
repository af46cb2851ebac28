"""The classic-suite benchmark's scripts: a run's record, the tidy data files and the page recomputed from them."""

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

import classic_report  # noqa: E402
import classic_suite  # noqa: E402

TINY = {"n_timesteps": 400, "learning_starts": 64, "buffer_size": 1000, "train_freq": 16, "gradient_steps": 4}


@pytest.mark.parametrize("arm", ["dqn", "bdqn"])
def test_run_records_scores_compute_and_curve(tmp_path: Path, arm: str) -> None:
    extra = dict(TINY, target_update_interval=64, policy_kwargs="dict(net_arch=[8])")
    folder = classic_suite.run(arm, "CartPole-v1", 3, tmp_path, extra=extra)
    record = json.loads((folder / "run.json").read_text())
    assert folder == tmp_path / arm / "CartPole-v1_3"
    assert (record["arm"], record["env_id"], record["seed"]) == (arm, "CartPole-v1", 3)
    assert record["env_steps"] == 400
    # a train call every 16 steps from step 64 on, 4 gradient steps each
    assert record["gradient_steps"] == 4 * (400 - 64) // 16
    assert len(record["final_returns"]) == classic_suite.FINAL_EPISODES
    assert record["final_mean"] == pytest.approx(np.mean(record["final_returns"]), abs=0.01)
    assert record["train_cpu_s"] > 0 and record["train_wall_s"] > 0
    assert (record["n_members"] > 0) == (arm == "bdqn")
    curve = np.load(folder / "evaluations.npz")
    assert curve["timesteps"].tolist() == list(range(40, 401, 40))
    assert curve["results"].shape == (classic_suite.N_CURVE_POINTS, classic_suite.CURVE_EPISODES)
    # a finished run is not rerun
    mtime = (folder / "run.json").stat().st_mtime_ns
    classic_suite.run(arm, "CartPole-v1", 3, tmp_path, extra=extra)
    assert (folder / "run.json").stat().st_mtime_ns == mtime


def test_arm_settings_apply_overrides() -> None:
    algo, block = classic_suite.arm_settings("dqn_gs", "CartPole-v1")
    assert algo == "dqn" and block["gradient_steps"] == 512 and block["policy_kwargs"] == "dict(net_arch=[256, 256])"
    algo, block = classic_suite.arm_settings("bdqn", "CartPole-v1", {"seed_note": 1})
    assert algo == "bdqn" and block["target_update_interval"] == 256 and block["seed_note"] == 1


def _synthetic_runs(rng: np.random.Generator) -> tuple[pd.DataFrame, pd.DataFrame]:
    rows, curves = [], []
    for env_id in classic_suite.ENVS:
        for arm, level in (("dqn", 1.0), ("bdqn", 0.5)):
            for seed in (*classic_suite.REPORT_SEEDS, 100):
                score = classic_suite.RANDOM_SCORE[env_id] + level * (
                    classic_suite.ZOO_DQN_SCORE[env_id] - classic_suite.RANDOM_SCORE[env_id]
                )
                rows.append(
                    dict(
                        arm=arm,
                        env_id=env_id,
                        seed=seed,
                        final_mean=score + rng.normal(),
                        env_steps=1000,
                        gradient_steps=500 if arm == "dqn" else 2000,
                        train_wall_s=10.0,
                        train_cpu_s=9.0,
                        n_members=0 if arm == "dqn" else 4,
                        start_value_predicted=1.0,
                        start_value_returned=1.5,
                    )
                )
                curves += [dict(arm=arm, env_id=env_id, seed=seed, timestep=t, mean_return=score) for t in (500, 1000)]
    return pd.DataFrame(rows), pd.DataFrame(curves)


def test_report_recomputes_the_page_from_the_data(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    runs, curves = _synthetic_runs(np.random.default_rng(0))
    runs.to_csv(tmp_path / "classic_suite_runs.csv", index=False)
    curves.to_csv(tmp_path / "classic_suite_curves.csv", index=False)
    page = tmp_path / "benchmark.md"
    page.write_text(
        f"# head\n\n{classic_report.STATUS_BEGIN}\nold\n{classic_report.STATUS_END}\n\n"
        f"{classic_report.BEGIN}\nold\n{classic_report.END}\n\n## Why\n"
    )
    monkeypatch.setattr(classic_report, "REPO", tmp_path)
    (tmp_path / "docs" / "images").mkdir(parents=True)
    classic_report.main(["--data", str(tmp_path), "--page", str(page)])
    text = page.read_text()
    assert text.startswith("# head") and text.endswith("## Why\n") and "old" not in text
    # the search seed is left out: 5 reporting seeds per arm
    assert "| dqn | CartPole-v1 |" in text and "| 5 |" in text
    # DQN at RL Zoo's score everywhere, BDQN halfway: goal not reached, behind DQN
    assert text.count("goal not reached") == 4 and text.count("BDQN is behind DQN") == 4
    assert "**Goal not reached: BDQN reaches RL Zoo's DQN bar on 0 of 4 environments.**" in text
    table = classic_report.score_table(runs[runs.seed < 100])
    bdqn = table[(table.algo == "bdqn") & (table.env_id == "CartPole-v1")].iloc[0]
    assert bdqn.gradient_steps_per_env_step == 2.0 and bdqn.value_error == pytest.approx(-0.5)
    # the IQM of normalised scores: about 1 for DQN, 0.5 for BDQN
    iqm = {
        line.split("|")[1].strip(): float(line.split("|")[2])
        for line in text.splitlines()
        if "| [" in line and "IQM" not in line and line.count("|") == 4
    }
    assert iqm["dqn"] == pytest.approx(1.0, abs=0.02) and iqm["bdqn"] == pytest.approx(0.5, abs=0.02)
    for image in ("benchmark_curves.png", "benchmark_profile.png"):
        assert (tmp_path / "docs" / "images" / image).stat().st_size > 10_000


def test_bootstrap_interval_covers_the_mean() -> None:
    rng = np.random.default_rng(0)
    values = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    low, high = classic_report.bootstrap_mean_ci(values, rng)
    assert low < 3.0 < high and 1.0 <= low and high <= 5.0
    assert np.isnan(classic_report.bootstrap_mean_ci(values[:1], rng)[0])
