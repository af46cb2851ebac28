"""The experiment runner: tidy rows, thesis evaluation (unscaled scores), resumption, aggregation."""

import json
import math
import os

import numpy as np
import pandas as pd
import pytest
import torch as th
import yaml

from sb3_bdqn import BDQN
from research import RunSpec, aggregate, bootstrap_ci, resolve_hyperparams, run_metrics, run_specs
from research.harness.backends import is_finished, write_zoo_logs, zoo_folder
from research.harness.execution import (
    EPISODE_COLUMNS,
    execute,
    load_episodes,
    load_final_evaluations,
    load_model,
    make_envs,
    zoo_settings,
)
from research.harness.run_record import RunRecord, monitor_episodes, read_record
from research.harness.runner import ROW_COLUMNS, algo_class

# Tiny runs: C = 50 steps, learning after one batch of 32
TINY = dict(target_update_interval=50, learning_starts=32, batch_size=32)
# Worst Pendulum step cost: pi^2 + 0.1 * 8^2 + 0.001 * 2^2
WORST_STEP = math.pi**2 + 0.1 * 8**2 + 0.001 * 2**2


def tiny_specs() -> list[RunSpec]:
    return [
        RunSpec("bdqn", seed=0, hidden=4, overrides=TINY, variant="bdqn tiny", n_iterations=2),
        RunSpec("dqn_baseline", seed=1, hidden=4, overrides=TINY, variant="dqn tiny", n_iterations=2),
    ]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    return out, run_specs(tiny_specs(), out, jobs=2, progress=False)


def test_smoke_rows(smoke_run):
    out, rows = smoke_run
    assert tuple(rows.columns) == ROW_COLUMNS
    assert len(rows) == 2 * 2
    for spec in tiny_specs():
        run = rows[rows["run_id"] == spec.run_id].sort_values("iteration")
        assert run["iteration"].tolist() == [1, 2]
        assert run["steps"].tolist() == [50, 100]
        assert (run["C"] == 50).all() and (run["hidden"] == 4).all() and (run["seed"] == spec.seed).all()
        assert (run["algo"] == spec.algo).all() and (run["variant"] == spec.variant).all()
        assert (run["wall_time_s"].diff().dropna() > 0).all()
        assert (out / "runs" / f"{spec.run_id}.csv").exists()
        meta = json.loads((out / "runs" / f"{spec.run_id}.json").read_text())
        assert meta["spec"] == spec.identity()
    bdqn = rows[rows["algo"] == "bdqn"].sort_values("iteration")
    # evaluated before the merge at the end of each iteration: Q^T has k - 1 members; DQN has none
    assert bdqn["n_members"].tolist() == [0, 1]
    assert rows[rows["algo"] == "dqn_baseline"]["n_members"].isna().all()
    combined = pd.read_csv(out / "results.csv")
    pd.testing.assert_frame_equal(combined, rows)


def test_zoo_layout_matches_rows(smoke_run):
    out, rows = smoke_run
    index = pd.read_csv(out / "logs" / "index.csv")
    assert index["run_id"].tolist() == [spec.run_id for spec in tiny_specs()]
    assert index["variant"].tolist() == ["bdqn tiny", "dqn tiny"]
    for spec in tiny_specs():
        folder = zoo_folder(spec)
        assert folder == index.set_index("run_id").loc[spec.run_id, "folder"]
        assert folder.startswith(f"{spec.algo}/sb3_bdqn-PendulumSwingUp-v0_")
        # the keys and shapes that RL Zoo's all_plots reads
        with np.load(out / "logs" / folder / "evaluations.npz") as log:
            assert sorted(log.files) == ["ep_lengths", "results", "timesteps"]
            timesteps, results, lengths = log["timesteps"], log["results"], log["ep_lengths"]
        run = rows[rows["run_id"] == spec.run_id].sort_values("iteration")
        assert results.shape == lengths.shape == (2, spec.n_eval_episodes)
        assert timesteps.tolist() == run["steps"].tolist()
        np.testing.assert_allclose(results.mean(axis=1), run["score"], rtol=1e-12)
        np.testing.assert_allclose(results.std(axis=1), run["score_std"], rtol=1e-12)
        np.testing.assert_allclose(results.min(axis=1), run["score_min"], rtol=1e-12)
        np.testing.assert_allclose(results.max(axis=1), run["score_max"], rtol=1e-12)
        assert (lengths == 200).all()  # the Pendulum's time limit


