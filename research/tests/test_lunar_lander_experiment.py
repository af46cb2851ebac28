"""
``python -m research lunar-lander-search`` (docs/beyond_the_thesis.md): the smoke profile's runs, final evaluations,
member contributions and report; the full profile's protocol and configurations.
"""

import json

import numpy as np
import pandas as pd
import pytest

from sb3_bdqn.envs import LUNAR_LANDER_EVAL_ID, LUNAR_LANDER_ID
from research import RunSpec, resolve_hyperparams
from research.harness.execution import load_final_evaluations, load_model
from research.studies.lunar_lander_search import (
    CHOSEN,
    CONFIGS,
    GOAL_N_ENVS,
    HELD_OUT,
    HELD_OUT_SEEDS,
    LUNAR_LANDER_SEARCH,
    REPORTED,
    RUN_FILES,
    SEARCH_SEED,
    config_spec,
    part_of,
    summarize,
    summary_table,
)
from research.harness.cli import main as research_main
from research.harness.registry import EXPERIMENTS, publish, run_experiment

pytest.importorskip("Box2D")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("lunar")
    summary = run_experiment("lunar-lander-search", profile="smoke", jobs=1, out=out, progress=False)
    return out, summary, pd.read_csv(out / "lunar-lander-search" / "results.csv")


def _spec(variant: str, seed: int) -> RunSpec:
    return next(spec for spec in LUNAR_LANDER_SEARCH.specs("smoke") if (spec.variant, spec.seed) == (variant, seed))


def test_smoke_runs(smoke):
    out, summary, rows = smoke
    settings = LUNAR_LANDER_SEARCH.settings("smoke")
    specs = LUNAR_LANDER_SEARCH.specs("smoke")
    assert summary["n_runs"] == len(specs) == rows["run_id"].nunique() == 1 + 1 + 2 * settings["seeds"] + 1
    for spec in specs:
        run = rows[rows["run_id"] == spec.run_id].sort_values("steps")
        # an evaluation every eval_every environment steps, up to the run's steps
        assert run["steps"].tolist() == list(range(settings["eval_every"], spec.max_steps + 1, settings["eval_every"]))
        with np.load(out / "runs" / f"{spec.run_id}.evaluations.npz") as log:
            assert log["ep_lengths"].shape == (len(run), 5) and (log["ep_lengths"] <= 50).all()  # the smoke's episodes
    # the residual schedule's configuration: C = 1000, so merges at 1000 and 2000; evaluated before the merge
    search = rows[rows["variant"] == "bdqn_c1000_geo"].sort_values("steps")
    assert search["n_members"].tolist() == [0, 0, 1, 1, 1] and set(search["seed"]) == {SEARCH_SEED}
    model = load_model(out, _spec("bdqn_c1000_geo", SEARCH_SEED))
    assert model.n_members == 2 and model.num_timesteps == 2000
    # a longer final evaluation extends the shorter one (the same environments, more episodes each)
    final = load_final_evaluations(out, _spec("dqn_g4", 1))
    assert sorted(final) == [2, 4] and final[4]["returns"].shape == (4,) and (final[4]["lengths"] <= 50).all()
    assert np.isin(final[2]["returns"], final[4]["returns"]).all()


