"""The classic-suite benchmark's scripts: a run's record, the tidy data files and the page recomputed from them."""

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from research.harness import classic_members, classic_suite
from research.harness.classic_suite import PREVIOUS
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci
from research.harness.study_file import StudyFileError
from research.report import classic_report, corrective_search
from research.report.pages import BEGIN, END

ROOT = Path(__file__).resolve().parents[2]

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
    # an RL Zoo train run of the arm's settings: its hyperparameter file, RL Zoo's logs and model, and the same final
    # parameters as the model that the block and the seed make without RL Zoo
    import torch as th
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_vec_env

    from sb3_bdqn import BDQN
    from sb3_bdqn.zoo_config import model_kwargs

    algo, block = classic_suite.arm_settings(arm, "CartPole-v1", extra)
    settings = yaml.safe_load((folder / "hyperparams.yml").read_text())["CartPole-v1"]
    assert {key: value for key, value in settings.items() if key != "callback"} == block
    zoo = folder / "logs" / algo / "CartPole-v1_1"
    assert (zoo / "0.monitor.csv").exists() and classic_suite.model_path(folder) == zoo / "CartPole-v1.zip"
    kwargs = model_kwargs(block)
    direct = (DQN if algo == "dqn" else BDQN)(kwargs.pop("policy"), make_vec_env("CartPole-v1", seed=3), seed=3, **kwargs)
    direct.learn(400)
    loaded = type(direct).load(zoo / "CartPole-v1.zip")
    for (name, ours), theirs in zip(direct.policy.state_dict().items(), loaded.policy.state_dict().values(), strict=True):
        assert th.equal(ours, theirs), name


def test_the_record_is_written_once_and_only_for_a_whole_run(tmp_path: Path) -> None:
    from sb3_bdqn import BDQN
    from research.harness.suite_record import SuiteRecord

    protocol = dict(curve_points=2, curve_episodes=1, curve_seed_offset=10, final_episodes=2, final_seed_offset=20)
    record = SuiteRecord(str(tmp_path), "CartPole-v1", 0, 200, **protocol, record=dict(arm="bdqn"), commit="abc")
    model = BDQN("MlpPolicy", "CartPole-v1", learning_starts=50, target_update_interval=50, seed=0)
    model.learn(100, callback=record)  # interrupted at half its steps (as a KeyboardInterrupt leaves it)
    assert not (tmp_path / "run.json").exists()
    model.learn(100, callback=record, reset_num_timesteps=False)
    written = (tmp_path / "run.json").read_text()
    assert json.loads(written)["env_steps"] == 200 and json.loads(written)["commit"] == "abc"
    record.on_training_end()  # RL Zoo calls it once more after learn
    assert (tmp_path / "run.json").read_text() == written


def test_the_thesis_protocol_s_record_is_written_once_and_only_for_a_whole_run(tmp_path: Path) -> None:
    from sb3_bdqn import BDQN
    from research.harness.run_record import RECORD_FILE, RunRecord, read_record

    def record(folder: Path) -> RunRecord:
        return RunRecord(str(folder), interval=50, total_steps=200, eval_env_id="CartPole-v1", eval_seed=0, n_eval_episodes=1)

    model = BDQN("MlpPolicy", "CartPole-v1", learning_starts=50, target_update_interval=50, seed=0)
    model.learn(100, callback=record(tmp_path / "short"))  # stopped at half the run's steps
    assert not (tmp_path / "short" / RECORD_FILE).exists()
    whole = record(tmp_path / "whole")
    model.learn(200, callback=whole)
    written = (tmp_path / "whole" / RECORD_FILE).read_bytes()
    record = read_record(tmp_path / "whole")
    assert len(record["records"]) == 4  # a row per iteration of 50 steps
    assert record["evaluations"]["results"].shape == (4, 1)
    assert record["evaluations"]["timesteps"].tolist() == [50, 100, 150, 200]
    whole.on_training_end()  # RL Zoo calls it once more after learn
    assert (tmp_path / "whole" / RECORD_FILE).read_bytes() == written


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
        f"# head\n\n{BEGIN.format(name='benchmark-status')}\nold\n{END.format(name='benchmark-status')}\n\n"
        f"{BEGIN.format(name='benchmark')}\nold\n{END.format(name='benchmark')}\n\n## Why\n"
    )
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
    # the figures next to the page, as python -m research report draws them
    for image in ("benchmark_curves.png", "benchmark_profile.png"):
        assert (tmp_path / "images" / image).stat().st_size > 10_000
    # without a timing sitting the verdicts give the reporting runs' CPU times, said to be from other sittings
    assert text.count("not timed in the timing sitting: CPU time of learn 1.00x DQN's over the reporting runs") == 4
    assert "Timing sitting" not in text


