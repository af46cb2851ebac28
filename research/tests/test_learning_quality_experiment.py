"""``python -m research learning-quality`` (docs/learning_quality.md): the ablation, the grid it chooses, the report."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from research.harness.cli import main as research_main
from research.studies.learning_quality import (
    BDQN_VARIANTS,
    LEARNING_QUALITY,
    LITERAL,
    choose_best,
    grid_specs,
    target_checks,
    target_met,
)
from research.harness.registry import EXPERIMENTS, run_experiment

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
STUDY = Path(__file__).resolve().parents[2] / "docs" / "data" / "learning_quality_study.json"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("learning-quality")
    summary = run_experiment("learning-quality", profile="smoke", jobs=1, out=out, progress=False)
    return out, summary, pd.read_csv(out / "learning-quality" / "results.csv")


def test_full_profile_is_the_published_study():
    # the runs of docs/learning_quality.md: 290 in the ablation, 470 with the grid of zero_output_noclip_gs2
    assert EXPERIMENTS["learning-quality"] is LEARNING_QUALITY
    settings = LEARNING_QUALITY.settings("full")
    ablation = LEARNING_QUALITY.specs("full")
    assert len({spec.run_id for spec in ablation}) == 290
    grid = grid_specs(settings, LEARNING_QUALITY.seeds("full"), "zero_output_noclip_gs2")
    assert len({spec.run_id for spec in ablation + grid}) == 470
    assert {spec.variant for spec in grid} == {"zero_output_noclip_gs2", "dqn", "dqn_gs2"}
    # the ids of the published runs: a rerun into their folder reuses them
    by_key = {(spec.variant, spec.hidden, spec.seed): spec for spec in ablation}
    assert by_key["zero_output_noclip_gs2", 10, 0].run_id == "bdqn-h10-s0-9b51c067cf"
    assert by_key["dqn_gs2", 20, 9].run_id == "dqn_baseline-h20-s9-2329741366"
    # every variant states every studied option, C and the evaluation come from the Zoo block and the runner
    for spec in ablation:
        assert spec.n_iterations == 30 and spec.n_eval_episodes == 5 and "target_update_interval" not in spec.overrides
        if spec.algo == "bdqn":
            assert set(spec.overrides) == set(LITERAL)
            assert set(spec.overrides["policy_kwargs"]) == {"residual_init", "reset_optimizer", "shrinkage"}
    assert BDQN_VARIANTS["zero_output_noclip_gs2"] == dict(
        policy_kwargs=dict(residual_init="zero_output", reset_optimizer=True, shrinkage=1.0),
        max_grad_norm=None,
        loss="huber",
        gradient_steps=2,
    )


def test_smoke_chooses_the_best_variant_and_runs_its_grid(smoke):
    _, summary, rows = smoke
    settings = LEARNING_QUALITY.settings("smoke")
    late = settings["late"]
    # the criterion, recomputed from the rows: per run the mean over the late window, then over seeds and the
    # ablation's hidden sizes (not the grid's)
    ablation = rows["variant"].isin(settings["variants"]) & rows["hidden"].isin(settings["ablation_hidden"])
    window = rows[rows["iteration"].between(*late) & ablation]
    criterion = window.groupby(["variant", "hidden", "run_id"])["score"].mean().groupby(["variant", "hidden"]).mean()
    criterion = criterion.groupby("variant").mean()
    best = summary["headline"]["best_variant"]
    assert best == criterion.idxmax()
    assert summary["headline"]["criterion"] == pytest.approx(criterion.to_dict())
    assert list(summary["headline"]["criterion"]) == list(criterion.sort_values(ascending=False).index)
    assert summary["headline"]["targets"] == {}  # the targets need the full profile's hidden sizes
    # the follow-up: the grid for the best variant and DQN with 1 and with its gradient steps; shared runs once
    ablation = LEARNING_QUALITY.specs("smoke")
    grid = grid_specs(settings, LEARNING_QUALITY.seeds("smoke"), best)
    assert set(rows["run_id"]) == {spec.run_id for spec in ablation + grid}
    assert summary["n_runs"] == len({spec.run_id for spec in ablation + grid}) < len(ablation) + len(grid)
    steps = BDQN_VARIANTS[best]["gradient_steps"]
    labels = {best, "dqn"} | ({f"dqn_gs{steps}"} if steps > 1 else set())
    for label in labels:
        assert set(rows[rows["variant"] == label]["hidden"]) >= set(settings["grid_hidden"])
    assert (rows.groupby(["run_id", "variant"]).size() == settings["iterations"]).all()


def test_smoke_report_files(smoke):
    out, summary, rows = smoke
    directory = out / "learning-quality"
    settings = LEARNING_QUALITY.settings("smoke")
    table = pd.read_csv(directory / "summary.csv")
    # one row per variant and hidden size, n seeds each; the seed mean of the scores after the last iteration
    assert len(table) == rows.groupby(["variant", "hidden"]).ngroups and (table["n"] == settings["seeds"]).all()
    last = rows[rows["iteration"] == settings["iterations"]].groupby(["variant", "hidden"])["score"].mean()
    np.testing.assert_allclose(table.set_index(["variant", "hidden"])["final_mean"].sort_index(), last.sort_index())
    ablation_table = (directory / "ablation_table.md").read_text().splitlines()
    assert len(ablation_table) == 2 + len(settings["variants"]) + 2  # header, rule, the variants, dqn, dqn_gs2
    assert (directory / "grid_table.md").read_text().count("\n") == 2 + len(settings["grid_hidden"])
    grid = pd.read_csv(directory / "learning_quality_grid.csv")
    assert summary["headline"]["best_variant"] in set(grid["variant"]) and "dqn" in set(grid["variant"])
    assert set(grid["iteration"]) == set(range(1, settings["iterations"] + 1))
    assert "learning_quality_heatmaps_dqn.png" in summary["figures"]
    for figure in summary["figures"]:
        assert (directory / figure).read_bytes().startswith(PNG_MAGIC)
    stored = json.loads((directory / "summary.json").read_text())
    assert stored["headline"]["best_variant"] == summary["headline"]["best_variant"]


def test_publish_copies_what_the_docs_show(smoke, tmp_path, capsys, smoke_publishes):
    out, summary, _ = smoke
    args = ["learning-quality", "--profile", "smoke", "--jobs", "1", "--out", str(out), "--no-progress"]
    # finished: read back, not run again; the figures and tables go where the docs page takes them from
    with smoke_publishes():
        assert research_main([*args, "--publish", str(tmp_path)]) == 0
    assert f"learning-quality: {summary['n_runs']} runs" in capsys.readouterr().out
    assert sorted(path.name for path in (tmp_path / "images").iterdir()) == sorted(summary["figures"])
    names = sorted(path.name for path in (tmp_path / "data").iterdir())
    assert names == [
        "learning-quality.csv",
        "learning_quality_grid.csv",
        "learning_quality_study.json",
        "learning_quality_summary.csv",
    ]
    # the per-run data: one row per run and iteration; the study reports its grid on the seeds that chose it
    data = pd.read_csv(tmp_path / "data" / "learning-quality.csv")
    assert len(data) == summary["n_runs"] * LEARNING_QUALITY.settings("smoke")["iterations"]
    assert list(data.columns) == ["arm", "hidden", "C", "gradient_steps", "seed", "iteration", "score", "wall_time_s"]
    assert not summary["held_out"] and summary["chosen"][0]["study"] == "learning-quality"
    published = pd.read_csv(tmp_path / "data" / "learning_quality_summary.csv")
    pd.testing.assert_frame_equal(published, pd.read_csv(out / "learning-quality" / "summary.csv"))


def test_choose_best_and_targets():
    summary = pd.DataFrame(
        dict(
            variant=["a", "a", "b", "b", "dqn"],
            hidden=[10, 20, 10, 20, 10],
            late_mean_mean=[-500.0, -300.0, -450.0, -400.0, -100.0],
        )
    )
    best, criterion = choose_best(summary, ["a", "b"], [10, 20])
    assert best == "a" and criterion.to_dict() == {"a": -400.0, "b": -425.0}  # DQN is not a candidate
    assert choose_best(summary, ["c"], [10])[0] is None
    best = "zero_output_noclip_gs2"
    per_run = pd.DataFrame(
        [
            dict(variant=label, hidden=hidden, seed=seed, late_mean=late + seed, final=final + seed)
            for label, late, final in ((best, -300.0, -190.0), ("dqn", -400.0, -150.0), ("dqn_gs2", -250.0, -150.0))
            for hidden in (8, 10, 20)
            for seed in range(3)
        ]
    )
    checks = target_checks(per_run, best, (20, 30))
    assert checks[f"h8_late_{best}_minus_dqn"]["difference"] == pytest.approx(100.0)
    assert checks[f"h8_late_{best}_minus_dqn"]["met"] and not checks[f"h10_late_{best}_minus_dqn_gs2"]["met"]
    assert checks[f"h20_final_{best}"]["mean"] == pytest.approx(-189.0) and checks[f"h20_final_{best}"]["met"]
    assert checks["h20_final_best_of_all_variants"]["variant"] == best
    # a higher mean whose interval includes 0 is not met: DQN at 2 steps 51 behind, with seeds 200 apart
    per_run.loc[per_run["variant"] == "dqn_gs2", "late_mean"] = [-350.0 + 100 * (seed - 1) for seed in range(3)] * 3
    check = target_checks(per_run, best, (20, 30))[f"h8_late_{best}_minus_dqn_gs2"]
    low, high = check["difference_ci95"]
    assert check["difference"] == pytest.approx(51.0) and low < 0 < high and not check["met"]


def test_a_target_is_met_only_where_its_interval_says_so():
    assert target_met(0.0, 0.0) and target_met(-150.0, -200.0)
    assert not target_met(-0.5, 0.0) and not target_met(math.nan, 0.0) and not target_met(-201.0, -200.0)
    # the published study: each target's met follows from the interval it records (none without one)
    targets = json.loads(STUDY.read_text())["headline"]["targets"]
    assert len(targets) == 6
    for name, target in targets.items():
        low = target.get("difference_ci95", target.get("ci95", [math.nan]))[0]
        bound = 0.0 if "difference_ci95" in target else target["threshold"]
        assert target["met"] == target_met(low, bound), name
    # a difference whose interval includes 0 is never met, whatever its mean
    for name, target in targets.items():
        if "difference_ci95" in target and target["difference_ci95"][0] < 0 < target["difference_ci95"][1]:
            assert not target["met"], name


def test_listed_with_its_follow_up(capsys):
    assert research_main(["--list"]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("learning-quality"))
    assert "learning_quality.md" in line and "smoke 5, full 290 + a follow-up" in line


def _data(shift: dict[str, float], seeds: int = 3) -> pd.DataFrame:
    """A data file of every run of the full profile on ``seeds`` seeds: each arm's score is one curve + its shift."""
    settings = LEARNING_QUALITY.settings("full")
    runs = {(variant, hidden) for variant in settings["variants"] for hidden in settings["ablation_hidden"]}
    runs |= {("dqn", hidden) for hidden in (*settings["dqn_hidden"], *settings["grid_hidden"])}
    runs |= {("dqn_gs2", hidden) for hidden in settings["ablation_hidden"]}
    runs |= {(label, hidden) for label in ("zero_output_noclip_gs2", "dqn_gs2") for hidden in settings["grid_hidden"]}
    steps = {**{key: value["gradient_steps"] for key, value in BDQN_VARIANTS.items()}, "dqn": 1, "dqn_gs2": 2}
    rows = [
        dict(arm=arm, hidden=hidden, C=200, gradient_steps=steps[arm], seed=seed, iteration=iteration,
             score=-1000.0 + 10 * iteration + shift.get(arm, 0.0), wall_time_s=0.5 * iteration + seed)
        for arm, hidden in sorted(runs) for seed in range(seeds) for iteration in range(1, 31)
    ]  # fmt: skip
    return pd.DataFrame(rows)