def test_smoke_report(smoke):
    out, summary, rows = smoke
    directory = out / "lunar-lander-search"
    text = (directory / "summary.md").read_text()
    # one table per part: the search seed's runs never averaged with the reporting seeds'
    search = text.split("## Search seed (100)")[1].split("## Reporting seeds")[0]
    assert "| bdqn_c1000_geo | 100 | 2000 |" in search
    reporting = text.split("## Reporting seeds")[1].split("## Held-out seeds")[0]
    assert "| bdqn_c2500_g16 | 0 1 | 800 |" in reporting and "| dqn_g4 | 0 1 | 800 |" in reporting
    # the thesis run's evaluations with the training landings so far
    assert "| 400 |" in text.split("## thesis_bdqn, seed 0: evaluations")[1]
    held_out = text.split("## Held-out seeds")[1].split("## thesis_bdqn")[0]
    assert "| bdqn_c2500_g16 | 5 | 800 |" in held_out
    table = pd.read_csv(directory / "summary.csv")
    assert set(table["part"]) == {"thesis", "search", "reporting", "held-out"}
    dqn = table.set_index("config").loc["dqn_g4"]
    last = rows[(rows["variant"] == "dqn_g4") & (rows["steps"] == 800)]["score"]
    assert dqn["final_mean"] == pytest.approx(last.mean()) and dqn["final_min"] == pytest.approx(last.min())
    means = [load_final_evaluations(out, _spec("dqn_g4", seed))[2]["returns"].mean() for seed in (0, 1)]
    assert dqn["final20_mean"] == pytest.approx(np.mean(means)) and dqn["final20_min"] == pytest.approx(min(means))
    assert summary["headline"]["search"][0]["config"] == "bdqn_c1000_geo"
    # each member's contribution on the heuristic controller's landings: 2 members, then the residual
    contributions = pd.read_csv(directory / "contributions" / f"{_spec('bdqn_c1000_geo', SEARCH_SEED).run_id}.csv")
    assert contributions[contributions["kind"] == "member"]["member"].tolist() == [1, 2, 3]
    profile = contributions[contributions["kind"] == "profile"]
    assert set(profile["member"]) == {1, 2, 3} and (profile["return_to_go"] > 0).all()
    # no contributions for the reporting seeds
    assert len(list((directory / "contributions").iterdir())) == 2
    # the per-run data: a row per run and evaluation, a row per run, final evaluation and episode
    data = pd.read_csv(directory / "data.csv")
    assert len(data) == len(rows) and data.groupby(["part", "arm", "seed"]).ngroups == summary["n_runs"]
    assert list(data.columns[:4]) == ["part", "arm", "seed", "steps"]
    final = pd.read_csv(directory / "final.csv")
    assert final.groupby(["arm", "seed", "episodes"]).size().to_dict()[("dqn_g4", 1, 4)] == 4
    assert set(final["episodes"]) == {2, 4}
    expected = {
        "beyond_thesis_failure.png",
        "beyond_lunar_search.png",
        "beyond_lunar_lander.png",
        "beyond_lunar_lander_held_out.png",
        "beyond_contributions_thesis_bdqn_s0.png",
        "beyond_contributions_bdqn_c1000_geo_s100.png",
    }
    assert set(summary["figures"]) == expected
    for figure in expected:
        assert (directory / figure).read_bytes().startswith(PNG_MAGIC)


def test_each_runs_own_files(smoke):
    out, summary, rows = smoke
    own = out / "lunar-lander-search" / RUN_FILES
    # one evaluations file and one file per final evaluation (2 and 4 episodes in the smoke profile) for every run
    assert len(list(own.glob("*.csv"))) == summary["n_runs"] == len(list(own.glob("*-final.json")))
    run = pd.read_csv(own / "dqn_g4-s1.csv")
    expected = rows[(rows["variant"] == "dqn_g4") & (rows["seed"] == 1)].sort_values("steps")
    assert run["score"].tolist() == pytest.approx(expected["score"].tolist()) and set(run["config"]) == {"dqn_g4"}
    evaluations = load_final_evaluations(out, _spec("dqn_g4", 1))
    for name, n in (("dqn_g4-s1-final.json", 2), ("dqn_g4-s1-final4.json", 4)):
        final = json.loads((own / name).read_text())
        assert final["returns"] == pytest.approx(evaluations[n]["returns"].tolist())
        assert final["mean"] == pytest.approx(evaluations[n]["returns"].mean()) and len(final["lengths"]) == n


