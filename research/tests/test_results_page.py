"""
The results page's arms, seeds and data: what each arm's constructor gets, the held-out reporting seeds, the per-run
data files, and ``python -m research report`` recomputing the page's sections from them.
"""

import json
import math
import re
import shutil
from collections import Counter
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
from research.harness.cli import REPORT_PAGES, main as experiment_main
from research.report.published import Published, load, missing
from research.harness.registry import EXPERIMENTS, publish_rerun, reproducing_command, run_experiment
from research.report.pages import BEGIN, END, replace_sections, section_names
from research.report.results_page import render, rerun_text, page_sections, update_page
from research.harness.runner import ROW_COLUMNS, RunSpec, seed_text
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci, wall_times_per_arm
from research.report.thesis_sections import RENDERERS
from research.report.verdicts import (
    MIN_INTERVAL_SEEDS,
    OUTCOMES,
    Claim,
    claim_outcome,
    claims_markdown,
    combine,
    inside,
    interval,
    mean_text,
    on_seeds,
    side,
    within,
)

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


def test_a_stated_dqn_variant_is_kept_as_stated():
    # the first DQN arm is the thesis' DQN (last in the tables); a further one keeps its overrides, after the matched DQN
    stated = {
        "bdqn": ("bdqn", {}),
        "dqn": ("dqn_baseline", {}),
        "dqn_n3": ("dqn_baseline", {"gradient_steps": 2, "n_steps": 3}),
    }
    arms = comparison_arms(PENDULUM_SWING_UP_ID, stated)
    assert [arm.key for arm in arms] == ["bdqn", "dqn_gs2", "dqn_n3", "dqn"]
    assert arms[2].overrides == {"gradient_steps": 2, "n_steps": 3} and arms[2].gradient_steps == 2 == arms[1].gradient_steps
    with pytest.raises(ValueError, match="at least one DQN arm"):
        comparison_arms(PENDULUM_SWING_UP_ID, {"bdqn": ("bdqn", {})})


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


#: An interval as the pages write it, ``mean [low, high]``: thousands separators, true minus signs, signs
INTERVAL = re.compile(r"([+\u2212]?\d[\d,]*(?:\.\d+)?) \[([+\u2212]?[\d.,e+-]+), ([+\u2212]?[\d.,e+-]+)\]")
#: A number as the pages write it (a true minus sign for negatives, so "20-30" is two numbers)
NUMBER = re.compile(r"[+\u2212]?\d[\d,]*(?:\.\d+)?(?:e[+-]\d+)?")


def _value(text: str) -> float:
    return float(text.replace(",", "").replace("\u2212", "-"))


def _intervals(text: str) -> list[tuple[float, ...]]:
    """Every interval a text states, as numbers, in its order."""
    return [tuple(_value(group) for group in found) for found in INTERVAL.findall(text)]


def _numbers(text: str) -> list[float]:
    """Every number a text states, in its order."""
    return [_value(found.rstrip(",")) for found in NUMBER.findall(text)]


def _shown(mean: float, low: float, high: float, digits: int = 0, sign: bool = False) -> tuple[float, ...]:
    """An interval recomputed from the data, rounded as the page rounds it."""
    return _intervals(interval(mean, low, high, digits, sign))[0]


def _claims(data: Path, name: str) -> list[Claim]:
    """A section's claims in its renderer's order, with the outcomes and evidence the page states."""
    published = load(name, data)
    assert published is not None
    return RENDERERS[name](published).claims


def _outcomes(text: str) -> list[str]:
    """The outcomes of a section's verdict lines, in the page's order."""
    return [line.split("**")[1].lower() for line in text.splitlines() if line.startswith("- **")]