def test_zoo_layout_reads_with_all_plots(smoke_run, tmp_path):
    import pickle

    import matplotlib

    from sb3_bdqn.cli import main

    out, rows = smoke_run
    env = "sb3_bdqn-PendulumSwingUp-v0"
    argv = ["all_plots", "-a", "bdqn", "dqn_baseline", "-e", env, "-f", str(out / "logs"), "-l", "tiny"]
    with matplotlib.rc_context():  # all_plots sets seaborn's style
        assert main([*argv, "--no-display", "--no-million", "-o", str(tmp_path / "zoo")]) == 0
    matplotlib.pyplot.close("all")
    with open(tmp_path / "zoo.pkl", "rb") as file:
        results = pickle.load(file)[env]
    for spec in tiny_specs():
        curve = results[f"{spec.algo.upper()}-tiny"]
        run = rows[rows["run_id"] == spec.run_id].sort_values("iteration")
        assert curve["timesteps"].tolist() == run["steps"].tolist()
        np.testing.assert_allclose(curve["mean"], run["score"], rtol=1e-12)
        np.testing.assert_allclose(curve["last_evals"], run["score"].iloc[-1], rtol=1e-12)


def test_zoo_layout_follows_the_specs(smoke_run, tmp_path):
    out, rows = smoke_run
    first, second = tiny_specs()
    index = write_zoo_logs([first, second], rows, out / "runs", tmp_path)
    assert index["folder"].tolist() == [zoo_folder(first), zoo_folder(second)]
    # a later call for fewer runs removes the folders it no longer names
    index = write_zoo_logs([first], rows, out / "runs", tmp_path)
    assert index["folder"].tolist() == [zoo_folder(first)]
    assert (tmp_path / zoo_folder(first) / "evaluations.npz").exists()
    assert not (tmp_path / zoo_folder(second)).exists()


def test_zoo_layout_skips_runs_without_evaluations(tmp_path):
    spec = RunSpec("bdqn", seed=0, hidden=4, overrides=TINY, n_iterations=1, n_eval_episodes=0)
    run_specs([spec], tmp_path, jobs=1, progress=False)
    assert not (tmp_path / "runs" / f"{spec.run_id}.evaluations.npz").exists()
    assert not (tmp_path / "logs").exists()


def test_scores_are_unscaled(smoke_run):
    _, rows = smoke_run
    # 5 episodes of 200 steps, each step's reward in [-WORST_STEP, 0]; the mean is as well
    assert (rows["score_max"] <= 0).all() and (rows["score_min"] >= -200 * WORST_STEP).all()
    assert (rows["score"] <= rows["score_max"]).all() and (rows["score"] >= rows["score_min"]).all()


def test_train_env_scaled_eval_env_not():
    spec = tiny_specs()[0]
    train_env, eval_env = make_envs(spec)
    assert eval_env.num_envs == spec.n_eval_episodes
    train_env.seed(3)
    eval_env.seed(3)
    train_env.reset()
    eval_env.reset()
    for _ in range(5):
        _, train_reward, _, _ = train_env.step(np.array([1]))
        _, eval_rewards, _, _ = eval_env.step(np.ones(eval_env.num_envs, dtype=int))
        # same seed, same actions: the Zoo block's ScaleReward(0.1) acts on the training env only
        np.testing.assert_allclose(train_reward[0], 0.1 * eval_rewards[0], rtol=1e-5)
    train_env.close()
    eval_env.close()


def test_resumption_skips_finished_runs(smoke_run):
    out, rows = smoke_run
    csvs = {spec.run_id: out / "runs" / f"{spec.run_id}.csv" for spec in tiny_specs()}
    stamps = {run_id: path.stat().st_mtime_ns for run_id, path in csvs.items()}
    again = run_specs(tiny_specs(), out, jobs=2, progress=False)
    pd.testing.assert_frame_equal(again, rows)
    assert {run_id: path.stat().st_mtime_ns for run_id, path in csvs.items()} == stamps


def test_changed_settings_rerun(smoke_run):
    out, _ = smoke_run
    spec = tiny_specs()[0]
    assert is_finished(spec, out / "runs")
    meta_path = out / "runs" / f"{spec.run_id}.json"
    meta = json.loads(meta_path.read_text())
    meta["settings_digest"] = "stale"
    meta_path.write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match="settings changed"):
        assert not is_finished(spec, out / "runs")


