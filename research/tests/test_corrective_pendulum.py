"""The corrective study's Pendulum check (research/studies/corrective_pendulum.py): its runs, data file and verdicts."""

import copy
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from research.harness.runner import resolve_hyperparams
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci
from research.report.pages import BEGIN, END
from research.studies import corrective_pendulum


@pytest.fixture(scope="module")
def study() -> dict:
    return corrective_pendulum.read_study()


def test_the_runs_are_every_arm_at_equal_gradient_steps_on_seeds_that_chose_nothing(study: dict) -> None:
    specs = corrective_pendulum.specs(study)
    assert len(specs) == len({spec.run_id for spec in specs}) == 7 * 2 * 10
    assert {spec.variant for spec in specs} == {"bdqn_ln", "bdqn_ln_n3", "bdqn_n3", "bdqn", "dqn_gs2", "dqn_gs2_n3", "dqn"}
    assert {spec.hidden for spec in specs} == {10, 20}
    seeds = {spec.seed for spec in specs}
    assert seeds == set(range(10, 20)) and not seeds & (set(range(10)) | {100, 101, 102})
    settings = {(spec.variant, spec.hidden): resolve_hyperparams(spec)[1] for spec in specs if spec.seed == 10}
    chosen, block = settings["bdqn_ln", 10], settings["bdqn", 10]
    assert chosen["policy_kwargs"] == {**block["policy_kwargs"], "layer_norm": True} == {
        "net_arch": [10], "residual_init": "zero_output", "layer_norm": True
    }  # fmt: skip
    assert (
        settings["bdqn_ln_n3", 10]["n_steps"] == 3 and settings["bdqn_ln_n3", 10]["policy_kwargs"] == chosen["policy_kwargs"]
    )
    # the comparison's DQN takes the BDQN block's gradient steps; the thesis' DQN one
    assert (
        chosen["gradient_steps"] == settings["dqn_gs2", 20]["gradient_steps"] == 2 == 2 * settings["dqn", 20]["gradient_steps"]
    )
    assert {spec.n_iterations for spec in specs} == {30} and {spec.overrides["target_update_interval"] for spec in specs} == {
        200
    }


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"grid": [1]}, "the keys must be"),
        ({"compare": [["bdqn_ln", "dqn_gs3"]]}, "compare must be a list of pairs of the arms"),
        ({"compare": ["bdqn_ln", "dqn_gs2"]}, "compare must be a list of pairs"),
    ],
)
def test_a_bad_study_file_names_the_key(tmp_path: Path, study: dict, change: dict, message: str) -> None:
    bad = tmp_path / "bad.yml"
    bad.write_text(yaml.safe_dump({**copy.deepcopy(study), **change}))
    with pytest.raises(ValueError, match=rf"^{bad}: {message}"):
        corrective_pendulum.read_study(bad)


def _table(study: dict) -> pd.DataFrame:
    """Scores after each of 30 iterations: bdqn_ln 100 ahead of dqn_gs2 at 10 hidden, level at 20, noise per seed."""
    rng = np.random.default_rng(0)
    rows = []
    for arm, level in (("bdqn_ln", -200.0), ("bdqn", -300.0), ("dqn_gs2", -300.0), ("dqn", -400.0)):
        for hidden in (10, 20):
            for seed in range(10, 20):
                offset = rng.normal(0.0, 5.0) + (0.0 if arm != "bdqn_ln" or hidden == 10 else -100.0)
                for iteration in range(1, 31):
                    score = level + offset + (0.0 if iteration >= 20 else -1000.0)
                    per_step = 2 if arm != "dqn" else 1
                    row = dict(arm=arm, hidden=hidden, C=200, gradient_steps=per_step, seed=seed, iteration=iteration)
                    rows.append(row | dict(steps=200 * iteration, score=score, train_time_s=iteration / 10, commit="abc"))
    return pd.DataFrame(rows)