def _table(text: str, first: str) -> list[list[str]]:
    """The rows of the Markdown table whose header begins with ``first``, as cells."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first} |"))
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows


def test_report_recomputes_model_complexity_from_a_data_file(tmp_path):
    table = _model_complexity_data(tmp_path / "model-complexity.csv")
    text = render(tmp_path, ["model-complexity"])["model-complexity"]
    shown = _intervals(text)
    # the window (8-10 neurons, iterations 9-15): per run the mean over the window, Algorithm 2 - DQN = +200 exactly
    window = {arm: np.array([base + 10 * (seed - 12) + 12.0 for seed in SEEDS for _ in (8, 10)]) for arm, base in BASE.items()}
    ahead = bootstrap_difference_ci(window["bdqn_alg2"], window["dqn"])
    assert ahead[0] == pytest.approx(200.0) and _shown(*ahead, sign=True) in shown
    # the project's defaults and DQN at their 2 steps score the same: +0, its interval 0 wide
    level = bootstrap_difference_ci(window["bdqn"], window["dqn_gs2"])
    assert level[0] == 0 and _shown(*level, sign=True) in shown
    # the score after the last iteration per arm and size (3 sizes), and the same runs' best cell (iteration 15, in the
    # table of peaks and in the claim on the peak)
    finals = table[(table["arm"] == "bdqn_alg2") & (table["iteration"] == 15) & (table["hidden"] == 10)]["score"]
    final = bootstrap_ci(finals.to_numpy())
    assert final[0] == pytest.approx(-485.0) and shown.count(_shown(*final)) == 3 + 2
    # verdicts from the recomputed numbers, by the rule: contradicted claims first
    strongly, peak, slightly = _claims(tmp_path, "model-complexity")
    assert strongly.outcome == claim_outcome(ahead[1], ahead[2], "ahead") == "reproduced"
    assert _intervals(strongly.evidence) == [_shown(*ahead, sign=True)]
    assert peak.outcome == within(-150, final[1], final[2]) == "contradicted" and _intervals(peak.evidence)[0] == _shown(
        *final
    )
    # DQN's best cell of seed means: -700 + 15, 200 below Algorithm 2's, not "slightly higher"
    assert slightly.outcome == "contradicted" and _numbers(slightly.evidence) == [-685.0, 2, -485.0, 200.0]
    assert _outcomes(text) == ["contradicted", "contradicted", "reproduced"]
    assert seed_text(sorted(table["seed"].unique())) in text


def test_the_data_line_states_each_arms_wall_time(tmp_path):
    table = _model_complexity_data(tmp_path / "model-complexity.csv")  # 15 runs per arm
    line = next(line for line in render(tmp_path, ["model-complexity"])["model-complexity"].splitlines() if "per arm" in line)
    assert not _numbers(line)  # no time recorded: no number
    # two arms timed over all their runs, one over 14 of its 15, one not at all
    times = wall_times_per_arm(
        [("bdqn_alg2", 100.0 + run) for run in range(15)] + [("bdqn", 50.0)] * 14 + [("dqn", 10.0)] * 14 + [("dqn", 2000.0)]
    )
    meta = dict(commit="abc1234", date="2026-12-22", profile="full", machine="x86_64, 2 cores", arm_wall_time_s=times)
    (tmp_path / "model-complexity.json").write_text(json.dumps(meta))
    text = render(tmp_path, ["model-complexity"])["model-complexity"]
    line = next(line for line in text.splitlines() if "per arm" in line)
    assert meta["machine"] in line
    # per arm, in the data file's order: its total, the runs timed (and the arm's runs where they are more), the median
    # and the range, each from the recorded times
    runs = table.drop_duplicates(["arm", "hidden", "seed"]).groupby("arm").size()
    stated = dict(re.findall(r"`(\w+)` ([^;`]*)", line.split("range):")[1]))
    assert list(stated) == ["bdqn_alg2", "bdqn", "dqn_gs2", "dqn"] and not _numbers(stated["dqn_gs2"])
    for arm, time in times.items():
        timed = [time["runs"]] + ([runs[arm]] if time["runs"] < runs[arm] else [])
        expected = [round(time["total_s"]), *timed, round(time["median_s"]), round(time["min_s"]), round(time["max_s"])]
        assert _numbers(stated[arm]) == expected, arm
    assert times["bdqn_alg2"]["total_s"] == sum(100.0 + run for run in range(15)) and times["dqn"]["max_s"] == 2000.0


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
    frame = pd.DataFrame(records)
    write_data(frame, tmp_path / "update-rate.csv")
    text = render(tmp_path, ["update-rate"])["update-rate"]
    claims = _claims(tmp_path, "update-rate")
    # per pair of equal gradient steps (Algorithm 2 and the thesis' DQN, the defaults and DQN at 2 steps): "rather
    # similar" above C = 200, then "improved at every C"; then the two claims over all arms
    (similar_thesis, improved_thesis, similar_matched, improved_matched, reach, stable) = claims

    def runs(arm, C, hidden, iterations):
        rows = frame[(frame.arm == arm) & (frame.C == C) & (frame.hidden == hidden) & frame.iteration.isin(iterations)]
        return rows.groupby("seed")["score"].mean().to_numpy()

    for similar, (bdqn, dqn) in ((similar_thesis, ("bdqn_alg2", "dqn")), (similar_matched, ("bdqn", "dqn_gs2"))):
        late = {
            C: bootstrap_difference_ci(runs(bdqn, C, 10, range(20, 31)), runs(dqn, C, 10, range(20, 31))) for C in (400, 800)
        }
        assert _intervals(similar.evidence) == [_shown(*late[C], sign=True) for C in (400, 800)]
        # a null claim: not contradicted where every interval includes 0, never reproduced
        assert similar.outcome == combine([claim_outcome(low, high, "level") for _, low, high in late.values()])
    assert similar_thesis.outcome == "contradicted" and similar_matched.outcome == "not contradicted"
    # after the last iteration, per cell (C, hidden): how many BDQN is ahead of and behind
    for improved, (bdqn, dqn) in ((improved_thesis, ("bdqn_alg2", "dqn")), (improved_matched, ("bdqn", "dqn_gs2"))):
        cells = [
            side(*bootstrap_difference_ci(runs(bdqn, C, hidden, [30]), runs(dqn, C, hidden, [30]))[1:])
            for C in (200, 400, 800)
            for hidden in (4, 10)
        ]
        assert _numbers(improved.evidence)[-3:] == [cells.count("ahead"), len(cells), cells.count("behind")]
    assert (improved_thesis.outcome, improved_matched.outcome) == ("not shown", "contradicted")
    # seed means after iteration 30: none reaches -100 (the page's "-100" is the thesis' text); the best is DQN at 2
    # steps, C = 200 (-200 + 30)
    means = frame[frame.iteration == 30].groupby(["arm", "C", "hidden"])["score"].mean()
    assert _numbers(reach.evidence) == [100.0, float((means >= -100).sum()), float(len(means)), means.max()]
    assert reach.outcome == "contradicted" and means.max() == -170
    # no threshold for "stable": no verdict; each arm's best size per C
    best = {arm: [(C, means[arm, C].max()) for C in (200, 400, 800)] for arm in base}
    stated = re.findall(r"C = (\d+): ([\u2212\d,]+)", stable.evidence)
    assert [(int(C), _value(value)) for C, value in stated] == [pair for arm in STEPS for pair in best[arm]]
    assert stable.outcome == "not shown"
    assert sorted(_outcomes(text)) == sorted(claim.outcome for claim in claims)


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
    claims = _claims(tmp_path, "sparse-rewards")
    # in the renderer's order: the first episode; fewer steps at 10 hidden per BDQN arm; the slower update rate per
    # arm; 300-500 steps at 50 hidden per arm; "slightly overfits" per BDQN arm
    assert [claim.outcome for claim in claims] == [
        "reproduced",
        *("reproduced", "reproduced"),
        *("contradicted", "not shown", "reproduced"),
        *("not shown", "reproduced", "contradicted"),
        *("not shown", "reproduced"),
    ]
    assert sorted(_outcomes(text)) == sorted(claim.outcome for claim in claims)
    first, slower_dqn, solve_bdqn = claims[0], claims[5], claims[7]
    # the first episode: 10,000 + 100 per seed from the middle, in every arm and panel
    firsts = np.array([10_000 + 100 * (seed - 4.5) for _ in range(12) for seed in range(10)])
    assert _intervals(first.evidence) == [_shown(*bootstrap_ci(firsts))] and first.outcome == "reproduced"
    # DQN at C = 1000: 49 episodes 100 steps shorter each, and less spread over the seeds
    offsets = {1000: 100 + 2.0 * 49, 500: 100 + 10.0 * 49}  # per seed from the middle: the first episode and the rest
    totals = {C: np.array([(seed - 4.5) * offset for seed in range(10)]) for C, offset in offsets.items()}
    spread = bootstrap_difference_ci(totals[1000], totals[500], statistic="std")
    assert spread[0] == pytest.approx((offsets[1000] / offsets[500] - 1) * np.std(totals[500], ddof=1)) and spread[2] < 0
    # at 10 hidden: C = 1000 - C = 500 of the steps for 50 episodes, and of their standard deviation over the seeds
    late = {C: sum(1_000 if episode <= 20 else 600 for episode in range(2, 51)) for C in (500, 1000)}
    steps = bootstrap_difference_ci(totals[1000] + late[1000] - 100 * 49 + 10_000, totals[500] + late[500] + 10_000)
    assert steps[0] == pytest.approx(-4_900.0)
    assert _intervals(slower_dqn.evidence)[:2] == [_shown(*steps, sign=True), _shown(*spread, sign=True)]
    # the project's defaults at 50 hidden: each run's median after episode 20 is 400 + 25 + its seed's shift
    medians = np.array([400 + 25 + 10.0 * (seed - 4.5) for _ in (500, 1000) for seed in range(10)])
    assert _intervals(solve_bdqn.evidence) == [_shown(*bootstrap_ci(medians))]
    assert solve_bdqn.outcome == inside(*bootstrap_ci(medians)[1:], 300, 500) == "reproduced"
    # the table: per panel and arm the runs that finished, and the first episode's mean over the seeds
    row = next(row for row in _table(text, "hidden / C") if row[:2] == ["50 / 1000", arm_label("bdqn")])
    assert _numbers(row[2]) == [10.0, 10.0] and _intervals(row[3]) == [_shown(*bootstrap_ci(firsts[:10]))]


def test_bootstrap_difference_of_standard_deviations():
    a, b = np.arange(10.0) * 3, np.arange(10.0)
    spread, low, high = bootstrap_difference_ci(a, b, statistic="std")
    assert spread == pytest.approx(2 * np.std(b, ddof=1)) and 0 < low < spread < high
    # one value has no standard deviation
    assert all(math.isnan(value) for value in bootstrap_difference_ci([1.0], b, statistic="std"))
    with pytest.raises(ValueError, match=r"statistic must be one of \['mean', 'std'\], got 'median'"):
        bootstrap_difference_ci(a, b, statistic="median")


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
    text = render(tmp_path, ["per"])["per"]
    did_not_improve, less_variance, improved = _claims(tmp_path, "per")
    # batch 32, C = 200: the same mean; a null claim whose interval includes 0 is not contradicted, never reproduced
    scores = {
        arm: np.array([spread[arm, 32, 200] * (seed - 14.5) for seed in range(10, 20)]) for arm in ("prioritized", "uniform")
    }
    level = bootstrap_difference_ci(scores["prioritized"] - 500, scores["uniform"] - 500)
    assert level[1] < 0 < level[2] and _intervals(did_not_improve.evidence) == [_shown(*level, sign=True)]
    assert did_not_improve.outcome == claim_outcome(level[1], level[2], "level") == "not contradicted"
    # its standard deviation over the seeds: a quarter of uniform's
    found = bootstrap_difference_ci(scores["prioritized"], scores["uniform"], statistic="std")
    assert found[0] == pytest.approx(-0.75 * np.std(scores["uniform"], ddof=1)) and found[2] < 0
    assert _intervals(less_variance.evidence) == [_shown(*found, sign=True)] and less_variance.outcome == "reproduced"
    # batch 16, C = 100: 100 ahead
    wiggle = 5.0 * (np.arange(10, 20) - 14.5)
    ahead = bootstrap_difference_ci(-400.0 + wiggle, -500.0 + wiggle)
    assert _intervals(improved.evidence) == [_shown(*ahead, sign=True)] and improved.outcome == "reproduced"
    assert _outcomes(text) == ["not contradicted", "reproduced", "reproduced"]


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
    text = render(tmp_path, ["timing"])["timing"]
    much_more, growing, double, slowest, slower_growth, gpu = _claims(tmp_path, "timing")
    assert [claim.outcome for claim in (much_more, growing, double, slowest, slower_growth)] == ["reproduced"] * 5
    assert gpu.outcome == "not shown" and not _numbers(gpu.evidence.split("(")[0])  # no CUDA run: no number
    assert sorted(_outcomes(text)) == sorted(["reproduced"] * 5 + ["not shown"])
    # at iteration 2, BDQN + PER minus each other arm (the seeds' offsets cancel)
    seconds = {arm: np.array([start[arm] + 0.01 * seed for seed in range(5)]) for arm in start}
    expected = {
        arm: _shown(*bootstrap_difference_ci(seconds["BDQN + PER"], seconds[arm]), 2, sign=True)
        for arm in start
        if arm != "BDQN + PER"
    }
    stated = re.findall(r"(?:iteration 2: |; )([^:;]+): ([^;]+) s", slowest.evidence)
    assert {arm: _intervals(value)[0] for arm, value in stated} == expected and expected["DQN"][0] == pytest.approx(0.2)
    # the growth from iteration 2 to 10: BDQN + PER 0.10 s, BDQN with cached targets 0.20 s
    assert _intervals(slower_growth.evidence) == [(-0.1, -0.1, -0.1)] and _numbers(slower_growth.evidence)[-2:] == [0.1, 0.2]
    # DQN the slowest at the start instead: contradicted
    table = read_data(tmp_path / "timing.csv")
    table.loc[table["arm"] == "DQN", "iteration_time_s"] += 1.0
    write_data(table, tmp_path / "timing.csv")
    slowest = _claims(tmp_path, "timing")[3]
    found = bootstrap_difference_ci(seconds["BDQN + PER"], seconds["DQN"] + 1.0)
    assert slowest.outcome == "contradicted" and _intervals(slowest.evidence)[0] == _shown(*found, 2, sign=True)
    assert found[2] < 0


def _lunar_records(seeds: Sequence[int]) -> pd.DataFrame:
    # step-shaped score curves (250 episodes): -60 everywhere but Algorithm 2 at 100 hidden (-300), DQN at 100 hidden
    # from episode 201 on (150) and BDQN with its defaults at 25 hidden from episode 51 on (10)
    records = []
    for arm in ("bdqn_alg2", "bdqn", "dqn"):
        for hidden in (25, 100):
            for seed in seeds:
                for episode in range(1, 251):
                    score = -300.0 if (arm, hidden) == ("bdqn_alg2", 100) else -60.0
                    if (arm, hidden) == ("dqn", 100) and episode > 200:
                        score = 150.0
                    if (arm, hidden) == ("bdqn", 25) and episode > 50:
                        score = 10.0
                    C = 600 if arm == "dqn" else 10_000
                    row = dict(arm=arm, hidden=hidden, C=C, gradient_steps=1, seed=seed, episode=episode, steps=100 * episode)
                    records.append(dict(row, episode_length=100, episode_return=score, score=score))
    return pd.DataFrame(records)


def _lunar_curve(frame: pd.DataFrame, arm: str, hidden: int) -> pd.Series:
    """The mean over the seeds of each run's 5-episode moving average of the score, per episode."""
    runs = frame[(frame["arm"] == arm) & (frame["hidden"] == hidden)].sort_values(["seed", "episode"])
    moving = runs.groupby("seed")["score"].transform(lambda score: score.rolling(5, min_periods=1).mean())
    return runs.assign(moving=moving).groupby("episode")["moving"].mean()