def test_run_id():
    spec = tiny_specs()[0]
    assert spec.run_id == RunSpec("bdqn", seed=0, hidden=4, overrides=dict(TINY), n_iterations=2).run_id  # label-free
    assert spec.run_id.startswith("bdqn-h4-s0-")
    assert spec.run_id != RunSpec("bdqn", seed=0, hidden=4, overrides={**TINY, "loss": "mse"}, n_iterations=2).run_id
    assert spec.run_id != RunSpec("bdqn", seed=1, hidden=4, overrides=TINY, n_iterations=2).run_id
    with pytest.raises(ValueError, match="algo"):
        RunSpec("ppo")
    with pytest.raises(ValueError, match="JSON"):
        RunSpec("bdqn", overrides=dict(loss=object()))


def lander_spec(**kwargs) -> RunSpec:
    """LunarLander-v3 with 4 environments stepped together, tiny: 30-step training episodes."""
    settings = dict(
        learning_starts=32, batch_size=32, buffer_size=1000, train_freq=1, gradient_steps=1, target_update_interval=40
    )
    return RunSpec(
        "bdqn",
        hidden=4,
        env_id="LunarLander-v3",
        overrides=settings,
        env_kwargs=dict(max_episode_steps=30),
        **{"n_envs": 4, "eval_every": 100, "max_steps": 200, "n_eval_episodes": 2, **kwargs},
    )


def test_eval_every_several_envs_final_evaluations_and_model(tmp_path):
    pytest.importorskip("Box2D")
    spec = lander_spec(eval_env_kwargs=dict(max_episode_steps=20), final_eval_episodes=(2, 6), save_model=True)
    rows = run_specs([spec], tmp_path, jobs=1, progress=False)
    # an evaluation at every 100 environment steps of the 4 environments together, before the merge at that step
    assert rows["steps"].tolist() == [100, 200] and rows["iteration"].tolist() == [2, 5]
    assert rows["n_members"].tolist() == [2, 4]  # merges at 40, 80 (before 100), 120, 160 (before 200)
    with np.load(tmp_path / "runs" / f"{spec.run_id}.evaluations.npz") as log:
        # eval_env_kwargs reach the evaluation episodes only
        assert log["ep_lengths"].shape == (2, 2) and (log["ep_lengths"] <= 20).all()
    episodes = load_episodes(tmp_path, spec)
    assert tuple(episodes.columns) == EPISODE_COLUMNS
    # 50 steps per training environment: each finishes one 30-step episode at least (or crashes sooner)
    assert len(episodes) >= 4 and (episodes["episode_length"] <= 30).all() and (episodes["steps"] % 4 == 0).all()
    assert (episodes["steps"] <= 200).all() and np.isfinite(episodes["last_reward"]).all()
    assert rows["episode"].iloc[-1] == (episodes["steps"] <= 200).sum()
    final = load_final_evaluations(tmp_path, spec)
    assert sorted(final) == [2, 6]
    assert final[2]["returns"].shape == (2,) and final[6]["returns"].shape == (6,) and (final[6]["lengths"] <= 20).all()
    # the longer evaluation extends the first: the same 2 environments, 3 episodes each
    assert np.isin(final[2]["returns"], final[6]["returns"]).all()
    model = load_model(tmp_path, spec)
    assert isinstance(model, BDQN) and model.n_members == 5  # the merge at step 200 too
    assert model.num_timesteps == 200


def _direct_record(spec: RunSpec, folder) -> dict:
    """The run without RL Zoo: the model built from the resolved settings, the envs of make_envs, learn with RunRecord."""
    block, kwargs, _ = resolve_hyperparams(spec)
    train_env, eval_env = make_envs(spec, block)
    if eval_env is not None:
        eval_env.close()  # RunRecord makes its own, as in the RL Zoo run
    model = algo_class(spec.algo)(env=train_env, seed=spec.seed, verbose=0, **kwargs)
    settings, _ = zoo_settings(spec, folder)
    (record_kwargs,) = settings["callback"][0].values()
    model.learn(record_kwargs["total_steps"], callback=RunRecord(**record_kwargs))
    return read_record(folder)


