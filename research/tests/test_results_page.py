"""
The results page's arms, seeds and data: what each arm's constructor gets, the held-out reporting seeds, the per-run
data files, and ``python -m research report`` recomputing the page's sections from them.
"""

import json
import math
import re
import shutil
from pathlib import Path
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import pytest

from sb3_bdqn import BDQN, BaselineDQN
from research.harness.cli import main as research_main
from sb3_bdqn.envs import LUNAR_LANDER_ID, MOUNTAIN_CAR_ID, PENDULUM_SWING_UP_ID
from research.harness import arms as arms_module
from research import resolve_hyperparams
from research.harness.arms import ALGORITHM_2, arm_label, comparison_arms, comparisons
from research.harness.data import read_data, tidy_rows, write_data
from research.studies.learning_quality import PENDULUM_DEFAULTS
from research.report.lunar_lander_report import LUNAR_SEARCH_FIGURES, draw_lunar_lander_search
from research.studies.lunar_lander_search import write_run_files
from research.harness.cli import main as experiment_main
from research.report.published import Published
from research.harness.registry import EXPERIMENTS, publish_rerun, reproducing_command, run_experiment
from research.report.results_page import (
    BEGIN,
    END,
    render,
    replace_sections,
    rerun_text,
    section_names,
    update_page,
)
from research.harness.runner import ROW_COLUMNS, RunSpec, seed_text
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci, wall_times_per_arm
from research.report.verdicts import interval, mean_text

DOCS = Path(__file__).resolve().parents[2] / "docs"
DOCS = Path(__file__).resolve().parents[2] / "docs"
PENDULUM_FIGURES = ("model-complexity", "update-rate", "double", "value-function", "per")


def _kwargs(arm, hidden=10, env_id=PENDULUM_SWING_UP_ID):
    return resolve_hyperparams(RunSpec(arm.algo, hidden=hidden, overrides=arm.overrides, env_id=env_id))[1]


# ----------------------------------------------------------------------------------------------------------- arms


def test_pendulum_arms_and_what_their_constructors_get():
    arms = {arm.key: arm for arm in comparison_arms(PENDULUM_SWING_UP_ID)}
    assert list(arms) == ["bdqn_alg2", "bdqn", "dqn_gs2", "dqn"]
    kwargs = {key: _kwargs(arm) for key, arm in arms.items()}
    # Algorithm 2 as written: a default-initialised residual, a fresh Adam every merge, merge step 1, no clipping,
    # the Huber loss, one gradient step per environment step; Table 4.1 from the block
    alg2 = kwargs["bdqn_alg2"]
    assert alg2["policy_kwargs"] == dict(net_arch=[10], residual_init="default", reset_optimizer=True, shrinkage=1.0)
    assert (alg2["max_grad_norm"], alg2["loss"], alg2["gradient_steps"], alg2["train_freq"]) == (None, "huber", 1, 1)
    # the project's defaults: the block as it is (zero output layer, 2 gradient steps, no clipping)
    bdqn = kwargs["bdqn"]
    assert bdqn["policy_kwargs"] == dict(net_arch=[10], residual_init="zero_output")
    assert (bdqn["gradient_steps"], bdqn["max_grad_norm"]) == (2, None)
    shared = ("learning_rate", "batch_size", "buffer_size", "gamma", "target_update_interval", "exploration_decay")
    assert {key: alg2[key] for key in shared} == {key: bdqn[key] for key in shared}
    # DQN at BDQN's 2 gradient steps is the thesis' DQN with that one change
    assert kwargs["dqn_gs2"] == {**kwargs["dqn"], "gradient_steps": 2} and kwargs["dqn"]["gradient_steps"] == 1
    assert [arm.gradient_steps for arm in arms.values()] == [1, 2, 2, 1]
    # the constructors: what the models are built with
    env = "sb3_bdqn/PendulumSwingUp-v0"
    model = BDQN(env=env, **{**alg2, "buffer_size": 1000})
    assert model.policy.residual_init == "default" and model.policy.reset_optimizer and model.policy.shrinkage == 1.0
    assert model.max_grad_norm is None and model.gradient_steps == 1 and model.loss == "huber"
    dqn = BaselineDQN(env=env, **{**kwargs["dqn_gs2"], "buffer_size": 1000})
    assert dqn.gradient_steps == 2 and dqn.target_update_interval == 200


def test_comparisons_pair_equal_gradient_steps():
    pendulum = comparison_arms(PENDULUM_SWING_UP_ID)
    assert comparisons(pendulum) == [("bdqn_alg2", "dqn", True), ("bdqn", "dqn_gs2", True), ("bdqn", "dqn", False)]
    # Mountain Car and Lunar Lander: both blocks take one gradient step, so DQN at BDQN's steps is the thesis' DQN
    for env_id in (MOUNTAIN_CAR_ID, LUNAR_LANDER_ID):
        arms = comparison_arms(env_id)
        assert [arm.key for arm in arms] == ["bdqn_alg2", "bdqn", "dqn"]
        assert comparisons(arms) == [("bdqn_alg2", "dqn", True), ("bdqn", "dqn", True)]
        assert _kwargs(arms[0], 50, env_id)["policy_kwargs"]["residual_init"] == "default"
    assert ALGORITHM_2["gradient_steps"] == 1


def test_arms_refuse_blocks_without_integer_steps(monkeypatch):
    monkeypatch.setattr(arms_module, "load_hyperparams", lambda algo, env_id: dict(train_freq=(1, "episode")))
    with pytest.raises(ValueError, match="train_freq"):
        comparison_arms(PENDULUM_SWING_UP_ID)


# ---------------------------------------------------------------------------------------------------------- seeds


