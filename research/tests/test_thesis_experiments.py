"""``python -m research``: the smoke profile of every thesis experiment, resumption, the Ray backend, the CLI."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from research.harness.cli import main as research_main
from research import RunSpec, bootstrap_ci, bootstrap_difference_ci, load_values, value_grid_states
from research.harness.data import read_data
from research.harness.runner import ROW_COLUMNS, Context
from research.harness.registry import EXPERIMENTS, run_experiment
from research.studies.thesis import TIMING_VARIANTS, VALUE_GRID, plot_panels

#: The arms of the BDQN-against-DQN figures on the Pendulum (the BDQN block takes 2 gradient steps, DQN's 1)
PENDULUM_ARMS = {"bdqn_alg2", "bdqn", "dqn_gs2", "dqn"}

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def smoke_root(tmp_path_factory):
    """One output directory for all smoke experiments (runs shared between experiments run once)."""
    return tmp_path_factory.mktemp("thesis-smoke")


def run_smoke(name, root):
    summary = run_experiment(name, profile="smoke", jobs=1, out=root, progress=False)
    directory = root / name
    rows = pd.read_csv(directory / "results.csv")
    return summary, rows, directory


def check_common(name, summary, rows, directory):
    experiment = EXPERIMENTS[name]
    specs = experiment.specs("smoke")
    assert tuple(rows.columns) == ROW_COLUMNS
    assert set(rows["run_id"]) == {spec.run_id for spec in specs}
    assert summary["n_runs"] == len({spec.run_id for spec in specs}) == rows["run_id"].nunique()
    assert summary["profile"] == "smoke" and summary["figure"] == experiment.figure
    assert summary["figures"], "no figure written"
    for figure in summary["figures"]:
        data = (directory / figure).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000
    assert (directory / "summary.csv").exists()
    stored = json.loads((directory / "summary.json").read_text())
    assert stored["n_runs"] == summary["n_runs"] and stored["compute_time_s"] > 0
    # every run's settings: the Zoo block with the experiment's overrides
    for spec in specs:
        meta = json.loads((directory.parent / "runs" / f"{spec.run_id}.json").read_text())
        assert meta["hyperparams_source"] in ("bdqn.yml", "dqn_baseline.yml")
        assert meta["spec"] == spec.identity()
    # the per-run data file: the experiment's columns after the arm, one row per row of the runner
    data = read_data(directory / "data.csv")
    assert tuple(data.columns) == ("arm", *experiment.data_columns)
    assert len(data) == len(rows) and sorted(data["arm"].unique()) == sorted(rows["variant"].unique())
    assert sorted(data["seed"].unique()) == sorted({spec.seed for spec in specs}) == stored["reporting_seeds"]


def test_model_complexity(smoke_root):
    summary, rows, directory = run_smoke("model-complexity", smoke_root)
    check_common("model-complexity", summary, rows, directory)
    settings = EXPERIMENTS["model-complexity"].settings("smoke")
    # one row per run and iteration, C steps apart; four arms on the held-out seeds 10, 11
    assert len(rows) == 4 * len(settings["hidden"]) * settings["seeds"] * settings["iterations"]
    assert set(rows["variant"]) == PENDULUM_ARMS and set(rows["hidden"]) == set(settings["hidden"])
    assert sorted(rows["seed"].unique()) == [10, 11] and summary["held_out"]
    assert (rows["steps"] == rows["iteration"] * settings["C"]).all()
    assert rows.groupby("variant")["gradient_steps"].unique().map(list).to_dict() == {
        "bdqn_alg2": [1],
        "bdqn": [2],
        "dqn_gs2": [2],
        "dqn": [1],
    }
    # the differences over the thesis' window are BDQN - DQN of the per-run window means, for each comparison
    window = rows[rows["iteration"].between(*settings["window_iterations"])]
    means = window.groupby(["variant", "run_id"])["score"].mean()
    differences = {(d["bdqn_arm"], d["dqn_arm"]): d for d in summary["headline"]["thesis_window"]}
    assert set(differences) == {("bdqn_alg2", "dqn"), ("bdqn", "dqn_gs2"), ("bdqn", "dqn")}
    for (bdqn, dqn), difference in differences.items():
        assert difference["difference"] == pytest.approx(means[bdqn].mean() - means[dqn].mean())
        low, high = difference["difference_ci95"]
        assert low <= difference["difference"] <= high
    # the peak of each heat-map is the highest mean over seeds; one heat-map figure per compute-matched comparison
    cell_means = rows.groupby(["variant", "hidden", "iteration"])["score"].mean()
    assert summary["headline"]["peaks"]["bdqn"]["score"] == pytest.approx(cell_means["bdqn"].max())
    assert set(summary["headline"]["heatmaps"]) == {"bdqn_alg2-dqn", "bdqn-dqn_gs2"}
    assert {"results_model_complexity_bdqn_alg2_dqn.png", "results_model_complexity_bdqn_dqn_gs2.png"} <= set(
        summary["figures"]
    )
    table = pd.read_csv(directory / "summary.csv")
    assert set(table.columns) >= {"variant", "hidden", "n", "final_mean", "final_low", "final_high"}
    assert (table["n"] == settings["seeds"]).all()


def test_update_rate(smoke_root):
    summary, rows, directory = run_smoke("update-rate", smoke_root)
    check_common("update-rate", summary, rows, directory)
    settings = EXPERIMENTS["update-rate"].settings("smoke")
    assert set(rows["C"]) == set(settings["C"])
    assert set(summary["headline"]["peaks"]["bdqn"]) == {"score", "C", "iteration"}
    assert set(rows["variant"]) == PENDULUM_ARMS
    table = pd.read_csv(directory / "summary.csv")  # Fig. 4.5: final score vs hidden per C
    assert set(table["panel"]) == {f"C = {C}" for C in settings["C"]}


def test_sparse_rewards(smoke_root):
    summary, rows, directory = run_smoke("sparse-rewards", smoke_root)
    check_common("sparse-rewards", summary, rows, directory)
    settings = EXPERIMENTS["sparse-rewards"].settings("smoke")
    limit = settings["env_kwargs"]["max_episode_steps"]
    for _, run in rows.groupby("run_id"):
        # one row per finished training episode, no evaluation (thesis: no evaluation policy)
        assert run["episode"].tolist() == list(range(1, settings["episodes"] + 1))
        assert (run["episode_length"] <= limit).all()
        assert run["steps"].tolist() == run["episode_length"].cumsum().astype(int).tolist()
        assert (run["episode_return"] == -run["episode_length"]).all()  # -1 per step until the goal
        assert run["score"].isna().all()
    # Mountain Car's blocks take one gradient step each: DQN at BDQN's steps is DQN as the thesis ran it
    assert set(rows["variant"]) == {"bdqn_alg2", "bdqn", "dqn"} and (rows["gradient_steps"] == 1).all()
    data = read_data(directory / "data.csv")
    assert data.groupby(["arm", "hidden", "C", "seed"]).size().eq(settings["episodes"]).all()


def test_lunar_lander(smoke_root):
    summary, rows, directory = run_smoke("lunar-lander", smoke_root)
    check_common("lunar-lander", summary, rows, directory)
    settings = EXPERIMENTS["lunar-lander"].settings("smoke")
    for _, run in rows.groupby("run_id"):
        assert run["episode"].tolist() == list(range(1, settings["episodes"] + 1))
        assert run["score"].notna().all()  # greedy evaluation after every episode
        assert (run["episode_length"] <= settings["env_kwargs"]["max_episode_steps"]).all()
    assert {item["variant"] for item in summary["headline"]["last_moving_average"]} == {"bdqn_alg2", "bdqn", "dqn"}


@pytest.mark.parametrize("name", [name for name, experiment in EXPERIMENTS.items() if experiment.in_parts])
def test_in_parts_reports_need_only_the_data_columns(smoke_root, tmp_path, name):
    """What lands in parts is reported from its data file's columns alone: the rows its parts give back."""
    run_smoke(name, smoke_root)
    experiment = EXPERIMENTS[name]
    rows = pd.read_csv(smoke_root / name / "results.csv")
    kept = {"run_id", "algo", "variant", "env_id", *experiment.data_columns}
    reduced = rows.assign(**{column: np.nan for column in rows.columns if column not in kept})
    settings = experiment.settings("smoke")
    specs = experiment.specs("smoke")
    tables = []
    for label, table in (("all", rows), ("reduced", reduced)):
        (tmp_path / label).mkdir()
        tables.append(experiment.report(table, Context(out=tmp_path / label, profile="smoke", specs=specs, settings=settings)))
    pd.testing.assert_frame_equal(tables[0][0], tables[1][0])
    assert json.dumps(tables[0][1], default=str) == json.dumps(tables[1][1], default=str)