def test_report_of_lunar_lander_names_the_cells_outside_the_claim(tmp_path):
    frame = _lunar_records((0, 1))
    write_data(frame, tmp_path / "lunar-lander.csv")
    text = render(tmp_path, ["lunar-lander"])["lunar-lander"]
    claims = _claims(tmp_path, "lunar-lander")
    # 2 seeds are fewer than an interval needs: every claim is not shown, whatever its numbers say
    assert MIN_INTERVAL_SEEDS == 3 and [claim.outcome for claim in claims] == ["not shown"] * 6
    assert _outcomes(text) == ["not shown"] * 6 and all(_numbers(claim.evidence)[-2:] == [2, 3] for claim in claims)
    curves = {(arm, hidden): _lunar_curve(frame, arm, hidden) for arm in ("bdqn_alg2", "bdqn", "dqn") for hidden in (25, 100)}
    # per arm and size: Algorithm 2's sizes, then the defaults', then DQN's "about 200" at its largest, then "about -60"
    positive = {key: float((curve.loc[50:] > 0).mean()) for key, curve in curves.items()}
    about_200, about_60 = claims[4], claims[-1]
    dqn = curves["dqn", 100]
    # (the 5-episode moving average of the last 50 episodes: -18, 24, 66, 108, then 150)
    assert round(dqn.iloc[-50:].mean()) == 142
    assert _numbers(about_200.evidence) == [5, round(dqn.iloc[-50:].mean()), 50, 200, 180, dqn.max(), 2, 3]
    for claim, key in zip(claims[:4], [("bdqn_alg2", 25), ("bdqn_alg2", 100), ("bdqn", 25), ("bdqn", 100)], strict=True):
        assert _numbers(claim.evidence)[0] == round(100 * positive[key]), key
    plateaus = {key: float(curve.loc[20:200].median()) for key, curve in curves.items()}
    outside = [value for value in plateaus.values() if not -100 <= value <= -20]
    assert outside == [-300.0, 10.0]
    after = about_60.evidence.split(" for ")[1]
    assert _numbers(after.split("outside")[0]) == [len(plateaus) - len(outside), len(plateaus)]
    assert [_value(value) for value in re.findall(r"\(([\u2212\d,.]+)\)", after)] == outside
    # the table: per arm and size the median of episodes 20-200, the peak and its episode, the mean of the last 50,
    # the share of positive episodes from 50 on and the episodes at 200 or more
    for row in _table(text, "arm"):
        key = next(arm for arm in ("bdqn_alg2", "bdqn", "dqn") if arm_label(arm) == row[0]), int(row[1])
        curve = curves[key]
        expected = [
            plateaus[key],
            curve.max(),
            curve.idxmax(),
            curve.iloc[-50:].mean(),
            100 * positive[key],
            (curve >= 200).sum(),
        ]
        assert _numbers(" ".join(row[2:])) == [round(value) for value in expected], key
    # a third seed: the thresholds decide (DQN's 142 is not about 200; the defaults at 25 hidden are positive at 98% of
    # the episodes from 50 on; two of the six plateaus are outside -100 to -20)
    write_data(_lunar_records((0, 1, 2)), tmp_path / "lunar-lander.csv")
    outcomes = [claim.outcome for claim in _claims(tmp_path, "lunar-lander")]
    assert outcomes == ["reproduced", "reproduced", "contradicted", "reproduced", "contradicted", "contradicted"]
    # the budget of steps ends DQN's seed-0 run at 100 hidden after episode 230: the claim says what its curve averages
    early = (frame["arm"] == "dqn") & (frame["hidden"] == 100) & (frame["seed"] == 0) & (frame["episode"] > 230)
    write_data(frame[~early], tmp_path / "lunar-lander.csv")
    about_200 = _claims(tmp_path, "lunar-lander")[4]
    # from episode 231 on it averages 1 of the 2 seeds
    assert _numbers(about_200.evidence.split("its peak is")[1]) == [150, 231, 1, 2, 2, 3]