def test_page_sections_are_computed_from_the_data():
    from research.studies.learning_quality import page_sections

    sections = page_sections(_data({"zero_output_noclip_gs2": 300.0, "dqn_gs2": 100.0, "warm_start": -50.0}))
    # the page writes a true minus sign; the test reads it as "-"
    lines = sections["comparisons"].replace("\u2212", "-").splitlines()[2:]
    comparisons = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in lines}
    # a constant shift: the difference is the shift at every hidden size, its interval a point
    assert comparisons["`warm_start` - `zero_output`"][2:4] == ["-50 [-50, -50]: behind"] * 2
    assert comparisons["`zero_output_noclip_gs2` - `dqn_gs2`"][2:4] == ["+200 [+200, +200]: ahead"] * 2
    # arms with the same curves: no difference, and every run counted as scoring the same
    assert comparisons["`zero_output_noclip` - `zero_output`"][2:5] == ["+0 [+0, +0]: not distinguishable"] * 2 + ["6 of 6 |"]
    assert comparisons["`warm_start` - `zero_output`"][4] == "0 of 6 |"
    # the best variant (the highest shift) is the grid's, and its targets are met against both DQNs
    assert sections["grid"].splitlines()[0].startswith("| hidden | zero_output_noclip_gs2 it 20-30 |")
    targets = sections["targets"].splitlines()[2:]
    assert [line.rsplit(" | ", 1)[1] for line in targets] == ["yes |"] * 4 + ["no |"] * 2
    assert "+300 [+300, +300]" in targets[0] and "+200 [+200, +200]" in targets[1]
    # compute: runs per arm, their median and total wall time (seeds 0-2: 15, 16, 17 s)
    compute = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in sections["compute"].splitlines()[2:-2]}
    assert compute["`literal`"][1:] == ["1", "6", "16.0 s", "96 s |"]
    assert compute["`dqn`"][1:3] == ["1", str(3 * 9)]  # hidden 2, 4, 5, 6, 8, 10, 12, 15, 20
    # data without the ablation's variants: a clear error, not a page without a grid
    with pytest.raises(ValueError, match="no run of the ablation's BDQN variants"):
        page_sections(_data({})[lambda frame: frame["arm"].isin(["dqn", "dqn_gs2"])])