def test_double_then_value_function_share_runs(tmp_path):
    smoke_root = tmp_path
    summary, rows, directory = run_smoke("double", smoke_root)
    check_common("double", summary, rows, directory)
    double_ids = set(rows["run_id"])
    assert set(rows["variant"]) == {"BDQN", "Double BDQN"}
    for spec in EXPERIMENTS["double"].specs("smoke"):
        assert spec.overrides.get("double_q", False) == (spec.variant == "Double BDQN")
    runs_dir = smoke_root / "runs"
    stamps = {path.name: path.stat().st_mtime_ns for path in runs_dir.glob("*.csv")}

    summary, rows, directory = run_smoke("value-function", smoke_root)
    check_common("value-function", summary, rows, directory)
    shared = set(rows["run_id"]) & double_ids
    assert shared and set(rows[rows["run_id"].isin(shared)]["variant"]) == {"BDQN", "Double BDQN"}
    # the shared runs were read, not rerun; only DQN's ran
    for run_id in shared:
        assert (runs_dir / f"{run_id}.csv").stat().st_mtime_ns == stamps[f"{run_id}.csv"]
    assert {name for name in (path.name for path in runs_dir.glob("*.csv")) if name not in stamps} == {
        f"{run_id}.csv" for run_id in set(rows[rows["variant"] == "DQN"]["run_id"])
    }
    # the value grids: one per iteration, q_max / q_min are their extremes
    spec = EXPERIMENTS["value-function"].specs("smoke")[0]
    values = load_values(smoke_root, spec)
    run = rows[rows["run_id"] == spec.run_id].sort_values("iteration")
    assert values.shape == (len(run), VALUE_GRID, VALUE_GRID)
    np.testing.assert_allclose(values.reshape(len(run), -1).max(axis=1), run["q_max"], rtol=1e-5)
    np.testing.assert_allclose(values.reshape(len(run), -1).min(axis=1), run["q_min"], rtol=1e-5)
    table = pd.read_csv(directory / "summary.csv")
    assert set(table["variant"]) == {"DQN", "BDQN", "Double BDQN"}
    assert table["share_of_runs_with_positive_values"].between(0, 1).all()