def test_verdict_words_follow_the_interval():
    # a claim that a difference is there: reproduced on its side, contradicted on the other, else not shown
    assert [claim_outcome(*bounds, "ahead") for bounds in ((1, 5), (-5, -1), (-1, 5))] == [
        "reproduced",
        "contradicted",
        "not shown",
    ]
    # a null claim ("no difference"): not contradicted where the interval includes 0, never reproduced
    assert [claim_outcome(*bounds, "level") for bounds in ((-1, 5), (0, 0), (1, 5), (-5, -1))] == [
        "not contradicted",
        "not contradicted",
        "contradicted",
        "contradicted",
    ]
    assert claim_outcome(math.nan, math.nan, "level") == "not shown"
    # several: contradicted if one is, reproduced if all are, not contradicted if all stand and one is only that
    assert combine(["reproduced", "not contradicted"]) == "not contradicted" and combine(["reproduced"] * 2) == "reproduced"
    assert (
        combine(["not contradicted", "not shown"]) == "not shown" and combine(["contradicted", "reproduced"]) == "contradicted"
    )
    assert combine([]) == "not shown"
    # fewer seeds than an interval needs: not shown whatever the numbers say, and the evidence says why
    claim = Claim("a claim", "reproduced", "Its numbers.")
    assert on_seeds(claim, MIN_INTERVAL_SEEDS) is claim
    few = on_seeds(claim, MIN_INTERVAL_SEEDS - 1)
    assert few.outcome == "not shown" and few.text == claim.text and few.evidence.startswith("Its numbers.")
    assert _numbers(few.evidence) == [MIN_INTERVAL_SEEDS - 1, MIN_INTERVAL_SEEDS]
    # the page lists contradicted claims first, then not shown, not contradicted and reproduced
    listed = claims_markdown([Claim(outcome, outcome, "") for outcome in reversed(OUTCOMES)])
    assert _outcomes(listed) == list(OUTCOMES)