@pytest.mark.parametrize(
    "spec",
    [
        # per iteration; the values RL Zoo's file writes as expressions or schedule strings; grid, finals, model
        RunSpec(
            "bdqn",
            hidden=4,
            overrides=dict(
                TINY,
                learning_rate="lin_0.003",
                policy_kwargs=dict(activation_fn="torch.nn.Tanh"),
                replay_buffer_class="sb3_bdqn.PrioritizedReplayBuffer",
                replay_buffer_kwargs=dict(alpha=0.3, eps=0.01),
                train_freq=[1, "step"],
            ),
            n_iterations=2,
            n_eval_episodes=2,
            value_grid=3,
            final_eval_episodes=(2, 4),
            save_model=True,
        ),
        # per finished training episode, stopped by the callback after 3 (the block's own callback left out)
        RunSpec(
            "dqn_baseline",
            seed=1,
            hidden=4,
            overrides=TINY,
            env_id="sb3_bdqn/MountainCarThesis-v0",
            env_kwargs=dict(max_episode_steps=40),
            n_episodes=3,
            max_steps=400,
            n_eval_episodes=1,
        ),
    ],
    ids=["iterations", "episodes"],
)
def test_execute_is_an_rl_zoo_train_run_equal_to_a_direct_learn(spec, tmp_path, monkeypatch):
    import sb3_bdqn.cli

    calls = []
    train = sb3_bdqn.cli.main

    def spy(argv):
        conf = argv[argv.index("--conf-file") + 1]
        settings = yaml.safe_load(open(conf))[spec.env_id]
        status = train(argv)
        logs = os.path.join(argv[argv.index("-f") + 1], spec.algo)
        calls.append((argv, settings, sorted(os.listdir(os.path.join(logs, os.listdir(logs)[0])))))
        return status

    monkeypatch.setattr(sb3_bdqn.cli, "main", spy)
    result = execute(spec)
    ((argv, settings, logged),) = calls
    assert argv[:7] == ["train", "--algo", spec.algo, "--env", spec.env_id, "--seed", str(spec.seed)]
    assert list(settings["callback"][0]) == ["research.harness.run_record.RunRecord"]
    # RL Zoo's training environment (its Monitor file) and its saved model
    assert "0.monitor.csv" in logged and f"{spec.env_id.replace('/', '-')}.zip" in logged
    direct = _direct_record(spec, tmp_path)
    timing = ["wall_time_s", "train_time_s", "iteration_time_s"]
    expected = pd.DataFrame(direct["records"]).drop(columns=timing)
    pd.testing.assert_frame_equal(result.rows[expected.columns].reset_index(drop=True), expected, check_dtype=False)
    assert len(result.rows) == (2 if spec.n_episodes is None else 3)
    # the training episodes are RL Zoo's monitor files', with the last rewards the record saw at the same steps
    assert result.episodes[["steps", "last_reward"]].values.tolist() == direct["episode_ends"]
    ended = [(result.episodes["steps"] <= steps).sum() for steps in result.rows["steps"]]
    assert ended == result.rows["episode"].tolist()
    if spec.n_episodes is not None:  # a row per finished episode: the callback's length and return, the monitor's
        episodes = result.episodes.iloc[: len(result.rows)]
        assert len(episodes) == 3
        assert episodes["episode_length"].tolist() == result.rows["episode_length"].tolist()
        assert episodes["episode_return"].tolist() == result.rows["episode_return"].tolist()
    assert result.final_evaluations == direct["final_evaluations"]
    for key in ("timesteps", "results", "ep_lengths"):  # RL Zoo's evaluations.npz
        assert np.array_equal(result.evaluations[key], direct["evaluations"][key])
    assert np.allclose(result.evaluations["results"].mean(axis=1), result.rows["score"])
    if spec.value_grid:
        assert np.array_equal(result.values, direct["values"])
        assert isinstance(load_model_bytes(result.model), BDQN)


def test_monitor_episodes_order_the_environments_episodes_as_the_run_finished_them(tmp_path):
    from research.harness.execution import _with_last_rewards

    header = '#{"t_start": 0.0, "env_id": "CartPole-v1"}\n'
    (tmp_path / "0.monitor.csv").write_text(header + "r,l,t\n10.0,10,0.1\n3.5,4,0.2\n")
    (tmp_path / "1.monitor.csv").write_text(header + "r,l,t\n-2.0,7,0.1\n7.0,3,0.2\n")
    episodes = monitor_episodes(tmp_path, n_envs=2)
    # environment 0 ends at its steps 10 and 14, environment 1 at 7 and 10: run steps 20, 28 and 14, 20
    assert episodes.values.tolist() == [[14, 7, -2.0], [20, 10, 10.0], [20, 3, 7.0], [28, 4, 3.5]]
    joined = _with_last_rewards(episodes, [[14, 0.5], [20, 1.0], [20, -1.0], [28, 100.0]])
    assert tuple(joined.columns) == EPISODE_COLUMNS and joined["last_reward"].tolist() == [0.5, 1.0, -1.0, 100.0]
    with pytest.raises(ValueError, match="monitor files' 4 training episodes are not the 3 the run recorded"):
        _with_last_rewards(episodes, [[14, 0.5], [20, 1.0], [28, 100.0]])
    with pytest.raises(ValueError, match="are not the 4 the run recorded"):
        _with_last_rewards(episodes, [[14, 0.5], [20, 1.0], [24, -1.0], [28, 100.0]])
    with pytest.raises(FileNotFoundError, match=r"2\.monitor\.csv: no monitor file of training environment 2"):
        monitor_episodes(tmp_path, n_envs=3)