def test_report_takes_wall_times_from_the_timing_sitting(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    runs, curves = _synthetic_runs(np.random.default_rng(0))
    runs.to_csv(tmp_path / "classic_suite_runs.csv", index=False)
    curves.to_csv(tmp_path / "classic_suite_curves.csv", index=False)
    seed0 = runs[runs.seed == 0]
    # CartPole: BDQN at 1.2x DQN's wall time and the reporting runs' scores; Acrobot: 2x and another BDQN score
    timing = pd.concat(
        [
            seed0[seed0.env_id == "CartPole-v1"].assign(train_wall_s=[10.0, 12.0]),
            seed0[seed0.env_id == "Acrobot-v1"].assign(train_wall_s=[10.0, 20.0], final_mean=[-76.0, -90.0]),
        ]
    )
    timing.to_csv(tmp_path / "classic_suite_timing.csv", index=False)
    table, ratios, previous = classic_report.timing_table(timing, runs)
    assert ratios == {"CartPole-v1": pytest.approx(1.2), "Acrobot-v1": pytest.approx(2.0)} and previous == {}
    bdqn_acrobot = next(line for line in table.splitlines() if line.startswith("| Acrobot-v1 | 1 | 0 | bdqn |"))
    reported = runs[(runs.arm == "bdqn") & (runs.env_id == "Acrobot-v1") & (runs.seed == 0)].final_mean.iloc[0]
    assert bdqn_acrobot.split("|")[8:11] == [" -90.0 ", f" {reported:.1f} ", " 2.00x "]
    page = tmp_path / "benchmark.md"
    page.write_text(
        "".join(f"{BEGIN.format(name=name)}\n{END.format(name=name)}\n" for name in ("benchmark-status", "benchmark"))
    )
    classic_report.main(["--data", str(tmp_path), "--page", str(page)])
    text = page.read_text()
    assert "wall time of learn 1.20x DQN's in the timing sitting" in text and "within the allowance of 1.5x" in text
    assert "wall time of learn 2.00x DQN's in the timing sitting" in text and "over the allowance of 1.5x" in text
    # MountainCar-v0 and LunarLander-v3: the CPU time of the reporting runs (9 s each)
    assert text.count("not timed in the timing sitting: CPU time of learn 1.00x DQN's over the reporting runs") == 2
    # a block changed since the timing sitting: its timing run is the block before's, shown and said as such
    changed = timing.assign(arm=np.where((timing.env_id == "CartPole-v1") & (timing.arm == "bdqn"), PREVIOUS, timing.arm))
    table, ratios, previous = classic_report.timing_table(changed, runs)
    assert ratios == {"Acrobot-v1": pytest.approx(2.0)} and previous == {"CartPole-v1": pytest.approx(1.2)}
    row = next(line for line in table.splitlines() if line.startswith("| CartPole-v1 | 1 | 0 | bdqn_previous |"))
    assert row.endswith("| 1.20x |")
    changed.to_csv(tmp_path / "classic_suite_timing.csv", index=False)
    classic_report.main(["--data", str(tmp_path), "--page", str(page)])
    cartpole = next(line for line in page.read_text().splitlines() if line.startswith("- **CartPole-v1"))
    assert "not timed in the timing sitting" in cartpole
    assert cartpole.endswith("; the block before, in the timing sitting: wall time 1.20x DQN's.")
    # a second sitting of the changed block beside DQN again: its ratio is taken within it, the first one's stays
    second = timing[timing.env_id == "CartPole-v1"].assign(sitting=2, train_wall_s=[20.0, 10.0])
    table, ratios, previous = classic_report.timing_table(pd.concat([changed.assign(sitting=1), second]), runs)
    assert ratios == {"CartPole-v1": pytest.approx(0.5), "Acrobot-v1": pytest.approx(2.0)}
    assert previous == {"CartPole-v1": pytest.approx(1.2)}
    assert next(line for line in table.splitlines() if line.startswith("| CartPole-v1 | 2 | 0 | bdqn |")).endswith("| 0.50x |")
    assert next(line for line in table.splitlines() if line.startswith("| CartPole-v1 | 1 | 0 | dqn |")).endswith("|  |")
    with pytest.raises(ValueError, match="timing sitting 1 has two runs of one arm on CartPole-v1"):
        classic_report.timing_table(pd.concat([changed, second.assign(sitting=1)]), runs)


def test_add_timing_appends_a_sitting_and_keeps_the_ones_before(tmp_path: Path) -> None:
    data, out = tmp_path / "data", tmp_path / "timing"
    data.mkdir()
    before = dict(algo="bdqn", env_id="CartPole-v1", seed=0, final_mean=500.0, train_wall_s=2.0, commit="a", hyperparams="{}")
    pd.DataFrame([dict(before, arm=PREVIOUS), dict(before, arm="dqn", algo="dqn")]).to_csv(
        data / "classic_suite_timing.csv", index=False
    )
    with pytest.raises(SystemExit, match="no run labelled timing/ARM"):
        classic_suite.add_timing(out, data)
    for arm, wall in (("bdqn", 3.0), ("dqn", 4.0)):
        folder = out / "timing" / arm / "CartPole-v1_0"
        folder.mkdir(parents=True)
        record = dict(before, arm=f"timing/{arm}", train_wall_s=wall, commit="b", hyperparams={"gamma": 0.99})
        (folder / "run.json").write_text(json.dumps(record | {"final_returns": [500.0]}))
    assert classic_suite.add_timing(out, data) == 2
    timing = pd.read_csv(data / "classic_suite_timing.csv")
    assert list(zip(timing.sitting, timing.arm, timing.train_wall_s, strict=True)) == [
        (1, PREVIOUS, 2.0), (1, "dqn", 2.0), (2, "bdqn", 3.0), (2, "dqn", 4.0)
    ]  # fmt: skip
    assert json.loads(timing.hyperparams.iloc[2]) == {"gamma": 0.99} and "final_returns" not in timing
    with pytest.raises(SystemExit, match="were added before"):
        classic_suite.main(["add-timing", "--out", str(out), "--data", str(data)])


def test_score_table_intervals_are_the_harness_bootstrap() -> None:
    runs, _ = _synthetic_runs(np.random.default_rng(0))
    table = classic_report.score_table(runs)
    for row in table.itertuples():
        scores = runs[(runs.arm == row.algo) & (runs.env_id == row.env_id)]
        mean, low, high = bootstrap_ci(scores.final_mean.to_numpy())
        assert row.n_seeds == len(scores) and row.mean == pytest.approx(mean)
        assert (row.ci_low, row.ci_high) == (low, high) and low < mean < high


def test_collect_separates_reporting_search_and_timing_runs(tmp_path: Path) -> None:
    out, data = tmp_path / "runs", tmp_path / "data"
    for label, seed in (("dqn", 0), ("bdqn", 0), ("search/bdqn_c250", 100), ("timing/bdqn", 0), ("timing/dqn", 0)):
        folder = out / label / f"CartPole-v1_{seed}"
        folder.mkdir(parents=True)
        record = dict(arm=label, env_id="CartPole-v1", seed=seed, hyperparams={"gamma": 0.99}, final_returns=[1.0])
        record.update(final_lengths=[1], final_mean=1.0, train_wall_s=2.0)
        (folder / "run.json").write_text(json.dumps(record))
        np.savez(folder / "evaluations.npz", timesteps=np.array([10, 20]), results=np.ones((2, 3)))
    classic_suite.collect(out, data)
    frames = {name: pd.read_csv(data / f"classic_suite_{name}.csv") for name in ("runs", "search", "timing", "curves")}
    assert sorted(frames["runs"].arm) == ["bdqn", "dqn"] and frames["search"].arm.tolist() == ["bdqn_c250"]
    assert sorted(frames["timing"].arm) == ["bdqn", "dqn"]
    # the learning curves of the reporting runs only, a row per evaluation point
    assert sorted(frames["curves"].arm) == ["bdqn", "bdqn", "dqn", "dqn"] and set(frames["curves"].timestep) == {10, 20}
    assert "final_returns" not in frames["runs"] and json.loads(frames["runs"].hyperparams[0]) == {"gamma": 0.99}


def test_member_rows_measure_each_member_against_the_residual_it_fits() -> None:
    import torch as th

    from sb3_bdqn import BDQN

    model = BDQN(
        "MlpPolicy",
        "CartPole-v1",
        learning_starts=32,
        train_freq=4,
        target_update_interval=64,
        policy_kwargs=dict(shrinkage=0.5),
        seed=0,
    )
    model.learn(300)
    rows = pd.DataFrame(classic_members.member_rows(model, "CartPole-v1", 0))
    n_members = model.n_members
    assert n_members >= 3 and rows.member.tolist() == list(range(n_members + 2))  # acting Q, members, live residual
    assert (rows.n_members == n_members).all() and rows.n_transitions.iloc[0] >= classic_members.N_EPISODES
    # member 1 is fitted to the reward alone (Q^T_0 = 0): CartPole's reward is 1 on every transition
    assert rows.residual.iloc[1] == pytest.approx(1.0)
    # the acting network's row: |Q(s, a)| and its Bellman error, recomputed here on the same greedy transitions
    data = classic_members.transitions(model, "CartPole-v1", 0)
    with th.no_grad():
        q = model.q_net(model.policy.obs_to_tensor(data["obs"])[0])
        q_next = model.q_net(model.policy.obs_to_tensor(data["next_obs"])[0])
    taken = q.gather(1, th.as_tensor(data["action"]).long()[:, None]).squeeze(1)
    bellman = th.as_tensor(data["reward"]) + model.gamma * (1 - th.as_tensor(data["terminated"])) * q_next.max(1).values
    assert rows.contribution.iloc[0] == pytest.approx(float(taken.abs().mean()), rel=1e-5)
    assert rows.residual.iloc[0] == pytest.approx(float((bellman - taken).abs().mean()), rel=1e-4)
    assert np.isnan(rows.relative_fit_error.iloc[0]) and (rows.relative_fit_error.iloc[1:] >= 0).all()
    # the fit of member 1 is that of the network merged with shrinkage 0.5, i.e. of 2 m_1, to its target 1
    with th.no_grad():
        features = model.q_net.features(model.policy.obs_to_tensor(data["obs"])[0])
        first = model.q_net.target.ensemble.member_outputs(features)[0]
    first_taken = first.gather(1, th.as_tensor(data["action"]).long()[:, None]).squeeze(1)
    assert rows.contribution.iloc[1] == pytest.approx(float(first_taken.abs().mean()), rel=1e-5)
    assert rows.fit_error.iloc[1] == pytest.approx(float((2 * first_taken - 1).abs().mean()), rel=1e-5)


def test_members_table_and_figure(tmp_path: Path) -> None:
    rows = []
    for seed in (0, 1):
        rows.append(dict(arm="dqn", env_id="CartPole-v1", seed=seed, n_members=0, member=0, contribution=9.0, residual=0.5))
        for member in range(21):  # 0: the acting network, 1-20: members (residuals 1 -> 0.05), 21: the live residual
            residual = 1.0 if member == 0 else 1.0 / member
            rows.append(
                dict(arm="bdqn", env_id="CartPole-v1", seed=seed, n_members=20, member=member, contribution=residual,
                     residual=residual, fit_error=0.1 * residual, relative_fit_error=0.1)
            )  # fmt: skip
        rows.append(dict(arm="bdqn", env_id="CartPole-v1", seed=seed, n_members=20, member=21, contribution=9.0, residual=9.0))
    members = pd.DataFrame(rows)
    text = classic_report.members_table(members)
    assert "| CartPole-v1 | dqn | 2 | 0 | 9.00 | 0.500 |  |  |  |" in text
    # first tenth: members 1 and 2 (mean residual 0.75), last tenth: 19 and 20 (the live residual left out)
    last = (1 / 19 + 1 / 20) / 2
    assert f"| CartPole-v1 | bdqn | 2 | 20 | 1.00 | 1.000 | 0.750 / {last:.3f} | 0.750 / {last:.3f} | 0.10 / 0.10 |" in text
    classic_report.plot_members(members, tmp_path / "members.png")
    assert (tmp_path / "members.png").stat().st_size > 10_000


def test_corrective_search_page_recomputes_from_its_data(tmp_path: Path) -> None:
    page = tmp_path / "bdqn.md"
    page.write_text(corrective_search.PAGE.read_text())
    corrective_search.report(corrective_search.DATA, page)
    assert page.read_text() == corrective_search.PAGE.read_text()
    frame = pd.read_csv(corrective_search.DATA)
    search = frame[frame.arm.str.startswith(corrective_search.SEARCH)]
    # every choice was made on the search seeds; the reporting seeds chose nothing
    assert set(search.seed) <= {100, 101, 102}
    assert set(frame.seed) - set(search.seed) <= set(range(10))
    section = corrective_search.table(corrective_search.DATA)
    for (env_id, arm), group in frame.groupby(["env_id", "arm"]):
        if len(group) == len(set(group.seed)) and len(group) >= 3:
            assert f"| {env_id} | `{arm.split('/')[-1]}` |" in section
            assert f"| {group.final_mean.mean():.1f} |" in section
    # the drop-in arms over both seed sets: the ten seeds' means and the paired difference's interval
    pooled = {}
    for arm in ("bdqn_ln_td_cons", "dqn"):
        rows = frame[frame.arm.isin([f"{corrective_search.REPORT[0]}{arm}", f"{corrective_search.HELD_OUT[0]}{arm}"])]
        pooled[arm] = rows.sort_values("seed").final_mean.to_numpy()
        assert sorted(rows.seed) == list(range(10))
    low, high = bootstrap_ci(pooled["dqn"])[1:]
    _, d_low, d_high = bootstrap_difference_ci(pooled["bdqn_ln_td_cons"], pooled["dqn"])
    line = next(line for line in section.splitlines() if line.startswith("**Both seed sets together** (seeds 0-9)"))
    assert f"`dqn` {pooled['dqn'].mean():.1f} [{low:.1f}, {high:.1f}] over 10 seeds" in line
    assert f"difference {pooled['bdqn_ln_td_cons'].mean() - pooled['dqn'].mean():+.1f} [{d_low:+.1f}, {d_high:+.1f}]" in line


def test_a_drop_in_arm_with_n_step_returns_is_compared_with_both_dqn_arms() -> None:
    rows = [
        dict(arm=f"{stage}{arm}", env_id="Acrobot-v1", seed=seed, final_mean=score + seed)
        for stage, arms in (
            (corrective_search.REPORT[0], {"dqn": -200.0, "bdqn_ln": -180.0}),
            (corrective_search.REPORT[1], {"dqn_n3": -120.0, "bdqn_ln_n3": -100.0}),
        )
        for arm, score in arms.items()
        for seed in range(5)
    ]
    runs = corrective_search._seed_set(pd.DataFrame(rows), corrective_search.REPORT)
    assert sorted(runs.arm.unique()) == ["bdqn_ln", "bdqn_ln_n3", "dqn", "dqn_n3"]
    text = corrective_search._verdict(runs)
    ln, ln_n3 = text.split("`bdqn_ln`: ")[1].split(". `bdqn_ln_n3`: ")
    assert (
        "`dqn` -198.0" in ln
        and "`dqn_n3`" not in ln
        and re.search(r"difference \+20.0 \[[+.0-9]+, [+.0-9]+\]: ahead of `dqn`$", ln)
    )
    _, low, high = bootstrap_ci(np.arange(5) - 100.0)
    assert f"-98.0 [{low:.1f}, {high:.1f}] over 5 seeds, the bar of -150 reached" in ln_n3
    assert re.search(r"difference \+100.0 \[[+.0-9]+, [+.0-9]+\]: ahead of `dqn`;", ln_n3)
    assert re.search(r"`dqn_n3` -118.0 \[.*\] over 5 seeds, the bar reached; difference \+20.0 .*: ahead of `dqn_n3`.$", ln_n3)


def test_corrective_search_sorts_every_stage_by_its_arms_and_seeds() -> None:
    from research.report import corrective_search

    stages = yaml.safe_load(corrective_search.STUDY.read_text())["stages"]
    # a stage with an arm that starts from RL Zoo's DQN block is the drop-in check's, in the file's order
    assert corrective_search.SEARCH[:2] == ("screen_dropin/", "screen_dropin_nstep/")
    assert corrective_search.REPORT[:2] == ("report_dropin/", "report_dropin_nstep/")
    assert "screen_block/" in corrective_search.BLOCKS and "screen_block/" not in corrective_search.SEARCH
    # every stage lands in exactly one place of the page: the four derived sets or the chosen blocks' two stages
    placed = [
        *corrective_search.SEARCH,
        *corrective_search.REPORT,
        *corrective_search.HELD_OUT,
        *corrective_search.BLOCKS,
        *corrective_search.BLOCK_CHECKS,
        corrective_search.CHOSEN_REPORT,
        corrective_search.CHOSEN_HELD_OUT,
    ]
    assert sorted(placed) == sorted(f"{name}/" for name in stages)


def test_corrective_search_collects_a_row_per_run(tmp_path: Path) -> None:
    for seed in (100, 101):
        folder = tmp_path / "runs" / "screen" / "bdqn_x" / f"Acrobot-v1_{seed}"
        folder.mkdir(parents=True)
        record = {key: 0 for key in corrective_search.COLUMNS}
        record.update(arm="screen/bdqn_x", algo="bdqn", env_id="Acrobot-v1", seed=seed, final_mean=-100.0 - seed)
        record.update(commit="abc1234", date="2026-12-23", hyperparams={"residual_target": "target_difference"})
        (folder / "run.json").write_text(json.dumps(record))
    corrective_search.collect(tmp_path / "runs", tmp_path / "data.csv")
    frame = pd.read_csv(tmp_path / "data.csv")
    assert list(frame.seed) == [100, 101] and list(frame.final_mean) == [-200.0, -201.0]
    assert json.loads(frame.hyperparams[0]) == {"residual_target": "target_difference"}


def test_corrective_search_collect_keeps_other_rows_and_reads_the_fit(tmp_path: Path) -> None:
    def write(seed: int, score: float, arm: str = "screen_block/bdqn_ln", algo: str = "bdqn") -> None:
        folder = tmp_path / "runs" / arm / f"LunarLander-v3_{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        record = {key: 0 for key in corrective_search.COLUMNS}
        record.update(arm=arm, algo=algo, env_id="LunarLander-v3", seed=seed, final_mean=score)
        fits = [None, [0.5, 2.0], [0.25, 1.5]] if algo == "bdqn" else [None, None, None]  # DQN has no members
        record.update(commit="abc1234", date="2026-12-23", hyperparams={}, curve_fit=fits)
        (folder / "run.json").write_text(json.dumps(record))

    data = tmp_path / "data.csv"
    write(100, 10.0)
    write(101, 20.0)
    corrective_search.collect(tmp_path / "runs", data)
    # a second collection from another folder: the rows of other runs stay, a run of the same key is replaced
    (tmp_path / "runs").rename(tmp_path / "old")
    write(101, 30.0)
    write(102, 40.0)
    write(100, 0.0, arm="screen_block/bdqn")
    write(101, 0.0, arm="screen_block/bdqn")
    write(102, 0.0, arm="screen_block/bdqn")
    for seed in (100, 101, 102):  # a reference ahead of the block: a row without member diagnostics, not an option
        write(seed, 99.0, arm="screen_dqn_at_block/dqn_blk", algo="dqn")
    corrective_search.collect(tmp_path / "runs", data)
    frame = pd.read_csv(data)
    ln = frame[frame.arm == "screen_block/bdqn_ln"]
    assert list(ln.seed) == [100, 101, 102] and list(ln.final_mean) == [10.0, 30.0, 40.0]
    # the last non-empty curve point's fit
    bdqn = frame[frame.algo == "bdqn"]
    assert set(bdqn.final_fit_error) == {0.25} and set(bdqn.final_residual_rms) == {1.5}
    rows = "\n".join(corrective_search._block_rows(frame))
    assert "| LunarLander-v3 | `bdqn_ln` | 10.0 | 30.0 | 40.0 | 26.7 | 0.25 | 1.5 |" in rows
    assert "| LunarLander-v3 | `dqn_blk` | 99.0 | 99.0 | 99.0 | 99.0 | — | — |" in rows
    assert "LunarLander-v3: `bdqn_ln` (26.7), against `bdqn` 0.0" in rows


def test_the_suite_and_the_corrective_study_are_yaml_files() -> None:
    suite = yaml.safe_load(classic_suite.SUITE_FILE.read_text())
    assert classic_suite.ENVS == tuple(suite["envs"]) and classic_suite.GOAL["LunarLander-v3"] == 150.0
    assert classic_suite.ARMS["dqn_gs"] == ("dqn", "zoo_dqn", suite["arms"]["dqn_gs"]["overrides"])
    assert classic_suite.REPORT_SEEDS == (0, 1, 2, 3, 4) and classic_suite.FINAL_EPISODES == 100
    study = classic_suite.ROOT / "research" / "studies" / "corrective_boosting.yml"
    runs = {stage: classic_suite.expand(study, stage) for stage in yaml.safe_load(study.read_text())["stages"]}
    assert {stage: len(each) for stage, each in runs.items()} == {
        "screen_dropin": 30,
        "report_dropin": 10,
        "heldout_dropin": 10,
        "screen_dropin_nstep": 12,
        "report_dropin_nstep": 15,
        "heldout_dropin_nstep": 15,
        "screen_dropin_envs": 12,
        "screen_dropin_envs_ln": 15,
        "screen_dropin_envs_ln_n3": 9,
        "screen_dropin_envs_defaults": 9,
        "report_dropin_ln_cons": 5,
        "heldout_dropin_ln_cons": 5,
        "screen_block": 39,
        "screen_block_small": 12,
        "report_block": 15,
        "heldout_block": 40,
        "screen_block_nstep": 12,
        "screen_block_two_layer": 3,
        "screen_block_double": 6,
        "screen_block_window": 6,
        "report_block_window": 5,
        "screen_block_acrobot": 9,
        "screen_block_window4": 3,
        "screen_dqn_at_block": 9,
    }
    # the search stages run on search seeds only, the others on the reporting or the held-out seeds
    search = (
        "screen_dropin",
        "screen_dropin_nstep",
        "screen_dropin_envs",
        "screen_dropin_envs_ln",
        "screen_dropin_envs_ln_n3",
        "screen_dropin_envs_defaults",
        "screen_block",
        "screen_block_small",
        "screen_block_nstep",
        "screen_block_two_layer",
        "screen_block_double",
        "screen_block_window",
        "screen_block_acrobot",
        "screen_block_window4",
        "screen_dqn_at_block",
    )
    assert {seed for stage in search for _, _, seed, _, _ in runs[stage]} == {100, 101, 102}
    assert {seed for _, _, seed, _, _ in runs["report_dropin"]} == {0, 1, 2, 3, 4}
    assert {seed for _, _, seed, _, _ in runs["heldout_dropin"]} == {5, 6, 7, 8, 9}
    assert {seed for _, _, seed, _, _ in runs["report_dropin_nstep"]} == {0, 1, 2, 3, 4}
    assert {seed for _, _, seed, _, _ in runs["heldout_dropin_nstep"]} == {5, 6, 7, 8, 9}
    assert {seed for _, _, seed, _, _ in runs["report_dropin_ln_cons"]} == {0, 1, 2, 3, 4}
    assert {seed for _, _, seed, _, _ in runs["heldout_dropin_ln_cons"]} == {5, 6, 7, 8, 9}
    assert {seed for _, _, seed, _, _ in runs["report_block"]} == {0, 1, 2, 3, 4}
    assert {seed for _, _, seed, _, _ in runs["heldout_block"]} == {5, 6, 7, 8, 9}
    # n-step returns on every arm of their screen, DQN's included
    assert all(json.loads(extra)["n_steps"] == 3 for _, _, _, extra, _ in runs["screen_dropin_nstep"])
    # the DQN references at the blocks' settings: SB3's DQN, the blocks' network and 16 gradient steps per rollout
    references = runs["screen_dqn_at_block"]
    assert {arm for arm, *_ in references} == {"dqn"}
    at_block = [json.loads(extra) for _, _, _, extra, label in references if label.endswith("/dqn_blk")]
    assert len(at_block) == 6
    assert all(entries["gradient_steps"] == 16 and entries["policy_kwargs"] == "dict(net_arch=[256])" for entries in at_block)
    # the chosen setting per environment: layer norm on three blocks, MountainCar-v0's block alone
    held_out = {(env_id, label, extra) for _, env_id, _, extra, label in runs["heldout_block"]}
    assert ("MountainCar-v0", "heldout_block/bdqn", "{}") in held_out
    assert {env_id for env_id, label, extra in held_out if "layer_norm=True" in extra} == {
        "CartPole-v1",
        "Acrobot-v1",
        "LunarLander-v3",
    }
    first = runs["screen_block"][0]
    assert first == ("bdqn", "LunarLander-v3", 100, json.dumps({"policy_kwargs": "dict(net_arch=[256])"}), "screen_block/bdqn")
    chosen = next(run for run in runs["report_dropin"] if run[4] == "report_dropin/bdqn_ln_td_cons")
    assert json.loads(chosen[3]) == {
        "n_timesteps": 30000,
        "policy_kwargs": "dict(net_arch=[64], layer_norm=True)",
        "residual_target": "target_difference",
        "consolidate_every": 10,
    }
    # every run's settings are a valid arm on its env (the block with the overrides applied)
    for stage in runs.values():
        for arm, env_id, _, extra, _ in stage:
            _, block = classic_suite.arm_settings(arm, env_id, json.loads(extra))
            assert block["policy"] == "MlpPolicy"
    with pytest.raises(SystemExit, match="no stage 'nope'; its stages: screen_dropin"):
        classic_suite.expand(study, "nope")


def test_the_pages_cost_ratios_are_those_of_the_data() -> None:
    # the page's ranges of CPU-time ratios and wall-time ratios, recomputed from the data files, and the runs they use
    page = (ROOT / "docs" / "benchmark.md").read_text()
    text = " ".join(page.split())
    data = ROOT / "docs" / "data"
    runs = pd.read_csv(data / "classic_suite_runs.csv")
    runs = runs[runs.seed.isin(classic_suite.REPORT_SEEDS)]
    cpu = runs.groupby(["env_id", "arm"]).train_cpu_s.mean().unstack()
    # the blocks beside which dqn_gs and the timing sitting ran: those before layer_norm where a block changed
    block = cpu[PREVIOUS].fillna(cpu.bdqn) if PREVIOUS in cpu else cpu.bdqn
    against_dqn, against_bdqn = cpu.dqn_gs / cpu.dqn, cpu.dqn_gs / block
    assert len(cpu) == 4 and against_dqn.notna().all() and against_bdqn.notna().all()
    assert (
        f"`dqn_gs` takes {against_dqn.min():.1f} to {against_dqn.max():.1f} times the CPU time of DQN's block and "
        f"{against_bdqn.min():.1f} to {against_bdqn.max():.1f} times BDQN's" in text
    )
    assert f"BDQN takes {against_bdqn.min():.1f} to {against_bdqn.max():.1f} times less CPU time" in text
    # the runs with a CPU time: all 5 but the two blocks the page names
    recorded = runs.groupby(["env_id", "arm"]).train_cpu_s.count()
    assert runs.groupby(["env_id", "arm"]).seed.nunique().eq(5).all()
    assert recorded[recorded < 5].to_dict() == {("CartPole-v1", PREVIOUS): 4, ("CartPole-v1", "dqn"): 1}
    assert "on CartPole-v1, where BDQN's block has it for 4 of its 5 runs and DQN's block for 1 of 5" in text
    sittings = pd.read_csv(data / "classic_suite_timing.csv")
    first = sittings[sittings.sitting == 1].set_index(["env_id", "arm"]).train_wall_s.unstack()
    wall = (first[PREVIOUS].fillna(first.bdqn) if PREVIOUS in first else first.bdqn) / first.dqn
    assert f"BDQN's blocks take {wall.min():.2f} to {wall.max():.2f} of DQN's wall time in the first timing sitting" in text
    # the second sitting: the blocks with layer_norm beside DQN again
    second = sittings[sittings.sitting == 2].set_index(["env_id", "arm"]).train_wall_s.unstack()
    ratios = (second.bdqn / second.dqn).to_dict()
    assert set(ratios) == {"CartPole-v1", "Acrobot-v1", "LunarLander-v3"}
    assert (
        f"{ratios['CartPole-v1']:.2f} (CartPole-v1), {ratios['Acrobot-v1']:.2f} (Acrobot-v1) and "
        f"{ratios['LunarLander-v3']:.2f} (LunarLander-v3) of DQN's wall time" in text
    )


def test_the_chosen_setting_is_compared_with_dqn_on_each_seed_set() -> None:
    def rows(arm: str, env_id: str, seeds: range, score: float) -> list[dict]:
        return [
            dict(arm=arm, env_id=env_id, seed=seed, final_mean=score + seed, gradient_steps=100, train_wall_s=10.0)
            for seed in seeds
        ]

    report, held_out = range(5), range(5, 10)
    frame = pd.DataFrame(
        rows("report_block/bdqn_ln", "CartPole-v1", report, 490.0)
        + rows("heldout_block/bdqn_ln", "CartPole-v1", held_out, 300.0)
        + rows("heldout_block/dqn", "CartPole-v1", held_out, 400.0)
        + rows("heldout_block/bdqn", "MountainCar-v0", range(5, 7), -150.0)
        + rows("screen_block/bdqn_ln", "CartPole-v1", range(100, 103), 0.0)
    )
    suite_rows = rows("dqn", "CartPole-v1", range(100, 101), 0.0)  # a search seed: left out
    for env_id in classic_suite.ENVS:
        suite_rows += rows("bdqn", env_id, report, -100.0) + rows("dqn", env_id, report, -90.0)
    suite = pd.DataFrame(suite_rows)
    runs = corrective_search.chosen_runs(frame, suite, changed={"CartPole-v1"})
    chosen = runs["report"][runs["report"].arm == "chosen"]
    # layer norm where report_block ran it, the block alone elsewhere; DQN and the block on the same seeds only
    assert chosen.groupby("env_id").final_mean.mean().to_dict() == {
        "Acrobot-v1": -98.0,
        "CartPole-v1": 492.0,
        "LunarLander-v3": -98.0,
        "MountainCar-v0": -98.0,
    }
    assert set(runs["report"].seed) == set(report) and len(runs["report"]) == 3 * 4 * 5
    assert runs["held_out"].groupby(["env_id", "arm"]).size().to_dict() == {
        ("CartPole-v1", "chosen"): 5,
        ("CartPole-v1", "dqn"): 5,
        ("MountainCar-v0", "chosen"): 2,
    }
    text = "\n".join(corrective_search._chosen_rows(frame, suite, changed={"CartPole-v1"}))
    assert re.search(r"\| CartPole-v1 \| `chosen` \| 492.0 \| .* \| \+580.0 \[.*\]: ahead \| 475: reached \|", text)
    assert re.search(r"\| MountainCar-v0 \| `chosen` \| -98.0 \| .* \| -10.0 \[.*\]: behind \| -110: reached \|", text)
    assert "Against DQN: CartPole-v1: ahead (+580.0), bar reached; Acrobot-v1: behind (-10.0), bar not reached;" in text
    # held-out: behind DQN by 100 on every seed; MountainCar-v0 incomplete, the two others not run
    assert "Against DQN: CartPole-v1: behind (-100.0), bar not reached; Acrobot-v1: not run;" in text
    assert "MountainCar-v0: not yet (chosen 2, DQN 0 of 5 seeds run); LunarLander-v3: not run." in text
    # an arm on one seed has no interval
    one = corrective_search._chosen_rows(frame[~((frame.seed > 5) & frame.arm.str.startswith("heldout_block/"))], suite)
    assert any(re.search(r"\| CartPole-v1 \| `dqn` \| [-0-9.]+ \| none \(one seed\) \| 1 \|", line) for line in one)
    # rliable's IQM: on the reporting seeds only, where the arms have every seed on every environment
    assert len(re.findall(r"^\| (chosen|bdqn|dqn) \| [0-9.]+ \| \[", text, re.MULTILINE)) == 3
    assert "No arm has every seed on all four environments yet." in text
    # the study's own choice: layer norm on three environments, of which only CartPole-v1 has runs here
    assert corrective_search.changed_envs() == {"CartPole-v1", "Acrobot-v1", "LunarLander-v3"}
    text = "\n".join(corrective_search._chosen_rows(frame, suite))
    assert "| Acrobot-v1 | `chosen` | not run yet |" in text and "Acrobot-v1: the chosen setting not run yet" in text


def test_the_chosen_setting_s_members_beside_the_block_alone(tmp_path: Path) -> None:
    def member(arm: str, seed: int, k: int, residual: float, fit: float) -> dict:
        return dict(arm=arm, env_id="CartPole-v1", seed=seed, n_members=10, n_transitions=50, member=k, contribution=1.0,
                    residual=residual, fit_error=fit * residual, relative_fit_error=fit)  # fmt: skip

    chosen = [member("report_block/bdqn_ln", 0, k, 1.0 / (k + 1), 0.1) for k in range(12)]
    block = [member("bdqn", seed, k, 1.0, 0.9) for seed in (0, 7) for k in range(12)]  # seed 7: not a reporting seed
    assert corrective_search._member_rows(tmp_path) == []
    pd.DataFrame(chosen).to_csv(tmp_path / "corrective_members.csv", index=False)
    pd.DataFrame([*block, member("search/x", 0, 1, 5.0, 0.5)]).to_csv(tmp_path / "classic_suite_members.csv", index=False)
    rows = "\n".join(corrective_search._member_rows(tmp_path)).splitlines()
    table = [row for row in rows if row.startswith("| CartPole-v1")]
    # chosen first, then the block alone, on the chosen setting's seeds only; first / last tenth (one member each)
    assert table[0].startswith("| CartPole-v1 | chosen | 1 | 10 | 1.00 | 1.000 | 0.500 / 0.091 |")
    assert table[0].endswith("| 0.10 / 0.10 |")
    assert table[1].startswith("| CartPole-v1 | bdqn | 1 | 10 |") and table[1].endswith("| 0.90 / 0.90 |")
    assert len(table) == 2


_BAD_STAGES = {
    "seed set": (
        ("screen_dropin", "seeds"),
        "reporting",
        r"'stages.screen_dropin.seeds' must be one of search, report, held_out, got 'reporting'",
    ),
    "key": (("screen_dropin", "seed"), "search", r"unknown key 'stages.screen_dropin.seed'; allowed: what, seeds, chose"),
    "missing key": (("report_block", "chose"), None, r"missing key 'stages.report_block.chose'"),
    "env": (
        ("report_block", "groups", 0, "envs"),
        ["Pong-v5"],
        r"'stages.report_block.groups\[0\].envs' must hold the suite's CartPole-v1, .*; got 'Pong-v5'",
    ),
    "arm": (
        ("report_block", "groups", 1, "arms", "bdqn_ln", "arm"),
        "bdqnn",
        r"'stages.report_block.groups\[1\].arms.bdqn_ln.arm' must be one of dqn, .*, got 'bdqnn'",
    ),
    "group key": (
        ("report_block", "groups", 0, "arm"),
        {},
        r"unknown key 'stages.report_block.groups\[0\].arm'; allowed: envs, overrides, arms",
    ),
}


@pytest.mark.parametrize("case", list(_BAD_STAGES))
def test_a_bad_staged_study_file_names_the_key_and_the_allowed_values(tmp_path: Path, case: str) -> None:
    keys, value, message = _BAD_STAGES[case]
    study = classic_suite.ROOT / "research" / "studies" / "corrective_boosting.yml"
    settings = yaml.safe_load(study.read_text())
    entry = settings["stages"]
    for key in keys[:-1]:
        entry = entry[key]
    if value is None:
        del entry[keys[-1]]
    else:
        entry[keys[-1]] = value
    bad = tmp_path / "bad.yml"
    bad.write_text(yaml.safe_dump(settings))
    with pytest.raises(StudyFileError, match=rf"^{bad}: {message}"):
        classic_suite.expand(bad, "report_block")
    # the command line says it in one line, without a traceback
    with pytest.raises(SystemExit, match=message):
        classic_suite.main(["batch", "--study", str(bad), "--stage", "report_block", "--out", str(tmp_path / "runs")])


def test_promote_makes_a_stage_s_runs_the_block_s_rows_and_keeps_the_previous_ones(tmp_path: Path) -> None:
    data, out, label = tmp_path / "data", tmp_path / "runs", "report_block/bdqn_ln"
    data.mkdir()

    def row(arm: str, env_id: str, seed: int, score: float) -> dict:
        return dict(arm=arm, algo="bdqn", env_id=env_id, seed=seed, final_mean=score, train_wall_s=1.0, hyperparams="{}")

    envs = ("CartPole-v1", "Acrobot-v1")
    old = [row(arm, env_id, seed, -1.0) for arm in ("bdqn", "dqn") for env_id in envs for seed in (0, 1)]
    pd.DataFrame(old).to_csv(data / "classic_suite_runs.csv", index=False)
    pd.DataFrame([row("bdqn", "CartPole-v1", 0, -2.0), row("dqn", "CartPole-v1", 0, -2.0)]).to_csv(
        data / "classic_suite_timing.csv", index=False
    )
    curve = dict(arm="bdqn", env_id="CartPole-v1", seed=0, timestep=10, mean_return=-1.0)
    pd.DataFrame([curve, dict(curve, arm="dqn")]).to_csv(data / "classic_suite_curves.csv", index=False)
    member = dict(arm="bdqn", env_id="CartPole-v1", seed=0, n_members=1, n_transitions=9, member=0, residual=1.0)
    pd.DataFrame([member, dict(member, env_id="Acrobot-v1")]).to_csv(data / "classic_suite_members.csv", index=False)
    for env_id, seed in [("CartPole-v1", seed) for seed in range(5)] + [("Acrobot-v1", 0)]:  # Acrobot-v1: one seed
        folder = out / label / f"{env_id}_{seed}"
        folder.mkdir(parents=True)
        record = row(label, env_id, seed, 500.0 - seed) | {"hyperparams": {"policy_kwargs": "dict(layer_norm=True)"}}
        (folder / "run.json").write_text(json.dumps(record | {"final_returns": [500.0], "curve_fit": [None]}))
        curve_points = dict(timesteps=np.array([10, 20]), results=np.full((2, 3), 7.0), ep_lengths=np.ones((2, 3)))
        np.savez(folder / "evaluations.npz", **curve_points)
    with pytest.raises(SystemExit, match=r"has not run every reporting seed \(5\): \{'Acrobot-v1': 1\}"):
        classic_suite.promote(out, label, data)
    with pytest.raises(SystemExit, match=r"no member diagnostics of 'report_block/bdqn_ln' on \[\('CartPole-v1', 0\)"):
        classic_suite.promote(out, label, data, envs=["CartPole-v1"])
    measured = [dict(member, arm=label, seed=seed, residual=0.5) for seed in range(5)]
    measured.append(dict(member, arm=label, env_id="Acrobot-v1", residual=0.25))  # not promoted: stays out
    pd.DataFrame(measured).to_csv(data / "corrective_members.csv", index=False)
    assert classic_suite.promote(out, label, data, envs=["CartPole-v1"]) == ["CartPole-v1"]
    runs = pd.read_csv(data / "classic_suite_runs.csv")
    scores = runs.groupby(["arm", "env_id"]).final_mean.apply(list).to_dict()
    assert scores == {
        ("bdqn", "Acrobot-v1"): [-1.0, -1.0],
        ("bdqn", "CartPole-v1"): [500.0, 499.0, 498.0, 497.0, 496.0],
        ("bdqn_previous", "CartPole-v1"): [-1.0, -1.0],
        ("dqn", "Acrobot-v1"): [-1.0, -1.0],
        ("dqn", "CartPole-v1"): [-1.0, -1.0],
    }
    assert json.loads(runs[runs.final_mean == 500.0].hyperparams.iloc[0]) == {"policy_kwargs": "dict(layer_norm=True)"}
    assert list(pd.read_csv(data / "classic_suite_timing.csv").arm) == ["bdqn_previous", "dqn"]
    curves = pd.read_csv(data / "classic_suite_curves.csv")
    assert curves.groupby("arm").size().to_dict() == {"bdqn": 10, "bdqn_previous": 1, "dqn": 1}
    assert set(curves[curves.arm == "bdqn"].mean_return) == {7.0}
    members = pd.read_csv(data / "classic_suite_members.csv")
    assert members.groupby(["arm", "env_id"]).residual.apply(list).to_dict() == {
        ("bdqn", "Acrobot-v1"): [1.0],
        ("bdqn", "CartPole-v1"): [0.5] * 5,
        ("bdqn_previous", "CartPole-v1"): [1.0],
    }
    # the corrective page's block alone is the previous block where it was promoted
    assert set(corrective_search._block_alone(runs, "CartPole-v1").final_mean) == {-1.0}
    with pytest.raises(SystemExit, match="CartPole-v1 was promoted before"):
        classic_suite.promote(out, label, data, envs=["CartPole-v1"])
    with pytest.raises(SystemExit, match="no run labelled 'nope'"):
        classic_suite.promote(out, "nope", data)


def test_a_block_check_stands_beside_the_chosen_setting_and_dqn_on_its_seeds(tmp_path: Path) -> None:
    from research.report import corrective_search

    data = corrective_search.DATA.parent
    frame = pd.read_csv(corrective_search.DATA)
    suite = pd.read_csv(data / "classic_suite_runs.csv")
    chosen = frame[(frame.arm == "report_block/bdqn_ln") & (frame.env_id == "LunarLander-v3")]
    check = chosen.assign(arm="report_block_window/bdqn_check", final_mean=chosen.final_mean + 50.0)
    lines = corrective_search._block_check_rows(pd.concat([frame, check.iloc[:4]]), suite)
    row = next(line for line in lines if "`bdqn_check`" in line)
    # four of five seeds: no difference yet; the chosen setting and DQN on the same seeds beside it
    assert row.count("not yet (4 and 5 of 5 seeds)") == 2
    lines = corrective_search._block_check_rows(pd.concat([frame, check]), suite)
    cells = {line.split(" | ")[1]: line.split(" | ") for line in lines if line.startswith("| LunarLander-v3")}
    dqn = suite[(suite.arm == "dqn") & (suite.env_id == "LunarLander-v3") & suite.seed.isin(range(5))]
    assert cells["`bdqn_check`"][7] == f"{check.final_mean.mean():.1f}"
    assert cells["`chosen`"][7] == f"{chosen.final_mean.mean():.1f}" and cells["`dqn`"][7] == f"{dqn.final_mean.mean():.1f}"
    _, low, high = bootstrap_difference_ci(
        check.sort_values("seed").final_mean.to_numpy(), chosen.sort_values("seed").final_mean.to_numpy()
    )
    assert cells["`bdqn_check`"][11].startswith(f"+50.0 [{low:+.1f}, {high:+.1f}]")
    difference = check.final_mean.mean() - dqn.final_mean.mean()
    assert cells["`bdqn_check`"][12].strip(" |").startswith(f"{difference:+.1f} [")