def test_the_published_verdicts_follow_their_intervals():
    data = DOCS / "data"
    # the null claims of the published data: their intervals recomputed from the data files include 0, so they are not
    # contradicted, not reproduced
    double = load("double", data).table
    late = double[double["iteration"].between(20, 30)].groupby(["arm", "hidden", "C", "seed"])["score"].mean()
    (similar,) = _claims(data, "double")
    cells = sorted({key[1:3] for key in late.index})
    found = [bootstrap_difference_ci(late["Double BDQN", h, C].to_numpy(), late["BDQN", h, C].to_numpy()) for h, C in cells]
    assert all(low < 0 < high for _, low, high in found) and similar.outcome == "not contradicted"
    assert _numbers(similar.evidence)[-2:] == [len(found), len(found)]
    per = load("per", data).table
    late = per[per["iteration"].between(20, 30)].groupby(["arm", "batch", "C", "seed"])["score"].mean()
    did_not_improve = _claims(data, "per")[0]
    batch, C = per["batch"].max(), per["C"].max()
    level = bootstrap_difference_ci(late["prioritized", batch, C].to_numpy(), late["uniform", batch, C].to_numpy())
    assert level[1] < 0 < level[2] and _intervals(did_not_improve.evidence) == [_shown(*level, sign=True)]
    assert did_not_improve.outcome == "not contradicted"
    # Lunar Lander: its seeds are fewer than an interval needs, so none of its claims is shown either way
    seeds = load("lunar-lander", data).table["seed"].nunique()
    assert seeds < MIN_INTERVAL_SEEDS and {claim.outcome for claim in _claims(data, "lunar-lander")} == {"not shown"}
    # the first table of the page (current: test_pages_are_what_their_data_give) counts each figure's claims by outcome
    status = (DOCS / "results.md").read_text().split(BEGIN.format(name="status"))[1]
    for row in _table(status, "experiment"):
        counts = Counter(claim.outcome for claim in _claims(data, row[0].strip("`")))
        assert row[6].split(";")[0] == ", ".join(f"{counts[outcome]} {outcome}" for outcome in OUTCOMES if counts[outcome])