def test_greedy_episodes_are_evaluate_policy_s_with_discounted_returns_and_first_state_values():
    import gymnasium as gym
    from stable_baselines3.common.evaluation import evaluate_policy

    from research.harness.evaluation import evaluation_envs, greedy_episodes

    model = BDQN("MlpPolicy", "CartPole-v1", learning_starts=50, target_update_interval=50, seed=0).learn(300)
    episodes = greedy_episodes(model, evaluation_envs("CartPole-v1", 3, seed=7), 3)
    returns, lengths = evaluate_policy(model, evaluation_envs("CartPole-v1", 3, seed=7), 3, return_episode_rewards=True)
    assert episodes.returns == returns and episodes.lengths == lengths
    # by hand: copy i runs the episode seeded 7 + i; evaluate_policy lists them as they end (shortest first)
    by_hand = []
    for i in range(3):
        env = gym.make("CartPole-v1")
        obs, _ = env.reset(seed=7 + i)
        with th.no_grad():
            value = float(model.q_net(model.policy.obs_to_tensor(obs)[0]).max())
        done, total, discounted, length = False, 0.0, 0.0, 0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(int(model.predict(obs, deterministic=True)[0]))
            total, discounted, length = total + reward, discounted + model.gamma**length * reward, length + 1
            done = terminated or truncated
        by_hand.append((length, i, total, discounted, value))
    by_hand.sort()
    assert episodes.lengths == [length for length, *_ in by_hand]
    assert episodes.discounted == pytest.approx([discounted for *_, discounted, _ in by_hand])
    assert episodes.predicted == pytest.approx([value for *_, value in by_hand])


def load_model_bytes(data: bytes) -> BDQN:
    import io

    return BDQN.load(io.BytesIO(data))


def test_protocol_options_refused():
    with pytest.raises(ValueError, match="exclude each other"):
        RunSpec("bdqn", n_episodes=3, eval_every=100)
    with pytest.raises(ValueError, match="max_steps"):
        RunSpec("bdqn", max_steps=100)
    with pytest.raises(ValueError, match="eval_every"):
        RunSpec("bdqn", eval_every=0)
    with pytest.raises(ValueError, match="multiples of the first"):
        RunSpec("bdqn", final_eval_episodes=(20, 30))
    with pytest.raises(ValueError, match="final_eval_episodes"):
        RunSpec("bdqn", final_eval_episodes=(0,))
    with pytest.raises(ValueError, match="save_model"):
        RunSpec("bdqn", save_model="yes")
    with pytest.raises(ValueError, match="JSON"):
        RunSpec("bdqn", eval_env_kwargs=dict(render=object()))
    # a list is kept as a tuple: hashable, and the same run as the tuple
    assert RunSpec("bdqn", final_eval_episodes=[2, 4]).run_id == RunSpec("bdqn", final_eval_episodes=(2, 4)).run_id
    pytest.importorskip("Box2D")
    with pytest.raises(ValueError, match="n_envs=4"):
        make_envs(RunSpec("bdqn", env_id="LunarLander-v3", n_envs=4))
    with pytest.raises(ValueError, match="n_envs must be a positive integer or None"):
        RunSpec("bdqn", n_envs=0)
    with pytest.raises(ValueError, match="multiple of the run's n_envs=4"):
        make_envs(lander_spec(eval_every=10))


def test_resolve_hyperparams():
    spec = RunSpec("bdqn", hidden=7, overrides=dict(policy_kwargs=dict(residual_init="zero_output"), max_grad_norm=None))
    block, kwargs, source = resolve_hyperparams(spec)
    assert source == "bdqn.yml" and "env_wrapper" in block
    # the Zoo block's Table 4.1 values, the overrides on top, policy_kwargs merged
    assert kwargs["learning_rate"] == 0.003 and kwargs["target_update_interval"] == 200
    assert kwargs["policy_kwargs"] == dict(net_arch=[7], residual_init="zero_output")
    assert kwargs["max_grad_norm"] is None
    _, dqn_kwargs, _ = resolve_hyperparams(RunSpec("dqn_baseline", hidden=7))
    shared = ("batch_size", "buffer_size", "gamma", "learning_rate", "learning_starts", "exploration_decay")
    assert {key: dqn_kwargs[key] for key in shared} == {key: kwargs[key] for key in shared}
    with pytest.raises(ValueError, match="n_timesteps"):
        resolve_hyperparams(RunSpec("bdqn", overrides=dict(n_timesteps=10)))