def test_the_section_gives_each_arm_s_interval_and_the_verdict_the_interval_says(study: dict) -> None:
    table = _table(study)
    text = corrective_pendulum.section(table, study)
    runs = corrective_pendulum.per_run(table, study["protocol"]["late"])
    assert len(runs) == 80 and set(runs.late_mean.round(6)) == set(runs.final.round(6))
    for (arm, hidden), group in runs.groupby(["arm", "hidden"]):
        mean, low, high = bootstrap_ci(group.late_mean.to_numpy())
        assert f"| {hidden} | `{arm}` | {mean:.1f} [{low:.1f}, {high:.1f}] |" in text
    a, b = (
        runs[(runs.arm == arm) & (runs.hidden == 10)].sort_values("seed").late_mean.to_numpy() for arm in study["compare"][0]
    )
    difference, low, high = bootstrap_difference_ci(a, b)
    assert low > 0 and f"at 10 hidden {difference:+.1f} [{low:+.1f}, {high:+.1f}]: `bdqn_ln` ahead" in text
    assert "at 20 hidden" in text and "`bdqn_ln` not distinguishable." in text
    # a comparison sentence per pair of the study file: the second's arm has no runs in this table
    assert (
        "`bdqn_ln_n3` against `dqn_gs2` (equal gradient steps)" in text
        and "at 10 hidden: not run; at 20 hidden: not run." in text
    )
    assert "80 runs on seeds 10-19, made at abc" in text


def test_report_rewrites_only_the_generated_section(tmp_path: Path, study: dict) -> None:
    data, page = tmp_path / "data.csv", tmp_path / "page.md"
    _table(study).to_csv(data, index=False)
    page.write_text("before\n")
    with pytest.raises(SystemExit, match="has no generated section"):
        corrective_pendulum.report(data, page, study)
    begin, end = (marker.format(name=corrective_pendulum.SECTION) for marker in (BEGIN, END))
    page.write_text(f"before\n{begin}\nold\n{end}\nafter\n")
    corrective_pendulum.report(data, page, study)
    text = page.read_text()
    assert text.startswith(f"before\n{begin}\n| hidden |") and text.endswith(f"{end}\nafter\n")
    assert "old" not in text


def test_a_run_and_its_data_file(tmp_path: Path, study: dict) -> None:
    small = copy.deepcopy(study)
    small["protocol"] = dict(C=200, iterations=1, late=[1, 1])
    small["hidden"], small["seeds"]["held_out"] = [4], [10]
    with pytest.raises(SystemExit, match=r"7 of 7 runs not finished \(run first\)"):
        corrective_pendulum.collect(tmp_path / "runs", tmp_path / "data.csv", small)
    corrective_pendulum.run(tmp_path / "runs", 1, small)
    table = corrective_pendulum.collect(tmp_path / "runs", tmp_path / "data.csv", small)
    assert list(table.columns) == ["arm", *corrective_pendulum.COLUMNS, "commit"]
    assert sorted(table.arm) == ["bdqn", "bdqn_ln", "bdqn_ln_n3", "bdqn_n3", "dqn", "dqn_gs2", "dqn_gs2_n3"]
    assert set(table.iteration) == {1}
    assert table.score.between(-2000.0, 0.0).all() and table.commit.notna().all()
    assert pd.read_csv(tmp_path / "data.csv").shape == table.shape


def test_the_page_recomputes_from_the_committed_data(tmp_path: Path, study: dict) -> None:
    page = tmp_path / "bdqn.md"
    page.write_text(corrective_pendulum.PAGE.read_text())
    corrective_pendulum.report(corrective_pendulum.DATA, page, study)
    assert page.read_text() == corrective_pendulum.PAGE.read_text()
    table = pd.read_csv(corrective_pendulum.DATA)
    # every arm at both hidden sizes on the ten seeds, 30 iterations each, each arm at one commit
    assert table.groupby(["arm", "hidden"]).seed.nunique().eq(10).all() and set(table.iteration) == set(range(1, 31))
    assert len(table) == 140 * 30 and table.groupby("arm").commit.nunique().eq(1).all()