def test_report_stops_with_a_message_where_it_cannot_rewrite(tmp_path, monkeypatch, capsys):
    # the default pages, in a folder without them; a page without generated sections; a data folder that is not there
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    for argv, named in (
        ([], "--data docs/data"),
        (["--data", "data"], "docs/results.md"),
        (["--data", "data", "--page", "page.md"], "page.md"),
        (["--data", "data", "--page", "page.md", "other.md"], "page.md"),
    ):
        (tmp_path / "page.md").write_text("# A page\n\nno generated section\n")
        (tmp_path / "other.md").write_text(_page(["per"]))
        with pytest.raises(SystemExit) as stopped:
            experiment_main(["report", *argv])
        error = capsys.readouterr().err
        assert stopped.value.code == 2 and named in error and "Traceback" not in error
        # nothing written: every page is checked before any is rewritten
        assert (tmp_path / "other.md").read_text() == _page(["per"]) and sorted(p.name for p in tmp_path.iterdir()) == [
            "data",
            "other.md",
            "page.md",
        ]
    assert "has no generated section" in error
    with pytest.raises(ValueError, match=r"no such page"):
        page_sections(tmp_path / "missing.md")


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
    table = _model_complexity_data(data / "model-complexity.csv")
    page = tmp_path / "results.md"
    page.write_text(_page(["model-complexity", "update-rate"]))
    assert research_main(["report", "--data", str(data), "--page", str(page)]) == 0
    assert ", ".join(section_names(page.read_text())) in capsys.readouterr().out
    text = page.read_text()
    # the text outside the markers is as it was
    restored = re.sub(r"( begin -->\n).*?(\n<!-- generated: )", r"\1old\2", text, flags=re.DOTALL)
    assert restored == _page(["model-complexity", "update-rate"])
    status = text.split(BEGIN.format(name="status"))[1].split(END.format(name="status"))[0]
    rows = {row[0]: row for row in _table(status, "experiment")}
    # model-complexity: its runs and reporting seeds from the data file, its claims counted by outcome
    runs = len(table.drop_duplicates(["arm", "hidden", "seed"]))
    row = rows["`model-complexity`"]
    assert _numbers(row[5].split("(")[1]) == [runs] and row[4] == seed_text(sorted(table["seed"].unique()))
    counts = Counter(claim.outcome for claim in _claims(data, "model-complexity"))
    assert row[6] == ", ".join(f"{counts[outcome]} {outcome}" for outcome in OUTCOMES if counts[outcome])
    # update-rate has no data file: the seeds its full profile will run, and no number in its section
    full = sorted({spec.seed for spec in EXPERIMENTS["update-rate"].specs("full")})
    assert rows["`update-rate`"][4].startswith(seed_text(full)) and rows["`update-rate`"][5] == "**none yet**"
    update_rate = text.split(BEGIN.format(name="update-rate"))[1].split(END.format(name="update-rate"))[0]
    assert update_rate.strip() == missing("update-rate") and not _intervals(update_rate)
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


def _search_finals(level: float, seeds: Sequence[int]) -> np.ndarray:
    """Per seed of :func:`_lunar_search_files` the mean return of its final evaluation over 100 episodes."""
    return np.array([level + seed - 5 + np.mean([k % 11 for k in range(1, 101)]) for seed in seeds])


def _search_paragraph(part: str) -> tuple[str, list[list[str]]]:
    """A part of the search's section: its verdict paragraph (code spans removed) and its table."""
    return re.sub(r"`[^`]*`", "", part.split("\n\n")[1]), _table(part, "config")


def test_report_of_the_lunar_lander_search(tmp_path):
    levels = {"bdqn_c2500_g16": 190.0, "bdqn_c2500_g8": 150.0, "dqn_g4": 150.0, "dqn_g16": 170.0}
    for chosen in (190.0, 260.0, 193.5):
        levels["bdqn_c2500_g16"] = chosen
        _lunar_search_files(tmp_path, chosen=chosen)
        text = render(tmp_path, ["lunar-lander-search"])["lunar-lander-search"]
        reporting, held_out = text.split("Held-out seeds")
        for part, seeds in ((reporting.split("Reporting seeds")[1], range(5)), (held_out, range(5, 10))):
            paragraph, table = _search_paragraph(part)
            # the final score of a run: the mean over its longest final evaluation (100 episodes), then over the seeds;
            # the chosen BDQN, then each DQN with its difference
            finals = {config: _search_finals(level, seeds) for config, level in levels.items()}
            found = bootstrap_ci(finals["bdqn_c2500_g16"])
            expected = [_shown(*found)]
            for dqn in ("dqn_g16", "dqn_g4"):
                against = bootstrap_difference_ci(finals["bdqn_c2500_g16"], finals[dqn])
                expected += [_shown(*bootstrap_ci(finals[dqn])), _shown(*against, sign=True)]
                assert side(*against[1:]) == "ahead"
            assert _intervals(paragraph) == expected
            # the goal is reached where the whole interval lies at 200 or above, not where the mean alone does
            reached = found[1] >= 200
            assert paragraph.startswith("**Goal of 200 reached**" if reached else "**Goal of 200 not reached**")
            if chosen == 193.5 and seeds == range(5, 10):
                assert found[1] < 200 <= found[0] and not reached  # the mean above the goal, its interval not
            # per configuration: its seeds, its final models, the curve (each seed at level + seed at both points)
            for row in table:
                config = row[0].strip("`")
                curve = levels[config] + np.mean(list(seeds))
                assert row[1] == seed_text(seeds) and _intervals(row[2]) == [_shown(*bootstrap_ci(finals[config]))]
                assert _numbers(row[3]) == [2 * (curve >= 200), 2] and _numbers(row[5]) == [round(curve), 10_000]
            assert [row[0].strip("`") for row in table] == [c for c in levels if seeds == range(5) or c != "bdqn_c2500_g8"]