def test_resolve_hyperparams_schedule_and_activation():
    # RL Zoo's "lin_<value>" learning rate and an activation named by its import path (overrides are JSON values)
    spec = RunSpec("bdqn", overrides=dict(learning_rate="lin_0.002", policy_kwargs=dict(activation_fn="torch.nn.Tanh")))
    _, kwargs, _ = resolve_hyperparams(spec)
    assert kwargs["learning_rate"](1.0) == pytest.approx(0.002) and kwargs["learning_rate"](0.25) == pytest.approx(5e-4)
    assert kwargs["policy_kwargs"]["activation_fn"] is th.nn.Tanh
    model = BDQN(env="CartPole-v1", **{**kwargs, "learning_starts": 0})
    model.learn(8)
    # the schedule reaches the optimizer (progress remaining after 8 of 8 steps is 0)
    learning_rate = model.policy.optimizer.param_groups[0]["lr"]
    assert learning_rate == pytest.approx(0.002 * model._current_progress_remaining) and learning_rate < 0.002
    with pytest.raises(ValueError, match="learning_rate"):
        resolve_hyperparams(RunSpec("bdqn", overrides=dict(learning_rate="cosine_0.1")))


def test_bootstrap_ci_known_data():
    mean, low, high = bootstrap_ci([1.0, 2.0, 3.0, 4.0, 5.0])
    assert mean == 3.0 and 1.0 <= low < 3.0 < high <= 5.0
    # the sample mean's spread: roughly mean -+ 1.96 * std / sqrt(n) for a large sample
    data = np.random.default_rng(0).normal(10.0, 2.0, size=400)
    mean, low, high = bootstrap_ci(data)
    assert mean == pytest.approx(data.mean())
    assert high - low == pytest.approx(2 * 1.96 * data.std() / 20, rel=0.1)
    assert bootstrap_ci([4.0, 4.0, 4.0]) == (4.0, 4.0, 4.0)
    mean, low, high = bootstrap_ci([2.0, math.nan])
    assert mean == 2.0 and math.isnan(low) and math.isnan(high)
    assert bootstrap_ci([1.0, 5.0], seed=3) == bootstrap_ci([1.0, 5.0], seed=3)


def test_run_metrics_and_aggregate():
    rows = []
    for seed in range(3):
        for iteration in range(1, 31):
            rows.append(
                dict(
                    run_id=f"r{seed}",
                    algo="bdqn",
                    variant="v",
                    env_id="e",
                    hidden=10,
                    C=200,
                    gradient_steps=1,
                    seed=seed,
                    iteration=iteration,
                    score=-float(iteration) - 10 * seed,
                    wall_time_s=float(iteration),
                )
            )
    per_run = run_metrics(pd.DataFrame(rows))
    assert per_run["final"].tolist() == [-30.0, -40.0, -50.0]
    assert per_run["late_mean"].tolist() == [-25.0, -35.0, -45.0]  # mean of iterations 20..30
    assert per_run["best"].tolist() == [-1.0, -11.0, -21.0]
    summary = aggregate(per_run, ["variant", "hidden"], ["final", "late_mean"])
    assert len(summary) == 1 and summary["n"].iloc[0] == 3
    assert summary["final_mean"].iloc[0] == pytest.approx(-40.0)
    assert summary["late_mean_mean"].iloc[0] == pytest.approx(-35.0)
    assert summary["final_low"].iloc[0] <= -40.0 <= summary["final_high"].iloc[0]