def test_a_subset_publishes_its_runs_files_only(smoke, tmp_path, capsys, smoke_publishes):
    out, _, _ = smoke
    written = publish("lunar-lander-search", out / "lunar-lander-search", tmp_path, subset=True)
    assert written and {path.parent for path in written} == {tmp_path / "data" / "lunar_lander_search"}
    assert not (tmp_path / "images").exists() and not (tmp_path / "data" / "lunar-lander-search.csv").exists()
    # a thesis figure's data file and figures are of all its runs: a subset of them is not published
    with pytest.raises(ValueError, match="a subset of its runs"):
        publish("per", out / "per", tmp_path, subset=True)
    with smoke_publishes(), pytest.raises(SystemExit):
        research_main(["per", "--profile", "smoke", "--only", "batch=8", "--publish", str(tmp_path)])
    assert "publishes the data file and figures of all its runs, not of a subset" in capsys.readouterr().err


def test_smoke_rerun_reads_back(smoke):
    out, summary, _ = smoke
    stamps = {path: path.stat().st_mtime_ns for path in (out / "runs").glob("*.csv")}
    cached = {path: path.stat().st_mtime_ns for path in (out / "lunar-lander-search" / "contributions").iterdir()}
    table = pd.read_csv(out / "lunar-lander-search" / "summary.csv")
    again = run_experiment("lunar-lander-search", profile="smoke", jobs=1, out=out, progress=False)
    assert again["n_runs"] == summary["n_runs"]
    pd.testing.assert_frame_equal(pd.read_csv(out / "lunar-lander-search" / "summary.csv"), table)
    assert {path: path.stat().st_mtime_ns for path in stamps} == stamps
    assert {path: path.stat().st_mtime_ns for path in cached} == cached


def test_full_profile_is_the_published_protocol():
    assert EXPERIMENTS["lunar-lander-search"] is LUNAR_LANDER_SEARCH
    settings = LUNAR_LANDER_SEARCH.settings("full")
    specs = LUNAR_LANDER_SEARCH.specs("full")
    # the thesis' failure, 6 runs of the first search, 8 of the second on seed 100, 4 configurations on seeds 0-4,
    # the chosen BDQN and both DQNs on the held-out seeds 5-9
    assert len({spec.run_id for spec in specs}) == 1 + 6 + 8 + 4 * 5 + 3 * 5
    parts = [part_of(spec, settings) for spec in specs]
    assert parts.count("thesis") == 1 and parts.count("first search") == 6 and parts.count("search") == 8
    assert {(s.variant, s.seed) for s, part in zip(specs, parts, strict=True) if part == "reporting"} == {
        (config, seed) for config in REPORTED for seed in range(5)
    }
    assert {(s.variant, s.seed) for s, part in zip(specs, parts, strict=True) if part == "held-out"} == {
        (config, seed) for config in HELD_OUT for seed in HELD_OUT_SEEDS
    }
    # the chosen BDQN was chosen on the search seed and the reporting seeds; the held-out seeds chose nothing
    assert set(CHOSEN.seeds) == {SEARCH_SEED, 0, 1, 2, 3, 4} and not set(CHOSEN.seeds) & set(HELD_OUT_SEEDS)
    held_out_specs = [s for s, part in zip(specs, parts, strict=True) if part == "held-out"]
    assert CHOSEN.held_out(held_out_specs) and not CHOSEN.held_out(specs)
    for spec in specs:
        assert spec.eval_every == 10_000 and spec.n_eval_episodes == 5 and spec.eval_seed_offset == 10_000
        assert spec.final_eval_episodes == (20, 100) and spec.final_eval_seed_offset == 20_000 and spec.save_model
        assert spec.hidden is None and spec.overrides == CONFIGS[spec.variant][2] and not spec.env_kwargs
        if spec.variant == "thesis_bdqn":
            assert spec.env_id == LUNAR_LANDER_ID and spec.eval_env_id == LUNAR_LANDER_EVAL_ID
            assert spec.max_steps == 150_000 and not spec.eval_env_kwargs and spec.seed == 0
        else:
            assert spec.env_id == "LunarLander-v3" and spec.eval_env_id is None
            assert spec.max_steps == 500_000 and spec.eval_env_kwargs == dict(max_episode_steps=500)
    # fewer reporting seeds; the search seed stays the search's even among them
    fewer = LUNAR_LANDER_SEARCH.specs("full", seeds=3)
    assert {s.seed for s in fewer if part_of(s, settings) == "reporting"} == {0, 1, 2}
    many = config_spec("bdqn_c2500_g16", SEARCH_SEED, 500_000, settings)
    assert part_of(many, settings) == "search"
    with pytest.raises(ValueError, match="multiples of the first"):
        config_spec("dqn_g4", 0, 500_000, {**settings, "final_eval_episodes": (20, 30)})