def test_lunar_lander_search_runs_add_up(tmp_path):
    # runs made at different times add up in the folder: the page reads whichever of them are there
    _lunar_search_files(tmp_path, chosen=190.0, held_out_seeds=())
    text = render(tmp_path, ["lunar-lander-search"])["lunar-lander-search"]
    assert "**Held-out seeds 5-9: not run yet**" in text and not _intervals(text.split("Held-out")[1])
    configs = ("bdqn_c2500_g16", "dqn_g4", "dqn_g16")
    levels = {"bdqn_c2500_g16": 260.0, "dqn_g4": 150.0, "dqn_g16": 170.0}
    for folder, seeds in (("two", (5, 6)), ("four", (5, 6, 7, 8)), ("one", (5,))):
        _lunar_search_files(tmp_path / folder, chosen=260.0, held_out_seeds=seeds)
        text = render(tmp_path / folder, ["lunar-lander-search"])["lunar-lander-search"]
        reporting, held_out = text.split("Held-out seed")
        paragraph, table = _search_paragraph(held_out)
        # no verdict on the goal before all of the part's 5 seeds have run: the seeds run, then the final score
        finals = {config: _search_finals(levels[config], seeds) for config in configs}
        few = len(seeds) < MIN_INTERVAL_SEEDS
        assert paragraph.startswith("**Goal of 200: no verdict yet**")
        assert _numbers(paragraph)[:4] == [200, len(seeds), 5, round(finals["bdqn_c2500_g16"].mean())]
        # each DQN's final score and the difference, with no interval (and no side) from fewer than 3 seeds
        for dqn in ("dqn_g16", "dqn_g4"):
            against = finals["bdqn_c2500_g16"].mean() - finals[dqn].mean()
            assert round(finals[dqn].mean()) in _numbers(paragraph) and round(against) in _numbers(paragraph)
        assert bool(_intervals(paragraph)) is not few and ("ahead" in paragraph) is not few
        assert "distinguishable" not in paragraph
        # the runs still to make, per configuration, and how many of the part's runs the numbers are of
        left = seed_text(sorted(set(range(5, 10)) - set(seeds)))
        missing_runs = held_out.split("\n\n")[1].split("Not run yet: ")[1]
        assert re.findall(r"`(\w+)` \(seeds? ([^)]*)\)", missing_runs) == [(config, left) for config in configs]
        assert _numbers(missing_runs.split(";")[-1]) == [len(configs) * len(seeds), len(configs) * 5]
        # the table: the seeds run; the curve's lower bound only from 3 seeds on
        for row in table:
            assert row[1] == seed_text(seeds) and _numbers(row[2])[0] == round(finals[row[0].strip("`")].mean())
            assert (row[4].startswith("n/a")) is few
            assert not few or _numbers(row[4]) == ([len(seeds)] if len(seeds) > 1 else [])
        # the reporting part is complete: nothing missing there
        assert "Not run yet" not in reporting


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
    for name in REPORT_PAGES:
        page = tmp_path / name
        page.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(DOCS.parent / name, page)
        update_page(page, DOCS / "data")
        assert page.read_text() == (DOCS.parent / name).read_text(), name


def test_report_draws_the_benchmark_figures_next_to_its_page(tmp_path):
    # the benchmark page through the one report command: its text unchanged, its three figures next to it, PNGs of the
    # size of those in docs/images (the bytes depend on matplotlib's version)
    page = tmp_path / "benchmark.md"
    shutil.copyfile(DOCS / "benchmark.md", page)
    assert research_main(["report", "--data", str(DOCS / "data"), "--page", str(page)]) == 0
    assert page.read_text() == (DOCS / "benchmark.md").read_text()
    for name in ("benchmark_curves.png", "benchmark_profile.png", "benchmark_members.png"):
        drawn, committed = ((folder / name).read_bytes()[:24] for folder in (tmp_path / "images", DOCS / "images"))
        assert drawn[:8] == b"\x89PNG\r\n\x1a\n" and drawn[16:24] == committed[16:24], name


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
    out, elsewhere = tmp_path / "out", tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    monkeypatch.setattr("sys.argv", ["research/__main__.py", "per", "--out", str(out), "--publish=/x/docs"])
    summary = run_experiment("per", profile="smoke", out=out, progress=False, only={"batch_size": "8", "seed": "10"})
    assert summary["command"] == "python -m research per"
    # a run writes under its output folder only: nothing in the working folder, nothing beside the output folder
    assert not any(elsewhere.iterdir()) and sorted(path.name for path in tmp_path.iterdir()) == ["cwd", "out"]