def test_heatmap_colour_range_and_ticks():
    from research.report.plots import heatmap_figure, pyplot

    # smoke-scale scores: all far below 0 and close together
    matrix_a = np.array([[-1500.0, -1450.0, -1400.0], [-1480.0, math.nan, -1380.0]])
    matrix_b = np.array([[-1530.0, -1500.0, -1490.0], [-1520.0, -1510.0, -1490.0]])
    fig = heatmap_figure(matrix_a, matrix_b, ("a", "b"), [2, 4])
    fig.canvas.draw()
    images = [ax.get_images()[0] for ax in fig.axes[:3]]
    # the two score panels share the range of their scores; the difference panel is symmetric around 0
    assert images[0].get_clim() == images[1].get_clim() == (-1530.0, -1380.0)
    assert images[2].get_clim() == (-110.0, 110.0)
    for ax in fig.axes[:3]:
        low, high = ax.get_xlim()
        assert [t for t in ax.get_xticks() if low <= t <= high] == [1.0, 2.0, 3.0]
        assert [label.get_text() for label in ax.get_yticklabels()] == ["2", "4"]
    pyplot().close(fig)
    # one score everywhere: a unit range around it, not an empty one; no difference: (-1, 1)
    same = np.full((1, 40), -1200.0)
    fig = heatmap_figure(same, same, ("a", "b"), [8])
    fig.canvas.draw()
    images = [ax.get_images()[0] for ax in fig.axes[:3]]
    assert images[0].get_clim() == (-1200.5, -1199.5) and images[2].get_clim() == (-1.0, 1.0)
    ticks = [t for t in fig.axes[0].get_xticks() if 0.5 <= t <= 40.5]
    assert len(ticks) >= 3 and all(t == int(t) for t in ticks)
    pyplot().close(fig)


def test_machine_names_the_processor_model_and_numpy(tmp_path, monkeypatch):
    import builtins
    import platform

    from research.harness import backends

    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: X\nmodel name\t: Test CPU 9000 @ 1.0GHz\nflags\t\t: sse\n")
    real_open = builtins.open

    def fake_open(path, *args, **kwargs):
        return real_open(cpuinfo if path == "/proc/cpuinfo" else path, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", fake_open)
    assert backends.cpu_model() == "Test CPU 9000 @ 1.0GHz"
    line = backends.machine()
    assert line.startswith(f"{platform.machine()} Test CPU 9000 @ 1.0GHz, {os.cpu_count()} cores, ")
    assert f"numpy {np.__version__}, torch " in line
    # without /proc/cpuinfo (not Linux) the model is platform.processor()'s, which may be empty
    cpuinfo.unlink()
    monkeypatch.setattr(platform, "processor", lambda: "")
    assert backends.cpu_model() == ""
    assert backends.machine().startswith(f"{platform.machine()}, {os.cpu_count()} cores, ")


# --- the command's defaults and what --publish may replace -----------------------------------------------------------


@pytest.fixture
def no_runs(monkeypatch):
    """``python -m research`` without its runs: each call's name and options, and the folders it would publish."""
    from research.harness import registry

    calls: dict[str, list] = {"runs": [], "published": []}

    def run_experiment(name, only=None, parts_from=None, **options):
        calls["runs"].append(dict(name=name, only=only, **options))
        n_runs = calls.get("n_runs", len({spec.run_id for spec in registry.EXPERIMENTS[name].specs(options["profile"])}))
        return dict(n_runs=n_runs, wall_time_s=1.0, compute_time_s=1.0, figures=[], headline={})

    def publish(name, where, docs, subset=False):
        calls["published"].append((name, str(docs)))
        return []

    monkeypatch.setattr(registry, "run_experiment", run_experiment)
    monkeypatch.setattr(registry, "publish", publish)
    return calls


def _published(docs, file, **meta):
    path = docs / "data" / file
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(dict(commit="abcdef1", date="2026-12-01", **meta)))
    return path


def test_experiment_needs_a_profile_and_runs_one_job_by_default(no_runs, capsys):
    from research.harness.cli import build_parser, main
    from research.harness.registry import EXPERIMENTS

    full = len({spec.run_id for spec in EXPERIMENTS["model-complexity"].specs("full")})
    smoke = len({spec.run_id for spec in EXPERIMENTS["model-complexity"].specs("smoke")})
    assert full == 320
    with pytest.raises(SystemExit):
        main(["model-complexity"])  # a bare command would start the full protocol's 320 runs
    error = capsys.readouterr().err
    assert f"--profile is required: --profile smoke ({smoke} runs" in error and f"--profile full ({full} runs" in error
    with pytest.raises(SystemExit):
        main(["all", "--seeds", "1"])
    assert "--profile is required" in capsys.readouterr().err
    assert no_runs["runs"] == []
    assert build_parser().parse_args(["per", "--profile", "full"]).jobs == 1
    assert main(["per", "--profile", "smoke", "--no-progress"]) == 0
    assert main(["per", "--profile", "smoke", "--jobs", "3", "--no-progress"]) == 0
    assert [(run["profile"], run["jobs"]) for run in no_runs["runs"]] == [("smoke", 1), ("smoke", 3)]
    with pytest.raises(SystemExit):
        main(["per", "--profile", "smoke", "--jobs", "0"])
    assert "--jobs must be 1 or more, got 0" in capsys.readouterr().err