def test_reported_configurations():
    # what docs/beyond_the_thesis.md reports on seeds 0-4: 4 environments stepped together, 5e5 steps, BDQN with
    # 16 gradient steps per 4 environment steps and C = 2500, DQN with RL Zoo's 4 and 250, the other values shared
    assert REPORTED == ("bdqn_c2500_g16", "bdqn_c2500_g8", "dqn_g4", "dqn_g16")
    assert HELD_OUT == ("bdqn_c2500_g16", "dqn_g4", "dqn_g16")
    settings = LUNAR_LANDER_SEARCH.settings("full")
    spec = config_spec(REPORTED[0], 0, 500_000, settings)
    assert spec.n_envs == GOAL_N_ENVS == 4 and spec.max_steps == 500_000
    assert config_spec("thesis_bdqn", 0, 150_000, settings).n_envs is None  # the thesis block's one environment
    bdqn = resolve_hyperparams(spec)[1]
    dqn = resolve_hyperparams(config_spec("dqn_g4", 0, 500_000, settings))[1]
    assert (bdqn["gradient_steps"], bdqn["target_update_interval"]) == (16, 2500)
    assert (dqn["gradient_steps"], dqn["target_update_interval"]) == (4, 250)
    # the compute-matched DQN: the chosen BDQN's 16 gradient steps per 4 environment steps, DQN's other values
    matched = resolve_hyperparams(config_spec("dqn_g16", 0, 500_000, settings))[1]
    assert {**matched, "gradient_steps": 4} == dqn and matched["gradient_steps"] == bdqn["gradient_steps"] == 16
    shared = ("learning_rate", "batch_size", "buffer_size", "learning_starts", "gamma", "train_freq")
    shared += ("exploration_schedule_type", "exploration_fraction", "exploration_final_eps")
    assert {key: bdqn[key] for key in shared} == {key: dqn[key] for key in shared}
    assert bdqn["learning_starts"] == 1000 and bdqn["train_freq"] == 1 and dqn["policy_kwargs"] == dict(net_arch=[256])
    # BDQN's arms take the LunarLander-v3 block's LayerNorm (since 2026-12-24; the published runs were made without)
    assert bdqn["policy_kwargs"] == dict(net_arch=[256], layer_norm=True)


def test_summary_table_of_evaluations():
    runs = pd.DataFrame(
        [
            dict(config=config, seed=seed, steps=steps, score=score + seed + steps / 1000, n_members=3, wall_time_s=2.0)
            for config, score in (("bdqn_c2500_g16", 100.0), ("dqn_g4", 150.0))
            for seed in (0, 1)
            for steps in (10_000, 20_000)
        ]
    )
    finals = {
        (config, seed): {20: 10.0 * seed, 100: 20.0 * seed} for config in ("bdqn_c2500_g16", "dqn_g4") for seed in (0, 1)
    }
    summary = summarize(runs, finals, final_window=2)
    bdqn = summary.set_index("config").loc["bdqn_c2500_g16"]
    assert bdqn["seeds"] == "0 1" and bdqn["steps"] == 20_000
    assert bdqn["final_mean"] == pytest.approx(120.5) and bdqn["late_mean"] == pytest.approx(115.5)
    assert bdqn["curve_peak"] == pytest.approx(120.5) and bdqn["curve_peak_steps"] == 20_000
    assert bdqn["final20_mean"] == 5.0 and bdqn["final20_min"] == 0.0 and bdqn["final_long_mean"] == 10.0
    lines = summary_table(summary)
    assert "final model, 100 episodes" in lines[0] and lines[2].startswith("| bdqn_c2500_g16 | 0 1 | 20000 | 120 [120, 121] |")