def test_per(smoke_root):
    summary, rows, directory = run_smoke("per", smoke_root)
    check_common("per", summary, rows, directory)
    for spec in EXPERIMENTS["per"].specs("smoke"):
        meta = json.loads((smoke_root / "runs" / f"{spec.run_id}.json").read_text())
        assert ("PrioritizedReplayBuffer" in meta["constructor_kwargs"].get("replay_buffer_class", "")) == (
            spec.variant == "prioritized"
        )
        assert spec.overrides["learning_starts"] == spec.overrides["batch_size"]
    differences = summary["headline"]["late_mean_difference"]
    settings = EXPERIMENTS["per"].settings("smoke")
    assert len(differences) == len(settings["batch"]) * len(settings["C"])


def test_timing(smoke_root):
    summary, rows, directory = run_smoke("timing", smoke_root)
    check_common("timing", summary, rows, directory)
    assert set(rows["variant"]) == set(TIMING_VARIANTS)
    assert rows["score"].isna().all()  # no evaluation during training (thesis section 4.2.8)
    assert (rows["iteration_time_s"] > 0).all() and (rows["gradient_steps"] == 1).all()
    for _, run in rows.groupby("run_id"):
        assert run["iteration_time_s"].sum() == pytest.approx(run["train_time_s"].iloc[-1])
    table = pd.read_csv(directory / "summary.csv")
    assert set(table["point"]) == {"iteration 2", "iteration 3", "total"}


def test_resumption_reruns_only_missing_runs(tmp_path):
    run_experiment("model-complexity", profile="smoke", seeds=1, jobs=1, out=tmp_path, progress=False)
    csvs = sorted((tmp_path / "runs").glob("*.csv"))
    stamps = {path: path.stat().st_mtime_ns for path in csvs}
    removed = csvs[0]
    removed.unlink()
    summary = run_experiment("model-complexity", profile="smoke", seeds=1, jobs=1, out=tmp_path, progress=False)
    assert removed.exists() and summary["n_runs"] == len(csvs)
    assert {path: path.stat().st_mtime_ns for path in csvs if path != removed} == {
        path: stamp for path, stamp in stamps.items() if path != removed
    }