def test_pendulum_figures_report_on_held_out_seeds():
    assert PENDULUM_DEFAULTS.seeds == tuple(range(10)) and PENDULUM_DEFAULTS.study == "learning-quality"
    for name in PENDULUM_FIGURES:
        experiment = EXPERIMENTS[name]
        assert experiment.chosen == (PENDULUM_DEFAULTS,)
        assert list(experiment.seeds("full")) == list(range(10, 20))
        specs = experiment.specs("full")
        assert {spec.seed for spec in specs} == set(range(10, 20))
        plan = experiment.seed_plan(specs)
        assert plan["held_out"] and plan["reporting_seeds"] == list(range(10, 20)) and plan["chosen"][0]["held_out"]
        # the seeds that chose the defaults: allowed, but not held out
        assert not experiment.seed_plan(experiment.specs("full", seeds=2, first_seed=9))["held_out"]
    # another environment: its seeds 0-9 chose nothing
    sparse = EXPERIMENTS["sparse-rewards"]
    assert list(sparse.seeds("full")) == list(range(10)) and sparse.seed_plan(sparse.specs("full"))["held_out"]
    # the study itself reports its grid on the seeds that chose it
    study = EXPERIMENTS["learning-quality"]
    assert not study.seed_plan(study.specs("full"))["held_out"]
    with pytest.raises(ValueError, match="first_seed"):
        EXPERIMENTS["per"].seeds("full", first_seed=-1)
    with pytest.raises(ValueError, match="seeds must be"):
        EXPERIMENTS["per"].seeds("full", seeds=0)
    assert seed_text(range(10, 20)) == "10-19" and seed_text([100, 0, 1]) == "0, 1, 100" and seed_text([]) == "none"


# ----------------------------------------------------------------------------------------------------------- data


def _runner_rows(specs, iterations=3):
    records = []
    for index, spec in enumerate(specs):
        for iteration in range(1, iterations + 1):
            record = {column: np.nan for column in ROW_COLUMNS}
            record.update(
                run_id=spec.run_id,
                algo=spec.algo,
                variant=spec.variant,
                env_id=spec.env_id,
                hidden=spec.hidden,
                C=50,
                gradient_steps=1,
                seed=spec.seed,
                iteration=iteration,
                steps=50 * iteration,
                score=-1000.0 + 10 * index + iteration + 0.04321,
            )
            records.append(record)
    return pd.DataFrame(records)[list(ROW_COLUMNS)].sample(frac=1.0, random_state=0)