def _rerun(data: Path, commit: str, rows: list[dict[str, Any]], date: str, **meta: Any) -> None:
    (data / "reruns").mkdir(exist_ok=True)
    write_data(pd.DataFrame(rows), data / "reruns" / f"per-{commit}.csv")
    meta.update(commit=commit, date=date, machine="x86_64 Test CPU, 2 cores", command="python -m research per --jobs 1")
    (data / "reruns" / f"per-{commit}.json").write_text(json.dumps(meta))


def test_a_rerun_names_the_verdicts_it_changes(tmp_path):
    write_data(pd.DataFrame(_per_rows()), tmp_path / "per.csv")
    published = render(tmp_path, ["per"])["per"]
    claims = _claims(tmp_path, "per")
    # a rerun of the same scores: every verdict the same; one where batch 16, C = 100 is level: that verdict moves
    times = {arm: dict(runs=40, total_s=400.0, median_s=10.0, min_s=5.0, max_s=20.0) for arm in ("prioritized", "uniform")}
    _rerun(tmp_path, "bbbbbbb", _per_rows(ahead_by=0.0), "2026-12-21", arm_wall_time_s=times)
    _rerun(tmp_path, "aaaaaaa", _per_rows(), "2026-12-20")
    (tmp_path / "reruns" / "per-notacommit.csv").write_text("not a rerun")  # not named by a commit: not read
    sections = render(tmp_path, ["per"])
    text = sections["per"]
    assert text.startswith(published.split("\n\n![")[0])  # the published verdicts and tables stay as they were
    same, moved = [paragraph for paragraph in text.split("\n\n") if paragraph.startswith("Rerun: ")]
    # oldest first; each names its file, commit, date, machine and command from its own .json
    runs = len(pd.DataFrame(_per_rows()).drop_duplicates(["arm", "batch", "C", "seed"]))
    for paragraph, commit, date in ((same, "aaaaaaa", "2026-12-20"), (moved, "bbbbbbb", "2026-12-21")):
        meta = json.loads((tmp_path / "reruns" / f"per-{commit}.json").read_text())
        assert meta["machine"] in paragraph and meta["command"] in paragraph and f"per-{commit}.csv" in paragraph
        assert date in paragraph and meta["date"] == date
    # the runs that score otherwise: none, then the 10 seeds of batch 16, C = 100 for prioritized replay
    for paragraph, changed in ((same, 0), (moved, 10)):
        assert _numbers(paragraph.split("`; ")[1].split(".")[0]) == [changed, runs]
    # its wall time per arm, then how many of the verdicts hold
    wall = moved.split("range): ")[1]
    assert _numbers(wall.split(". ")[0]) == [400, 40, 10, 5, 20] * 2
    rerun = RENDERERS["per"](Published("per", read_data(tmp_path / "reruns" / "per-bbbbbbb.csv"), {})).claims
    held = sum(first.outcome == second.outcome for first, second in zip(claims, rerun, strict=True))
    assert held == 2 and _numbers(wall.split(". ")[1])[:2] == [held, len(claims)]
    # the verdict that moves: with batch 16 and C = 100, reproduced above (+100), not shown on the rerun (+0)
    line = next(line for line in text.splitlines() if line.startswith("- **differs on the rerun**"))
    wiggle = 5.0 * (np.arange(10, 20) - 14.5)
    above, again = (bootstrap_difference_ci(-500.0 + ahead + wiggle, -500.0 + wiggle) for ahead in (100.0, 0.0))
    assert _intervals(line) == [_shown(*above, sign=True), _shown(*again, sign=True)]
    assert claims[2].outcome == claim_outcome(above[1], above[2], "ahead") == "reproduced"
    assert claim_outcome(again[1], again[2], "ahead") == "not shown"
    # the page's first table counts the claims of the published runs, and the one a rerun changes
    row = next(row for row in _table(sections["status"], "experiment") if row[0] == "`per`")
    counts = Counter(claim.outcome for claim in claims)
    expected = ", ".join(f"{counts[outcome]} {outcome}" for outcome in OUTCOMES if counts[outcome])
    assert row[6] == f"{expected}; {len(claims) - held} differs on the rerun"
    assert counts == {"not contradicted": 1, "reproduced": 2}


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
    paragraph = next(paragraph for paragraph in text.split("\n\n") if paragraph.startswith("Rerun: "))
    # the same runs, none of which scores otherwise: no verdict differs
    assert _numbers(paragraph.split("the same")[1].split("runs")[0]) == [runs]
    assert _numbers(paragraph.split(";")[-1].split(".")[0]) == [0, runs]
    assert not any(line.startswith("- **differs on the rerun**") for line in text.splitlines())


def test_a_bound_that_is_not_zero_never_reads_zero():
    # the side of a difference is read from its bounds: +0.0187 shows as +0.02, not +0
    assert interval(71.5, 0.0187, 177.2, sign=True) == "+72 [+0.02, +177]"
    assert interval(-5.0, -9.0, -0.0004, sign=True) == "\u22125 [\u22129, \u22120.0004]"
    assert interval(3.0, 0.0, 6.0, sign=True) == "+3 [+0, +6]"  # a bound of exactly 0 stays 0
    assert interval(3.0, 0.00001, 6.0) == "3 [1e-05, 6]"
    assert interval(-191.2, -215.4, -169.0) == "\u2212191 [\u2212215, \u2212169]"