def test_ray_backend_matches_local(tmp_path):
    ray = pytest.importorskip("ray")
    local = run_experiment("timing", profile="smoke", jobs=1, out=tmp_path / "local", progress=False)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_experiment("timing", profile="smoke", out=tmp_path / "ray", backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert remote["n_runs"] == local["n_runs"]
    local_rows = pd.read_csv(tmp_path / "local" / "timing" / "results.csv")
    ray_rows = pd.read_csv(tmp_path / "ray" / "timing" / "results.csv")
    key = ["run_id", "iteration"]
    local_rows, ray_rows = local_rows.sort_values(key, ignore_index=True), ray_rows.sort_values(key, ignore_index=True)
    # the same runs: same ids, same training (steps, members, exploration); only the times differ
    for column in ("run_id", "iteration", "steps", "n_members", "exploration_rate", "variant"):
        pd.testing.assert_series_equal(local_rows[column], ray_rows[column])
    for meta in (tmp_path / "ray" / "runs").glob("*.json"):
        assert json.loads(meta.read_text())["total_wall_time_s"] > 0


def test_bootstrap_known_cases():
    # [0, 1]: resampled means are 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4: the 95% percentile interval is [0, 1]
    assert bootstrap_ci([0.0, 1.0]) == (0.5, 0.0, 1.0)
    assert bootstrap_difference_ci([0.0, 1.0], [2.0, 2.0]) == (-1.5, -2.0, -1.0)
    rng = np.random.default_rng(1)
    a, b = rng.normal(3.0, 1.0, size=300), rng.normal(1.0, 2.0, size=200)
    difference, low, high = bootstrap_difference_ci(a, b)
    assert difference == pytest.approx(a.mean() - b.mean())
    # the difference of independent means: sd = sqrt(var_a / n_a + var_b / n_b)
    sd = math.sqrt(a.var() / a.size + b.var() / b.size)
    assert high - low == pytest.approx(2 * 1.96 * sd, rel=0.1)
    assert low < 2.0 < high


def test_plot_panels_marks_a_panel_without_runs(tmp_path, recwarn):
    rows = pd.DataFrame(dict(variant="bdqn", seed=[0, 0, 1, 1], hidden=10, iteration=[1, 2, 1, 2], score=[1.0, 2.0, 3.0, 4.0]))
    panels = [("10 hidden", {"hidden": 10}), ("20 hidden", {"hidden": 20})]
    table = plot_panels(rows, tmp_path / "panels.png", panels, "iteration", "score", ["bdqn"], "iteration", "score")
    assert (tmp_path / "panels.png").read_bytes()[:8] == PNG_MAGIC
    # one curve, the mean over the two seeds, in the panel that has runs; the other says it has none, without a warning
    assert table["panel"].unique().tolist() == ["10 hidden"]
    assert table["score_mean"].tolist() == [2.0, 3.0]
    assert not [warning for warning in recwarn if "legend" in str(warning.message)]


def test_value_grid_states():
    theta, velocity, observations = value_grid_states(5)
    assert theta[0] == pytest.approx(-math.pi) and theta[-1] == pytest.approx(math.pi)
    assert velocity.tolist() == [-8.0, -4.0, 0.0, 4.0, 8.0]
    # row i * size + j: velocity i, angle j; observation (cos, sin, velocity)
    np.testing.assert_allclose(observations[1 * 5 + 2], [1.0, 0.0, -4.0], atol=1e-6)
    with pytest.raises(ValueError, match="value_grid"):
        RunSpec("bdqn", env_id="sb3_bdqn/MountainCarThesis-v0", value_grid=5)


def test_run_ids_of_earlier_specs_unchanged():
    tiny = dict(target_update_interval=50, learning_starts=32, batch_size=32)
    spec = RunSpec("bdqn", seed=0, hidden=4, overrides=tiny, n_iterations=2)
    # the id this spec had before RunSpec got n_episodes, env_kwargs, eval_env_id and value_grid
    assert spec.run_id == "bdqn-h4-s0-b7f2e0fee1"
    assert RunSpec("bdqn", seed=0, hidden=4, overrides=tiny, n_iterations=2, value_grid=5).run_id != spec.run_id
    with pytest.raises(ValueError, match="max_steps"):
        RunSpec("bdqn", max_steps=100)


def test_run_ids_of_the_earlier_figures_unchanged():
    # the project's BDQN and the thesis' DQN arms are the runs of the earlier two-arm figures: on the seeds those ran
    # on (--first-seed 0) their ids are the same, so a rerun into their folder reuses them
    ids = {
        name: {(s.variant, s.hidden, s.seed, s.overrides.get("target_update_interval")): s.run_id for s in specs}
        for name, specs in ((name, EXPERIMENTS[name].specs("full", first_seed=0)) for name in EXPERIMENTS)
        if name in ("model-complexity", "update-rate", "sparse-rewards", "lunar-lander", "double", "timing")
    }
    assert ids["model-complexity"]["bdqn", 2, 0, 200] == "bdqn-h2-s0-e962b2ae5a"
    assert ids["model-complexity"]["dqn", 2, 0, 200] == "dqn_baseline-h2-s0-3d83b9c0c9"
    assert ids["update-rate"]["bdqn", 2, 0, 50] == "bdqn-h2-s0-bd3537b811"
    assert ids["sparse-rewards"]["bdqn", 10, 0, 500] == "bdqn-h10-s0-e72b8521b1"
    assert ids["sparse-rewards"]["dqn", 10, 0, 500] == "dqn_baseline-h10-s0-4d0cc95463"
    assert ids["lunar-lander"]["bdqn", 25, 0, None] == "bdqn-h25-s0-8ccaa0b10f"
    assert ids["double"]["BDQN", 10, 0, 200] == "bdqn-h10-s0-cb628c3966"
    assert ids["timing"]["DQN", 200, 0, 1000] == "dqn_baseline-h200-s0-e28c8f2507"
    # model-complexity's BDQN at 10 neurons is double's BDQN at C = 200: one run for both
    assert ids["model-complexity"]["bdqn", 10, 0, 200] == ids["double"]["BDQN", 10, 0, 200]


def test_cli(capsys, tmp_path):
    assert research_main(["--list"]) == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in EXPERIMENTS)
    with pytest.raises(SystemExit):
        research_main(["no-such-figure"])
    out = tmp_path / "cli"
    args = ["value-function", "--profile", "smoke", "--seeds", "1", "--jobs", "1", "--out", str(out)]
    assert research_main([*args, "--no-progress"]) == 0
    assert "value-function: 3 runs" in capsys.readouterr().out
    assert (out / "value-function" / "results_value_function.png").exists()
    # the Pendulum figures report on seeds from 10 on (the defaults were chosen on 0-9); --first-seed moves them
    assert pd.read_csv(out / "value-function" / "results.csv")["seed"].unique().tolist() == [10]
    assert research_main([*args, "--first-seed", "0", "--no-progress"]) == 0
    assert pd.read_csv(out / "value-function" / "results.csv")["seed"].unique().tolist() == [0]
    summary = json.loads((out / "value-function" / "summary.json").read_text())
    assert summary["reporting_seeds"] == [0] and not summary["held_out"]
    assert summary["chosen"][0]["seeds"] == list(range(10)) and not summary["chosen"][0]["held_out"]
    with pytest.raises(SystemExit):
        research_main([*args, "--first-seed", "-1"])