def test_smoke_never_publishes(no_runs, tmp_path, capsys):
    from research.harness.cli import main

    for option in ("--publish", "--publish-rerun"):
        with pytest.raises(SystemExit):
            main(["per", "--profile", "smoke", option, str(tmp_path)])
        error = capsys.readouterr().err
        assert f"{option}: the smoke profile never publishes" in error and "run with --profile full" in error
    with pytest.raises(SystemExit):
        main(["lunar-lander", "--profile", "smoke", "--only", "variant=dqn", "--publish", str(tmp_path)])
    assert "the smoke profile never publishes" in capsys.readouterr().err
    assert no_runs["runs"] == [] and not any(tmp_path.iterdir())


def test_publish_never_replaces_other_or_larger_published_data(no_runs, tmp_path, capsys):
    from research.harness.cli import main

    docs = tmp_path / "docs"
    meta = _published(docs, "per.json", profile="full", n_runs=80)
    # fewer runs than the published ones (--seeds 1: 8 of 80): refused before any run
    with pytest.raises(SystemExit):
        main(["per", "--profile", "full", "--seeds", "1", "--publish", str(docs)])
    error = capsys.readouterr().err
    assert f"{meta} (commit abcdef1, 2026-12-01) holds published data of 80 runs, these are 8" in error
    assert "pass --force to replace it" in error and no_runs["runs"] == []
    # the published data of another profile: refused too (and so a part of an experiment landing in parts)
    _published(docs, "per.json", profile="smoke", n_runs=8)
    _published(docs, "lunar-lander.json", profile="smoke", n_runs=3)
    for argv in (["per"], ["lunar-lander", "--only", "variant=dqn"]):
        with pytest.raises(SystemExit):
            main([*argv, "--profile", "full", "--publish", str(docs)])
        assert "holds published data of profile 'smoke', these runs are of profile 'full'" in capsys.readouterr().err
    assert no_runs["runs"] == [] and no_runs["published"] == []
    # on request
    assert main(["per", "--profile", "full", "--publish", str(docs), "--force", "--no-progress"]) == 0
    assert no_runs["published"] == [("per", str(docs))]
    # the same profile and as many runs or more: published
    _published(docs, "per.json", profile="full", n_runs=80)
    assert main(["per", "--profile", "full", "--publish", str(docs), "--no-progress"]) == 0
    assert len(no_runs["published"]) == 2
    with pytest.raises(SystemExit):
        main(["per", "--profile", "full", "--force"])
    assert "--force goes with --publish" in capsys.readouterr().err


def test_publish_checks_the_runs_made_by_a_follow_up(no_runs, tmp_path, capsys):
    # learning-quality's grid is chosen from its first runs: the runs are counted once made, before anything is copied
    from research.harness.cli import main

    docs = tmp_path / "docs"
    _published(docs, "learning_quality_study.json", profile="full", n_runs=290)
    no_runs["n_runs"] = 120
    with pytest.raises(SystemExit, match=r"holds published data of 290 runs, these are 120.*the runs are kept in"):
        main(["learning-quality", "--profile", "full", "--publish", str(docs), "--no-progress"])
    assert len(no_runs["runs"]) == 1 and no_runs["published"] == []
    no_runs["n_runs"] = 290
    assert main(["learning-quality", "--profile", "full", "--publish", str(docs), "--no-progress"]) == 0
    assert no_runs["published"] == [("learning-quality", str(docs))]


def test_published_files_are_not_replaced_where_writing_in_place_would_be_refused(tmp_path):
    from research.harness.registry import publish_rerun

    folder, docs = tmp_path / "per", tmp_path / "docs"
    folder.mkdir()
    (folder / "data.csv").write_text("arm,seed\nbdqn,0\n")
    (folder / "summary.json").write_text(json.dumps(dict(commit="abcdef1")))
    written = publish_rerun("per", folder, docs)
    assert [path.read_text() for path in written] == [(folder / "data.csv").read_text(), (folder / "summary.json").read_text()]
    (folder / "data.csv").write_text("arm,seed\nbdqn,1\n")
    written[0].chmod(0o444)
    with pytest.raises(PermissionError, match="read-only") as error:
        publish_rerun("per", folder, docs)
    assert error.value.filename == str(written[0]) and written[0].read_text() == "arm,seed\nbdqn,0\n"