def test_tidy_rows_one_row_per_run_and_iteration(tmp_path):
    specs = [
        RunSpec("bdqn", seed=seed, hidden=4, overrides=dict(batch_size=batch), variant=variant)
        for seed in (10, 11)
        for batch, variant in ((16, "uniform"), (32, "prioritized"))
    ]
    rows = _runner_rows(specs)
    table = tidy_rows(rows, specs, ("batch", "C", "seed", "iteration", "score"))
    assert list(table.columns) == ["arm", "batch", "C", "seed", "iteration", "score"]
    assert len(table) == len(specs) * 3 and table.groupby(["arm", "batch", "seed"]).size().eq(3).all()
    # sorted by the run's columns, then the iteration
    assert table["iteration"].tolist()[:3] == [1, 2, 3] and table["arm"].iloc[0] == "prioritized"
    path = write_data(table, tmp_path / "data.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == "arm,batch,C,seed,iteration,score" and lines[1] == "prioritized,32,50,10,1,-989.0"
    back = read_data(path)
    np.testing.assert_allclose(back["score"], table["score"].round(1))
    with pytest.raises(ValueError, match="row columns"):
        tidy_rows(rows, specs, ("no_such_column",))
    with pytest.raises(ValueError, match="no override 'device'"):
        tidy_rows(rows, specs, ("device",))
    (tmp_path / "bad.csv").write_text("seed,score\n0,1.0\n")
    with pytest.raises(ValueError, match="arm and seed"):
        read_data(tmp_path / "bad.csv")


# --------------------------------------------------------------------------------------------------------- report

#: Scores of the synthetic model-complexity data: base per arm, plus 10 per seed above 12, plus the iteration
BASE = {"bdqn_alg2": -500.0, "bdqn": -600.0, "dqn_gs2": -600.0, "dqn": -700.0}
STEPS = {"bdqn_alg2": 1, "bdqn": 2, "dqn_gs2": 2, "dqn": 1}
SEEDS = (10, 11, 12, 13, 14)


def _model_complexity_data(path: Path) -> pd.DataFrame:
    table = pd.DataFrame(
        [
            dict(
                arm=arm,
                hidden=hidden,
                C=200,
                gradient_steps=STEPS[arm],
                seed=seed,
                iteration=k,
                score=base + 10 * (seed - 12) + k,
            )
            for arm, base in BASE.items()
            for hidden in (8, 10, 20)
            for seed in SEEDS
            for k in range(1, 16)
        ]
    )
    write_data(table, path)
    return table


def _page(names):
    sections = "\n\n".join(
        f"## {name}\n\nhand-written\n\n{BEGIN.format(name=name)}\nold\n{END.format(name=name)}" for name in names
    )
    return f"# Results\n\n{BEGIN.format(name='status')}\nold\n{END.format(name='status')}\n\n{sections}\n\nthe end\n"


def test_report_recomputes_model_complexity_from_a_data_file(tmp_path):
    _model_complexity_data(tmp_path / "model-complexity.csv")
    text = render(tmp_path, ["model-complexity"])["model-complexity"]
    # the window (8-10 neurons, iterations 9-15): per run the mean over the window, Algorithm 2 - DQN = +200 exactly
    window = {arm: np.array([base + 10 * (seed - 12) + 12.0 for seed in SEEDS for _ in (8, 10)]) for arm, base in BASE.items()}
    difference, low, high = bootstrap_difference_ci(window["bdqn_alg2"], window["dqn"])
    assert difference == pytest.approx(200.0)
    row = f"| +200 [+{low:.0f}, +{high:.0f}] | ahead |"
    assert (
        f"| BDQN, Algorithm 2 as written \u2212 DQN as the thesis ran it (same gradient steps, 1 per env step) {row}" in text
    )
    assert (
        "| BDQN, project defaults \u2212 DQN, 2 gradient steps per env step (same gradient steps, 2 per env step) | +0 ["
        in text
    )
    # the score after the last iteration per arm and size: mean over the seeds with its bootstrap interval
    mean, low, high = bootstrap_ci(np.array([-500.0 + 10 * (seed - 12) + 15 for seed in SEEDS]))
    final = f"\u2212{-mean:.0f} [\u2212{-low:.0f}, \u2212{-high:.0f}]"
    assert f"| BDQN, Algorithm 2 as written | {final} | {final} | {final} |" in text
    # verdicts: contradicted claims first (the peak is -485, not about -150; DQN's peak is lower), then reproduced
    verdicts = [line for line in text.splitlines() if line.startswith("- **")]
    assert [line.split("**")[1] for line in verdicts] == ["Contradicted", "Contradicted", "Reproduced"]
    assert "strongly outperformed" in verdicts[2] and "about -150" in verdicts[0]
    assert "Seeds: reporting seeds 10-14" in text and "held out" in text


def test_the_data_line_states_each_arms_wall_time(tmp_path):
    _model_complexity_data(tmp_path / "model-complexity.csv")  # 15 runs per arm
    text = render(tmp_path, ["model-complexity"])["model-complexity"]
    assert "Wall time per arm: not recorded with these runs" in text
    # two arms timed over all their runs, one over 14 of its 15, one not at all
    times = wall_times_per_arm(
        [("bdqn_alg2", 100.0 + run) for run in range(15)] + [("bdqn", 50.0)] * 14 + [("dqn", 10.0)] * 14 + [("dqn", 2000.0)]
    )
    meta = dict(commit="abc1234", date="2026-12-22", profile="full", machine="x86_64, 2 cores", arm_wall_time_s=times)
    (tmp_path / "model-complexity.json").write_text(json.dumps(meta))
    text = render(tmp_path, ["model-complexity"])["model-complexity"]
    line = next(line for line in text.splitlines() if line.startswith("Wall time per arm"))
    assert "each run on one thread of x86_64, 2 cores;" in line
    assert "`bdqn_alg2` 1,605 s over 15 runs (median 107 s, 100-114)" in line
    assert "`bdqn` 700 s over 14 of its 15 runs (median 50 s, 50-50)" in line
    assert "`dqn` 2,140 s over 15 runs (median 10 s, 10-2,000)" in line and "`dqn_gs2` not recorded" in line
    assert line.index("`bdqn_alg2`") < line.index("`bdqn` ") < line.index("`dqn_gs2`") < line.index("`dqn` ")


def test_wall_times_per_arm():
    times = wall_times_per_arm([("b", 3.0), ("a", 1.0), ("b", 1.0), ("b", 8.0)])
    assert list(times) == ["a", "b"]
    assert times["b"] == dict(runs=3, total_s=12.0, median_s=3.0, min_s=1.0, max_s=8.0)
    assert times["a"] == dict(runs=1, total_s=1.0, median_s=1.0, min_s=1.0, max_s=1.0)
    # a run without a time is not counted; an arm without any is left out
    assert wall_times_per_arm([("a", 1.0), ("a", math.nan), ("b", math.nan)]) == {"a": times["a"]}
    with pytest.raises(ValueError, match=r"wall times must be >= 0 seconds; arms \['b'\] have \[-1.0\]"):
        wall_times_per_arm([("a", 1.0), ("b", -1.0)])


def test_report_of_update_rate_states_each_verdict_per_pair_of_equal_steps(tmp_path):
    # Algorithm 2 level with the thesis' DQN at C = 400, 100 ahead at C = 800; the project's defaults level with DQN at
    # 2 steps above C = 200 and 100 behind at C = 200
    base = {
        "bdqn_alg2": {200: -500.0, 400: -500.0, 800: -500.0},
        "dqn": {200: -500.0, 400: -500.0, 800: -600.0},
        "bdqn": {200: -300.0, 400: -300.0, 800: -300.0},
        "dqn_gs2": {200: -200.0, 400: -300.0, 800: -300.0},
    }
    records = [
        dict(
            arm=arm, hidden=hidden, C=C, gradient_steps=STEPS[arm], seed=seed, iteration=k, score=at[C] + 10 * (seed - 12) + k
        )
        for arm, at in base.items()
        for C in (200, 400, 800)
        for hidden in (4, 10)
        for seed in SEEDS
        for k in range(1, 31)
    ]
    write_data(pd.DataFrame(records), tmp_path / "update-rate.csv")
    text = render(tmp_path, ["update-rate"])["update-rate"]
    verdicts = {
        line.split("**")[1] + line.split("**: ")[1].split(". ")[0]: line
        for line in text.splitlines()
        if line.startswith("- **")
    }
    thesis = "(BDQN, Algorithm 2 as written against DQN as the thesis ran it)"
    matched = "(BDQN, project defaults against DQN, 2 gradient steps per env step)"
    similar = 'At 10 neurons the two are "rather similar" for C above 200 '
    improved = "BDQN improved upon DQN at every C, especially with less complex models "
    assert set(verdicts) == {
        f"Contradicted{similar}{thesis}",
        f"Not shown{improved}{thesis}",
        f"Reproduced{similar}{matched}",
        f"Contradicted{improved}{matched}",
        "ContradictedWith slower updates both need fewer neurons to reach scores up to -100",
        "Not shownExcept for C = 50 both algorithms learned stable policies given enough hidden neurons",
    }
    # no threshold for "stable": no verdict, each arm's best size per C (the seed means: base + 30 at both sizes)
    stable = verdicts["Not shownExcept for C = 50 both algorithms learned stable policies given enough hidden neurons"]
    assert "The thesis gives no threshold for a stable policy, so no verdict is drawn." in stable
    assert "DQN, 2 gradient steps per env step: C = 200: \u2212170, C = 400: \u2212270, C = 800: \u2212270;" in stable
    line = verdicts[f"Contradicted{similar}{thesis}"]
    assert "(similar where the interval contains 0, else ahead or behind): C = 400: +0 [" in line
    assert "], similar; C = 800: +100 [" in line and line.endswith("], BDQN ahead.")
    assert "ahead in 2 of 6 cells, behind in 0; at every C ahead somewhere: no." in verdicts[f"Not shown{improved}{thesis}"]
    assert "ahead in 0 of 6 cells, behind in 2;" in verdicts[f"Contradicted{improved}{matched}"]
    # the best seed mean after iteration 30: DQN at 2 steps, C = 200 (-200 + 30)
    assert "reach -100 in 0 of 24 cells of all arms; the best is \u2212170." in text


def _sparse_rewards_data(path: Path) -> None:
    # episode lengths: the first 10,000 + 100 per seed from the middle, then 1,000 up to episode 20, then LATE (+ DRIFT
    # from episode 36 on); every length after the first shifted per seed by SPREAD[C] per seed from the middle and by
    # SHIFT at C = 1000
    late = {"bdqn_alg2": {10: 200, 50: 450}, "bdqn": {10: 300, 50: 400}, "dqn": {10: 600, 50: 700}}
    drift = {"bdqn_alg2": 0, "bdqn": 50, "dqn": -20}
    shift = {"bdqn_alg2": 100, "bdqn": 0, "dqn": -100}
    spread = {500: 10.0, 1000: 2.0}
    rows = []
    for arm in late:
        for hidden in (10, 50):
            for C in (500, 1000):
                for seed in range(10):
                    steps, noise = 0, (seed - 4.5) * (spread[C] if arm == "dqn" else 10.0)
                    for episode in range(1, 51):
                        length = 10_000 + 100 * (seed - 4.5) if episode == 1 else 1_000 if episode <= 20 else late[arm][hidden]
                        if episode > 1:
                            length += noise + (shift[arm] if C == 1000 else 0) + (drift[arm] if episode > 35 else 0)
                        steps += int(length)
                        rows.append(
                            dict(
                                arm=arm,
                                hidden=hidden,
                                C=C,
                                gradient_steps=1,
                                seed=seed,
                                episode=episode,
                                steps=steps,
                                episode_length=int(length),
                            )
                        )
    write_data(pd.DataFrame(rows), path)


def test_report_of_sparse_rewards_states_each_claim_per_arm(tmp_path):
    _sparse_rewards_data(tmp_path / "sparse-rewards.csv")
    text = render(tmp_path, ["sparse-rewards"])["sparse-rewards"]
    verdicts = {
        line.split("**")[1] + line.split("**: ")[1].split(". ")[0] for line in text.splitlines() if line.startswith("- **")
    }
    labels = {arm: arm_label(arm) for arm in ("bdqn_alg2", "bdqn", "dqn")}
    fewer = "With 10 hidden neurons BDQN required fewer steps overall than DQN ({})"
    slower = "With the slower update rate both did better (fewer steps) with less variance ({})"
    solve = "With 50 hidden neurons both solve the task in about 300-500 steps after episode 20 ({})"
    overfit = 'In the last episodes BDQN "slightly overfits": more steps again ({})'
    assert verdicts == {
        "ReproducedEvery agent took around 10,000 steps to finish its first episode",
        "Reproduced" + fewer.format(labels["bdqn_alg2"]),
        "Reproduced" + fewer.format(labels["bdqn"]),
        "Contradicted" + slower.format(labels["bdqn_alg2"]),
        "Not shown" + slower.format(labels["bdqn"]),
        "Reproduced" + slower.format(labels["dqn"]),
        "Not shown" + solve.format(labels["bdqn_alg2"]),
        "Reproduced" + solve.format(labels["bdqn"]),
        "Contradicted" + solve.format(labels["dqn"]),
        "Not shown" + overfit.format(labels["bdqn_alg2"]),
        "Reproduced" + overfit.format(labels["bdqn"]),
    }
    # DQN at C = 1000: 49 episodes 100 steps shorter each, and less spread over the seeds
    line = next(line for line in text.splitlines() if slower.format(labels["dqn"]) in line)
    offsets = {1000: 100 + 2.0 * 49, 500: 100 + 10.0 * 49}  # per seed from the middle: the first episode and the rest
    totals = {C: np.array([(seed - 4.5) * offset for seed in range(10)]) for C, offset in offsets.items()}
    spread, low, high = bootstrap_difference_ci(totals[1000], totals[500], statistic="std")
    assert spread == pytest.approx((offsets[1000] / offsets[500] - 1) * np.std(totals[500], ddof=1)) and high < 0
    assert "C = 1000 \u2212 C = 500: 10 hidden: \u22124,900 [" in line
    assert f"standard deviation {interval(spread, low, high, sign=True)}; 50 hidden:" in line
    # the project's defaults at 50 hidden: each run's median after episode 20 is 400 + 25 + its seed's shift
    line = next(line for line in text.splitlines() if solve.format(labels["bdqn"]) in line)
    assert "both C: 425 [" in line
    assert "| 50 / 1000 | BDQN, project defaults | 10 of 10 | 10,000 [" in text


def test_bootstrap_difference_of_standard_deviations():
    a, b = np.arange(10.0) * 3, np.arange(10.0)
    spread, low, high = bootstrap_difference_ci(a, b, statistic="std")
    assert spread == pytest.approx(2 * np.std(b, ddof=1)) and 0 < low < spread < high
    # one value has no standard deviation
    assert all(math.isnan(value) for value in bootstrap_difference_ci([1.0], b, statistic="std"))
    with pytest.raises(ValueError, match=r"statistic must be one of \['mean', 'std'\], got 'median'"):
        bootstrap_difference_ci(a, b, statistic="median")


def _verdicts(text: str) -> dict[str, str]:
    """The page's verdict lines by outcome and claim (e.g. ``"Reproduced" + claim``)."""
    return {
        line.split("**")[1] + line.split("**: ")[1].split(". ")[0]: line
        for line in text.splitlines()
        if line.startswith("- **")
    }


def _per_rows(ahead_by: float = 100.0) -> list[dict[str, Any]]:
    # batch 32, C = 200: the same mean, prioritized with a quarter of uniform's spread over the seeds; batch 16,
    # C = 100: prioritized ahead_by ahead
    spread = {("prioritized", 32, 200): 10.0, ("uniform", 32, 200): 40.0}
    ahead = {("prioritized", 16, 100): ahead_by}
    return [
        dict(
            arm=arm,
            hidden=15,
            batch=batch,
            C=C,
            seed=seed,
            iteration=k,
            score=-500.0 + ahead.get((arm, batch, C), 0.0) + spread.get((arm, batch, C), 5.0) * (seed - 14.5),
        )
        for arm in ("prioritized", "uniform")
        for batch in (16, 32)
        for C in (100, 200)
        for seed in range(10, 20)
        for k in range(1, 31)
    ]


def test_report_of_per_states_the_variance_of_the_last_iterations(tmp_path):
    spread = {("prioritized", 32, 200): 10.0, ("uniform", 32, 200): 40.0}
    write_data(pd.DataFrame(_per_rows()), tmp_path / "per.csv")
    verdicts = _verdicts(render(tmp_path, ["per"])["per"])
    less = "With C = 200 and batch 32 prioritized replay gave less variance in the last iterations"
    assert set(verdicts) == {
        "Reproduced" + less,
        "ReproducedWith C = 200 and batch 32 prioritized replay did not improve the results",
        "ReproducedWith batch 16 and the faster C = 100 it improved learning slightly",
    }
    scores = {
        arm: np.array([spread[arm, 32, 200] * (seed - 14.5) for seed in range(10, 20)]) for arm in ("prioritized", "uniform")
    }
    found = bootstrap_difference_ci(scores["prioritized"], scores["uniform"], statistic="std")
    assert found[0] == pytest.approx(-0.75 * np.std(scores["uniform"], ddof=1)) and found[2] < 0
    assert f"prioritized \u2212 uniform: {interval(*found, sign=True)}." in verdicts["Reproduced" + less]


def test_report_of_timing_states_the_start_and_growth_of_prioritized_replay(tmp_path):
    # seconds at iteration 2 and growth up to the last (10): prioritized replay the slowest at the start, growing least
    start = {"DQN": 1.0, "BDQN, cached targets": 0.6, "BDQN, uncached (thesis)": 0.7, "Double BDQN": 0.6, "BDQN + PER": 1.2}
    growth = {"DQN": 0.0, "BDQN, cached targets": 0.2, "BDQN, uncached (thesis)": 5.0, "Double BDQN": 0.25, "BDQN + PER": 0.1}
    rows = [
        dict(
            arm=arm,
            device="cpu",
            hidden=200,
            C=1000,
            seed=seed,
            iteration=k,
            iteration_time_s=start[arm] + growth[arm] * max(k - 2, 0) / 8 + 0.01 * seed,
        )
        for arm in start
        for seed in range(5)
        for k in range(1, 11)
    ]
    write_data(pd.DataFrame(rows), tmp_path / "timing.csv")
    verdicts = _verdicts(render(tmp_path, ["timing"])["timing"])
    assert set(verdicts) == {
        'ReproducedBDQN takes much more time than DQN (CPU; DQN "almost twice as fast")',
        "ReproducedBDQN's time per iteration keeps growing with every merge (CPU)",
        "ReproducedDouble BDQN needs more time than BDQN (CPU)",
        "ReproducedPrioritized replay is the slowest at the start (CPU)",
        "ReproducedPrioritized replay's time per iteration grows more slowly than BDQN's (CPU)",
        "Not shownThe GPU speeds BDQN up by almost 7 times",
    }
    line = verdicts["ReproducedPrioritized replay is the slowest at the start (CPU)"]
    assert "iteration 2: DQN: +0.20 [" in line and "BDQN, cached targets: +0.60 [" in line
    line = verdicts["ReproducedPrioritized replay's time per iteration grows more slowly than BDQN's (CPU)"]
    assert "\u22120.10 [\u22120.10, \u22120.10] s (their growths: 0.10 and 0.20 s)." in line
    # DQN the slowest at the start instead: contradicted
    table = read_data(tmp_path / "timing.csv")
    table.loc[table["arm"] == "DQN", "iteration_time_s"] += 1.0
    write_data(table, tmp_path / "timing.csv")
    verdicts = _verdicts(render(tmp_path, ["timing"])["timing"])
    assert "DQN: \u22120.80 [" in verdicts["ContradictedPrioritized replay is the slowest at the start (CPU)"]


def test_report_of_lunar_lander_names_the_cells_outside_the_claim(tmp_path):
    # step-shaped score curves (seeds 0, 1; 250 episodes): -60 everywhere but Algorithm 2 at 100 hidden (-300), DQN at
    # 100 hidden from episode 201 on (150) and BDQN with its defaults at 25 hidden from episode 51 on (10)
    records = []
    for arm in ("bdqn_alg2", "bdqn", "dqn"):
        for hidden in (25, 100):
            for seed in (0, 1):
                for episode in range(1, 251):
                    score = -300.0 if (arm, hidden) == ("bdqn_alg2", 100) else -60.0
                    if (arm, hidden) == ("dqn", 100) and episode > 200:
                        score = 150.0
                    if (arm, hidden) == ("bdqn", 25) and episode > 50:
                        score = 10.0
                    C = 600 if arm == "dqn" else 10_000
                    row = dict(arm=arm, hidden=hidden, C=C, gradient_steps=1, seed=seed, episode=episode, steps=100 * episode)
                    records.append(dict(row, episode_length=100, episode_return=score, score=score))
    write_data(pd.DataFrame(records), tmp_path / "lunar-lander.csv")
    text = render(tmp_path, ["lunar-lander"])["lunar-lander"]
    lines = [line.split("**") for line in text.splitlines() if line.startswith("- **")]
    verdicts = {verdict + claim.split(".")[0] for _, verdict, claim in lines}
    assert "Contradicted: DQN with the largest model (100 hidden) eventually collects about 200 points" in verdicts
    # (the 5-episode moving average of the last 50 episodes: -18, 24, 66, 108, then 150)
    assert "averages 142 over its last 50 episodes (about 200: 180 or more); its peak is 150" in text
    assert "Contradicted: Both algorithms reach a score of about -60 (hovering) reasonably fast" in verdicts
    outside = "BDQN, Algorithm 2 as written, 100 hidden (\u2212300); BDQN, project defaults, 25 hidden (10)"
    assert f"for 4 of the 6 arms and sizes; outside: {outside}." in text
    # BDQN's defaults at 25 hidden are positive from episode 55 on (196 of the 201 from 50 on): not "never consistently"
    assert "Contradicted: BDQN never achieves positive scores consistently (BDQN, project defaults, 25 hidden)" in verdicts
    assert "Reproduced: BDQN never achieves positive scores consistently (BDQN, project defaults, 100 hidden)" in verdicts
    assert "| BDQN, project defaults | 25 | 10 | 10 (episode 55) | 10 | 98% | 0 |" in text
    assert "has ended some of its runs" not in text
    # the budget of steps ends DQN's seed-0 run at 100 hidden after episode 230: the claim says what its curve averages
    frame = pd.DataFrame(records)
    early = (frame["arm"] == "dqn") & (frame["hidden"] == 100) & (frame["seed"] == 0) & (frame["episode"] > 230)
    write_data(frame[~early], tmp_path / "lunar-lander.csv")
    text = render(tmp_path, ["lunar-lander"])["lunar-lander"]
    assert (
        "its peak is 150. From episode 231 on the budget of steps has ended some of its runs: it averages 1 of the 2 "
        "seeds at its last episode." in text
    )


def test_replace_sections():
    page = _page(["a", "b"])
    replaced = replace_sections(page, {"a": "new a"})
    assert f"{BEGIN.format(name='a')}\nnew a\n{END.format(name='a')}" in replaced
    assert f"{BEGIN.format(name='b')}\nold\n{END.format(name='b')}" in replaced
    assert replaced.replace("new a", "old") == page  # nothing else changed
    assert section_names(page) == ["status", "a", "b"]
    with pytest.raises(ValueError, match="expected one"):
        replace_sections(page, {"c": "x"})
    with pytest.raises(ValueError, match="expected one"):
        replace_sections(page + BEGIN.format(name="a"), {"a": "x"})
    swapped = f"{END.format(name='a')}\n{BEGIN.format(name='a')}\n"
    with pytest.raises(ValueError, match="before its begin"):
        replace_sections(swapped, {"a": "x"})


def test_report_command_rewrites_the_page(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    _model_complexity_data(data / "model-complexity.csv")
    page = tmp_path / "results.md"
    page.write_text(_page(["model-complexity", "update-rate"]))
    assert research_main(["report", "--data", str(data), "--page", str(page)]) == 0
    assert "status, model-complexity, update-rate" in capsys.readouterr().out
    text = page.read_text()
    assert text.startswith("# Results\n") and text.endswith("the end\n") and text.count("hand-written") == 2
    status = text.split(BEGIN.format(name="status"))[1].split(END.format(name="status"))[0]
    rows = {line.split(" | ")[0]: line for line in status.splitlines() if line.startswith("| `")}
    assert "`data/model-complexity.csv` (60 runs)" in rows["| `model-complexity`"]
    assert "| 10-14 |" in rows["| `model-complexity`"] and "`learning-quality`, seeds 0-9 (held out)" in status
    assert "**none yet**" in rows["| `update-rate`"] and "10-19 (to run)" in rows["| `update-rate`"]
    update_rate = text.split(BEGIN.format(name="update-rate"))[1].split(END.format(name="update-rate"))[0]
    assert "No per-run data on disk yet" in update_rate and "[" not in update_rate
    page.write_text(_page(["no-such-figure"]))
    with pytest.raises(ValueError, match="generated sections must be"):
        update_page(page, data)


def _lunar_search_files(data: Path, chosen: float, held_out_seeds: Sequence[int] = range(5, 10)) -> None:
    """The runs' own files of the Lunar Lander search: on each part's seeds, a flat curve and final returns around a level."""
    levels = {"bdqn_c2500_g16": chosen, "bdqn_c2500_g8": 150.0, "dqn_g4": 150.0, "dqn_g16": 170.0}
    folder = data / "lunar_lander_search"
    for part, seeds in (("reporting", range(5)), ("held-out", held_out_seeds)):
        for arm, level in levels.items():
            if part == "held-out" and arm == "bdqn_c2500_g8":
                continue  # reported on the reporting seeds only
            for seed in seeds:
                rows = [dict(part=part, config=arm, seed=seed, steps=steps, score=level + seed) for steps in (10_000, 20_000)]
                run = pd.DataFrame(rows)
                finals = {}
                for n in (20, 100):
                    returns = np.array([level + seed - 5 + k % 11 for k in range(1, n + 1)], dtype=float)
                    finals[n] = dict(returns=returns, lengths=np.full(n, 300))
                write_run_files(run, finals, folder)


def test_report_of_the_lunar_lander_search(tmp_path):
    _lunar_search_files(tmp_path, chosen=190.0)
    text = render(tmp_path, ["lunar-lander-search"])["lunar-lander-search"]
    # the final score of a run: the mean over its longest final evaluation (100 episodes), then over the seeds
    per_seed = np.array([190.0 + seed - 5 + np.mean([k % 11 for k in range(1, 101)]) for seed in range(5, 10)])
    mean, low, high = bootstrap_ci(per_seed)
    held_out = text.split("Held-out seeds 5-9 (they chose nothing):")[1]
    assert f"by the chosen BDQN (`bdqn_c2500_g16`): its final models score {mean:.0f} [{low:.0f}, {high:.0f}]" in held_out
    assert held_out.startswith("\n\n**Goal of 200 not reached**") and "Against `dqn_g16`" in held_out
    assert "| `bdqn_c2500_g16` | 5-9 |" in held_out and "| 0 of 2 | 0 of 2 |" in held_out
    assert "Reporting seeds 0-4 (they also served the choice of `bdqn_c2500_g16`)" in text
    _lunar_search_files(tmp_path, chosen=260.0)
    text = render(tmp_path, ["lunar-lander-search"])["lunar-lander-search"]
    assert text.count("**Goal of 200 reached**") == 2 and "BDQN is ahead" in text
    assert text.count("over 100 new episodes, the whole interval at the goal or above.") == 2
    # a mean above 200 whose interval reaches below it has not reached the goal
    _lunar_search_files(tmp_path, chosen=193.5)
    mean, low, high = bootstrap_ci(per_seed + 3.5)
    assert low < 200 <= mean
    held_out = render(tmp_path, ["lunar-lander-search"])["lunar-lander-search"].split("Held-out seeds 5-9")[1]
    assert f"**Goal of 200 not reached** by the chosen BDQN (`bdqn_c2500_g16`): its final models score {mean:.0f} " in held_out
    assert "over 100 new episodes: the mean is above the goal, but the interval reaches below it." in held_out


def test_lunar_lander_search_runs_add_up(tmp_path):
    # runs made at different times add up in the folder: the page reads whichever of them are there
    _lunar_search_files(tmp_path, chosen=190.0, held_out_seeds=())
    text = render(tmp_path, ["lunar-lander-search"])["lunar-lander-search"]
    assert "**Held-out seeds 5-9: not run yet**" in text
    _lunar_search_files(tmp_path, chosen=260.0, held_out_seeds=(5, 6))
    text = render(tmp_path, ["lunar-lander-search"])["lunar-lander-search"]
    held_out = text.split("Held-out seeds 5, 6 (they chose nothing):")[1]
    assert "| `bdqn_c2500_g16` | 5, 6 |" in held_out
    # no verdict on the goal from 2 of the 5 seeds, and the runs still missing named
    assert held_out.startswith("\n\n**Goal of 200: no verdict yet**: the chosen BDQN (`bdqn_c2500_g16`) has run on 2 of")
    missing = "Not run yet: `bdqn_c2500_g16` (seeds 7-9), `dqn_g4` (seeds 7-9), `dqn_g16` (seeds 7-9)"
    assert f"{missing}; the numbers here are of 6 of the part's 15 runs." in held_out
    # two seeds are too few for an interval: no bound on the curve, and a difference without a side
    assert "| n/a (2 seeds) |" in held_out and "no interval yet (2 seeds on a side)." in held_out
    assert "BDQN is" not in held_out and "[" not in held_out.split("|")[0]
    # the reporting part is complete: nothing missing there
    assert "Not run yet" not in text.split("Held-out seeds")[0]
    # one seed still to run is named in the singular
    _lunar_search_files(tmp_path / "four", chosen=260.0, held_out_seeds=(5, 6, 7, 8))
    text = render(tmp_path / "four", ["lunar-lander-search"])["lunar-lander-search"]
    assert "Not run yet: `bdqn_c2500_g16` (seed 9), `dqn_g4` (seed 9), `dqn_g16` (seed 9);" in text
    # one held-out seed: no interval, so no curve's lower bound
    _lunar_search_files(tmp_path / "one", chosen=260.0, held_out_seeds=(5,))
    text = render(tmp_path / "one", ["lunar-lander-search"])["lunar-lander-search"]
    held_out = text.split("Held-out seed 5 (it chose nothing):")[1]
    assert "has run on 1 of the part's 5 seeds; its final model scores 265 over 100 new episodes" in held_out
    assert "| `bdqn_c2500_g16` | 5 | 265 | 2 of 2 | n/a (one seed) |" in held_out
    # one seed on each side: the difference, and no interval (not "not distinguishable")
    assert "Against `dqn_g16` (DQN with the same gradient steps; " in held_out
    assert "no interval yet (one seed on a side)." in held_out and "not distinguishable" not in held_out


def test_mean_text_gives_an_interval_from_min_seeds_on():
    mean, low, high = bootstrap_ci([190.0, 200.0, 230.0])
    assert mean_text([190.0, 200.0, 230.0], min_seeds=3) == f"{mean:.0f} [{low:.0f}, {high:.0f}]"
    # two values: an interval by default, the mean alone where 3 are asked for (NaNs do not count)
    assert mean_text([190.0, 230.0]).startswith("210 [")
    assert mean_text([190.0, 230.0, math.nan], min_seeds=3) == "210"


def test_lunar_lander_search_figures_come_from_the_run_files(tmp_path):
    # no runs on disk: no figure
    assert draw_lunar_lander_search(tmp_path, tmp_path) == []
    _lunar_search_files(tmp_path, chosen=190.0, held_out_seeds=(5, 6))
    images = tmp_path / "images"
    images.mkdir()
    drawn = draw_lunar_lander_search(tmp_path, images)
    assert drawn == [images / name for name in LUNAR_SEARCH_FIGURES.values()]
    for path in drawn:
        header = path.read_bytes()[:24]
        # a PNG of 8 x 4.5 inches at 120 dpi
        assert header[:8] == b"\x89PNG\r\n\x1a\n"
        assert (int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")) == (960, 540)
    # the report command draws them next to a page with the search's section
    page = tmp_path / "docs" / "beyond.md"
    (page.parent / "images").mkdir(parents=True)
    page.write_text(_page(["lunar-lander-search"]))
    assert research_main(["report", "--data", str(tmp_path), "--page", str(page)]) == 0
    assert sorted(path.name for path in (page.parent / "images").iterdir()) == sorted(LUNAR_SEARCH_FIGURES.values())
    # the held-out part alone: its figure only
    shutil.rmtree(tmp_path / "lunar_lander_search")
    _lunar_search_files(tmp_path, chosen=190.0, held_out_seeds=(5,))
    for path in (tmp_path / "lunar_lander_search").glob("*-s[0-4]*"):
        path.unlink()
    assert draw_lunar_lander_search(tmp_path, images) == [images / LUNAR_SEARCH_FIGURES["held-out"]]


def test_pages_are_what_their_data_give(tmp_path):
    # the pages in the repository are current: regenerating them from docs/data changes nothing
    for name in ("results.md", "beyond_the_thesis.md"):
        page = tmp_path / name
        shutil.copyfile(DOCS / name, page)
        update_page(page, DOCS / "data")
        assert page.read_text() == (DOCS / name).read_text(), name


def test_the_page_names_the_command_without_its_folders():
    command = "python -m research per --profile full --jobs 2 --out /tmp/x/runs --publish=/tmp/x/docs --no-progress"
    assert reproducing_command(command) == "python -m research per --profile full --jobs 2"
    assert reproducing_command("python -m research per --only hidden=15") == "python -m research per --only hidden=15"
    # the whole written when the last part landed: its command is that of all the runs
    command = "python -m research lunar-lander --profile full --only variant=dqn hidden=25 --publish docs --jobs 2"
    assert reproducing_command(command, whole=True) == "python -m research lunar-lander --profile full --jobs 2"
    command = "python -m research per --only=C=50 --seeds 2"
    assert reproducing_command(command, whole=True) == "python -m research per --seeds 2"


def test_published_files_name_no_folder_of_a_machine(tmp_path, monkeypatch):
    # the summaries on disk name no absolute path (the commands keep their options without the folders)
    for path in sorted((DOCS / "data").rglob("*.json")):
        assert not re.search(r'[" =]/\w', path.read_text()), path
    # and so does a new one
    monkeypatch.setattr("sys.argv", ["research/__main__.py", "per", "--out", str(tmp_path), "--publish=/x/docs"])
    summary = run_experiment("per", profile="smoke", out=tmp_path, progress=False, only={"batch_size": "8", "seed": "10"})
    assert summary["command"] == "python -m research per"


def _rerun(data: Path, commit: str, rows: list[dict[str, Any]], date: str, **meta: Any) -> None:
    (data / "reruns").mkdir(exist_ok=True)
    write_data(pd.DataFrame(rows), data / "reruns" / f"per-{commit}.csv")
    meta.update(commit=commit, date=date, machine="x86_64 Test CPU, 2 cores", command="python -m research per --jobs 1")
    (data / "reruns" / f"per-{commit}.json").write_text(json.dumps(meta))


def test_a_rerun_names_the_verdicts_it_changes(tmp_path):
    write_data(pd.DataFrame(_per_rows()), tmp_path / "per.csv")
    published = render(tmp_path, ["per"])["per"]
    # a rerun of the same scores: every verdict the same; one where batch 16, C = 100 is level: that verdict moves
    times = {arm: dict(runs=40, total_s=400.0, median_s=10.0, min_s=5.0, max_s=20.0) for arm in ("prioritized", "uniform")}
    _rerun(tmp_path, "bbbbbbb", _per_rows(ahead_by=0.0), "2026-12-21", arm_wall_time_s=times)
    _rerun(tmp_path, "aaaaaaa", _per_rows(), "2026-12-20")
    (tmp_path / "reruns" / "per-notacommit.csv").write_text("not a rerun")  # not named by a commit: not read
    sections = render(tmp_path, ["per"])
    text = sections["per"]
    assert text.startswith(published.split("\n\n![")[0])  # the published verdicts and tables stay as they were
    same, moved = [paragraph for paragraph in text.split("\n\n") if paragraph.startswith("Rerun: ")]
    assert same == (
        "Rerun: `docs/data/reruns/per-aaaaaaa.csv`, the same 80 runs (seeds and settings) made at commit `aaaaaaa` "
        "(2026-12-20) on x86_64 Test CPU, 2 cores, `python -m research per --jobs 1`; 0 of the 80 runs score "
        "otherwise than those above. So every verdict is the same."
    )
    assert (
        "; 10 of the 80 runs score otherwise than those above. The rerun's wall time per arm (the sum of its runs' own "
        "wall times, each run on one thread of that machine; the median run and the range): `prioritized` 400 s over 40 "
        "runs (median 10 s, 5-20); `uniform` 400 s over 40 runs (median 10 s, 5-20). 2 verdicts of 3 hold on the rerun;"
    ) in moved
    line = next(line for line in text.splitlines() if line.startswith("- **differs on the rerun**"))
    assert line.startswith(
        "- **differs on the rerun**: With batch 16 and the faster C = 100 it improved learning slightly: reproduced above "
        "(prioritized \u2212 uniform over iterations 20-30: +100 ["
    )
    assert "), not shown on the rerun (prioritized \u2212 uniform over iterations 20-30: +0 [" in line
    # the page's first table counts the claims of the published runs, and the one a rerun changes
    row = next(row for row in sections["status"].splitlines() if row.startswith("| `per` "))
    assert row.endswith("| 3 reproduced; 1 differs on the rerun |")


def test_a_rerun_must_be_of_the_published_runs(tmp_path):
    write_data(pd.DataFrame(_per_rows()), tmp_path / "per.csv")
    _rerun(tmp_path, "abcdef1", [row for row in _per_rows() if row["seed"] != 19], "2026-12-20")
    refused = r"per-abcdef1.csv: a rerun must hold the runs of data/per.csv .*: 72 runs against 80"
    with pytest.raises(ValueError, match=refused):
        render(tmp_path, ["per"])
    published = Published("learning-quality", pd.DataFrame(_per_rows()), {})
    with pytest.raises(ValueError, match=r"reruns of 'learning-quality' are not compared; reruns can be of \['double', "):
        rerun_text(published, [published])


def test_publish_rerun_names_the_files_by_the_commit(tmp_path, capsys):
    folder = tmp_path / "runs" / "per"
    folder.mkdir(parents=True)
    write_data(pd.DataFrame(_per_rows()), folder / "data.csv")
    (folder / "summary.json").write_text(json.dumps(dict(commit="abc1234", date="2026-12-20")))
    written = publish_rerun("per", folder, tmp_path / "docs")
    assert [path.name for path in written] == ["per-abc1234.csv", "per-abc1234.json"]
    assert (tmp_path / "docs" / "data" / "reruns" / "per-abc1234.csv").read_bytes() == (folder / "data.csv").read_bytes()
    assert not (tmp_path / "docs" / "data" / "per.csv").exists()  # the published runs are not touched
    (folder / "summary.json").write_text(json.dumps(dict(commit="abc1234-dirty")))
    with pytest.raises(ValueError, match="a rerun is named by the commit of its code, and 'abc1234-dirty' is not a clean"):
        publish_rerun("per", folder, tmp_path / "docs")
    (folder / "data.csv").unlink()
    with pytest.raises(FileNotFoundError, match=r"per: data\.csv not in"):
        publish_rerun("per", folder, tmp_path / "docs")
    # the command refuses a rerun it cannot publish, before any run
    for argv in (["per", "--only", "seed=10"], ["learning-quality"], ["per", "--publish", "docs"]):
        argv = [*argv, "--profile", "full"]
        with pytest.raises(SystemExit):
            experiment_main([*argv, "--publish-rerun", str(tmp_path / "docs")])
        assert "--publish-rerun: the experiment must be a thesis figure (model-complexity, " in capsys.readouterr().err


def test_a_rerun_of_any_thesis_figure_is_compared(tmp_path):
    table = _model_complexity_data(tmp_path / "model-complexity.csv")
    (tmp_path / "reruns").mkdir()
    write_data(table, tmp_path / "reruns" / "model-complexity-abcdef1.csv")
    text = render(tmp_path, ["model-complexity"])["model-complexity"]
    runs = len(table.drop_duplicates(["arm", "hidden", "seed"]))
    assert f"; 0 of the {runs} runs score otherwise than those above. So every verdict is the same." in text


def test_a_bound_that_is_not_zero_never_reads_zero():
    # the side of a difference is read from its bounds: +0.0187 shows as +0.02, not +0
    assert interval(71.5, 0.0187, 177.2, sign=True) == "+72 [+0.02, +177]"
    assert interval(-5.0, -9.0, -0.0004, sign=True) == "\u22125 [\u22129, \u22120.0004]"
    assert interval(3.0, 0.0, 6.0, sign=True) == "+3 [+0, +6]"  # a bound of exactly 0 stays 0
    assert interval(3.0, 0.00001, 6.0) == "3 [1e-05, 6]"
    assert interval(-191.2, -215.4, -169.0) == "\u2212191 [\u2212215, \u2212169]"