def test_only_selects_a_subset(tmp_path, capsys):
    out = tmp_path / "only"
    args = ["sparse-rewards", "--profile", "smoke", "--jobs", "1", "--out", str(out), "--no-progress"]
    # the two BDQN arms (Algorithm 2 and the project's defaults) at C = 25
    assert research_main([*args, "--only", "C=25", "algo=bdqn"]) == 0
    assert "sparse-rewards: 4 runs" in capsys.readouterr().out
    rows = pd.read_csv(out / "sparse-rewards" / "results.csv")
    assert set(rows["C"]) == {25} and set(rows["algo"]) == {"bdqn"} and rows["seed"].nunique() == 2
    assert set(rows["variant"]) == {"bdqn_alg2", "bdqn"}
    summary = json.loads((out / "sparse-rewards" / "summary.json").read_text())
    assert summary["only"] == {"C": "25", "algo": "bdqn"} and summary["settings"]["C"] == [25]
    # one arm
    assert research_main([*args, "--only", "C=25", "variant=bdqn_alg2"]) == 0
    assert "sparse-rewards: 2 runs" in capsys.readouterr().out
    with pytest.raises(ValueError, match="no run"):
        run_experiment("sparse-rewards", profile="smoke", out=out, only={"hidden": "999"})
    # a subset of update-rate without the heat-maps' size (4 hidden in the smoke profile): Fig. 4.5's panels alone
    summary = run_experiment("update-rate", profile="smoke", jobs=1, out=out, progress=False, only={"C": "25", "hidden": "2"})
    assert summary["n_runs"] == 8 and summary["headline"] == dict(peaks={}, heatmaps={})
    table = pd.read_csv(out / "update-rate" / "summary.csv")
    assert set(table["panel"]) == {"C = 25"} and set(table["hidden"]) == {2} and set(table["variant"]) == PENDULUM_ARMS
    assert not list((out / "update-rate").glob("results_update_rate_heatmaps*.png"))
    with pytest.raises(SystemExit):
        research_main([*args, "--only", "C25"])
