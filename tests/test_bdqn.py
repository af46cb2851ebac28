import functools

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_bdqn import BDQN
from sb3_bdqn.bdqn.residual_step import bellman_residual


@pytest.fixture
def make_model(make_bdqn):
    """This file's models: the small settings with one hidden layer of 16."""
    return functools.partial(make_bdqn, policy_kwargs=dict(net_arch=[16]))


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("double_q", [False, True])
@pytest.mark.parametrize("net_arch", [[], [8], [8, 6]])
def test_run_and_merge_count(make_model, n_envs, double_q, net_arch):
    # CartPole-v1 has a TimeLimit: truncations are handled as SB3 does
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0)
    model = make_model(env, learning_starts=0, double_q=double_q, policy_kwargs=dict(net_arch=net_arch))
    model.learn(1000)
    # a merge every 100 environment steps, counted over all envs
    assert model.num_timesteps == 1000
    assert model.n_members == model.policy.n_members == 10
    assert model.q_net_target.n_members == 10


def test_no_merge_of_untrained_residual(make_model):
    model = make_model(learning_starts=250, train_freq=1, target_update_interval=100)
    model.learn(1000)
    # boundaries at 100 and 200 come before the first gradient step (step 251): skipped
    assert model.n_members == 8


def test_aliases_like_dqn(make_model):
    model = make_model()
    assert model.q_net is model.policy.q_net
    assert model.q_net_target is model.policy.q_net_target
    obs = th.randn(6, 4)
    with th.no_grad():
        th.testing.assert_close(model.q_net(obs), model.q_net_target(obs) + model.policy.residual(obs))
    # only the residual is optimised
    optimised = {id(p) for group in model.policy.optimizer.param_groups for p in group["params"]}
    assert optimised == {id(p) for p in model.policy.residual.parameters()}


def test_identity_env_learns(make_bdqn, identity_env, identity_settings):
    model = make_bdqn(identity_env, **identity_settings)
    model.learn(3000)
    mean_reward, _ = evaluate_policy(model, IdentityEnv(4), n_eval_episodes=10, deterministic=True)
    assert mean_reward >= 90
    assert model.n_members >= 10


@pytest.mark.parametrize("residual_init", ["default", "zero_output"])
@pytest.mark.parametrize("net_arch", [[8], [8, 8]])
def test_merge_is_exact(make_model, residual_init, net_arch):
    model = make_model(policy_kwargs=dict(net_arch=net_arch, residual_init=residual_init))
    obs = th.randn(64, 4)
    for _ in range(20):
        model.learn(100, reset_num_timesteps=False)
        with th.no_grad():
            before = model.q_net(obs)
        model.policy.merge()
        with th.no_grad():
            th.testing.assert_close(model.q_net_target(obs), before, rtol=1e-5, atol=1e-5)
            if residual_init == "zero_output":
                # a zero output layer: Q~ is continuous across the merge
                th.testing.assert_close(model.q_net(obs), before, rtol=1e-5, atol=1e-5)
                assert th.count_nonzero(model.policy.residual(obs)) == 0


def test_default_init_restarts_the_residual(make_model):
    model = make_model()
    model.learn(300)
    residual_before = [p.detach().clone() for p in model.policy.residual.parameters()]
    model.policy.merge()
    residual_after = list(model.policy.residual.parameters())
    assert all(not th.equal(a, b) for a, b in zip(residual_before, residual_after, strict=True))


def test_merged_members_unchanged_by_train(make_model):
    model = make_model()
    model.learn(350)
    assert model.n_members == 3
    frozen = {name: p.detach().clone() for name, p in model.q_net_target.named_parameters()}
    residual = [p.detach().clone() for p in model.policy.residual.parameters()]
    model.train(gradient_steps=20, batch_size=16)
    assert all(not p.requires_grad for p in model.q_net_target.parameters())
    for name, param in model.q_net_target.named_parameters():
        assert th.equal(param, frozen[name]), name
    assert any(not th.equal(a, b) for a, b in zip(residual, model.policy.residual.parameters(), strict=True))
    assert not model.q_net_target.training


@pytest.mark.parametrize("reset_optimizer", [True, False])
def test_optimizer_state_at_merge(make_model, reset_optimizer):
    model = make_model(policy_kwargs=dict(net_arch=[8], reset_optimizer=reset_optimizer))
    model.learn(150)
    assert len(model.policy.optimizer.state) > 0
    lr = model.policy.optimizer.param_groups[0]["lr"]
    model.policy.merge()
    assert (len(model.policy.optimizer.state) == 0) == reset_optimizer
    assert model.policy.optimizer.param_groups[0]["lr"] == lr


def _batch(model: BDQN, batch_size: int = 8, dones=None) -> ReplayBufferSamples:
    gen = th.Generator().manual_seed(1)
    obs = th.randn(batch_size, 4, generator=gen)
    next_obs = th.randn(batch_size, 4, generator=gen)
    actions = th.randint(0, 2, (batch_size, 1), generator=gen)
    rewards = th.randn(batch_size, 1, generator=gen)
    dones = th.zeros(batch_size, 1) if dones is None else dones
    return ReplayBufferSamples(obs, actions, next_obs, dones, rewards)


@pytest.mark.parametrize("double_q", [False, True])
def test_bellman_residual_target(make_model, double_q):
    model = make_model(double_q=double_q, gamma=0.9)
    model.learn(300)
    data = _batch(model, dones=th.tensor([[0.0], [1.0]] * 4))
    with th.no_grad():
        target_q, y = bellman_residual(
            data,
            model.q_net_target(data.observations),
            model.q_net_target(data.next_observations),
            model.policy.residual(data.next_observations),
            model.gamma,
            model.double_q,
        )
        q_t = model.q_net_target(data.observations).gather(1, data.actions)
        next_q_t = model.q_net_target(data.next_observations)
        if double_q:
            choice = model.q_net(data.next_observations).argmax(dim=1, keepdim=True)
            next_v = next_q_t.gather(1, choice)
        else:
            next_v = next_q_t.max(dim=1, keepdim=True)[0]
    expected = data.rewards + 0.9 * (1 - data.dones) * next_v - q_t
    th.testing.assert_close(target_q, q_t)
    th.testing.assert_close(y, expected)
    # terminal transitions: y = r - Q^T(s, a) (Algorithm 2, line 9)
    th.testing.assert_close(y[1::2], (data.rewards - q_t)[1::2])


@pytest.mark.parametrize("double_q", [False, True])
@pytest.mark.parametrize("n_step_discounts", [False, True])
def test_numpy_bellman_residual_equals_torch(make_model, double_q, n_step_discounts):
    model = make_model(double_q=double_q, gamma=0.9)
    model.learn(300)
    data = _batch(model, dones=th.tensor([[0.0], [1.0]] * 4))
    discounts = th.tensor([[0.9], [0.81], [0.729], [0.9]] * 2) if n_step_discounts else model.gamma
    with th.no_grad():
        args = (
            data,
            model.q_net_target(data.observations),
            model.q_net_target(data.next_observations),
            model.policy.residual(data.next_observations),
            discounts,
        )
        numpy_args = (data, *(values.numpy() for values in args[1:4]), discounts, double_q)
        for expected, got in zip(bellman_residual(*args, double_q), bellman_residual(*numpy_args), strict=True):
            th.testing.assert_close(th.from_numpy(got), expected)


def test_first_residual_fits_the_reward(make_model):
    # Before the first merge Q^T is the empty sum: y = r
    model = make_model()
    data = _batch(model)
    zeros = model.q_net_target(data.observations)
    _, y = bellman_residual(data, zeros, zeros, None, model.gamma, model.double_q)
    assert model.n_members == 0
    th.testing.assert_close(y, data.rewards)


def test_logged_values(make_model, tmp_path):
    model = make_model()
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(600, log_interval=1)
    model.logger.dump(model.num_timesteps)
    import csv

    with open(tmp_path / "progress.csv") as file:
        rows = list(csv.DictReader(file))
    keys = set(rows[0])
    for key in (
        "train/loss",
        "train/bellman_residual",
        "train/n_members",
        "train/q_value",
        "train/merge_time_ms",
        "rollout/exploration_rate",
    ):
        assert key in keys, key
    n_members = [float(row["train/n_members"]) for row in rows if row["train/n_members"]]
    assert n_members == sorted(n_members) and n_members[-1] == model.n_members


def test_callbacks_and_progress_bar(make_model, tmp_path):
    model = make_model()
    eval_callback = EvalCallback(
        make_vec_env("CartPole-v1", n_envs=1), eval_freq=100, n_eval_episodes=2, log_path=str(tmp_path)
    )
    checkpoint = CheckpointCallback(save_freq=200, save_path=str(tmp_path / "ckpt"), name_prefix="bdqn")
    model.learn(400, callback=[eval_callback, checkpoint], progress_bar=True)
    assert len(np.load(tmp_path / "evaluations.npz")["timesteps"]) == 4
    saved = sorted((tmp_path / "ckpt").glob("*.zip"))
    assert len(saved) == 2
    loaded = BDQN.load(saved[-1])
    assert loaded.n_members == 3


def test_dict_observations(make_model):
    env = gym.make("CartPole-v1")
    env = gym.wrappers.TransformObservation(
        env,
        lambda obs: {"position": obs[:2], "velocity": obs[2:]},
        spaces.Dict(
            {
                "position": spaces.Box(-np.inf, np.inf, (2,), np.float32),
                "velocity": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            }
        ),
    )
    model = make_model(env, "MultiInputPolicy")
    model.learn(300)
    assert model.n_members == 3
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert action.shape == ()


def test_n_step_returns_use_the_n_step_buffer(make_model):
    from sb3_bdqn.common.indexed_buffers import IndexedReplayBuffer

    model = make_model(n_steps=3, gamma=0.9)
    assert isinstance(model.replay_buffer, IndexedReplayBuffer) and model.replay_buffer.n_steps == 3
    model.learn(300)
    data = model.replay_buffer.sample(32)
    assert data.discounts is not None
    # discounts are gamma ** k with k <= 3 steps (fewer at an episode end)
    assert {round(float(d), 5) for d in data.discounts.numpy().ravel()} <= {0.9, 0.81, 0.729}
    assert model.n_members == 3


def test_tensorboard_shows_members_merging(make_model, tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    model = make_model(tensorboard_log=str(tmp_path), target_update_interval=100)
    model.learn(1000, log_interval=1)
    events = EventAccumulator(str(next((tmp_path / "BDQN_1").glob("events.*"))))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"train/n_members", "train/bellman_residual", "train/loss", "train/q_value", "rollout/exploration_rate"} <= tags
    members = [event.value for event in events.Scalars("train/n_members")]
    assert members == sorted(members) and members[-1] >= 5


@pytest.mark.parametrize("shrinkage", [0.5, 0.1])
def test_shrinkage_scales_each_merged_member(make_model, shrinkage):
    model = make_model(policy_kwargs=dict(net_arch=[8, 8], shrinkage=shrinkage))
    model.learn(250)
    obs = th.randn(32, 4)
    with th.no_grad():
        target_before, residual = model.q_net_target(obs), model.policy.residual(obs)
        model.policy.merge()
        # Q^T <- Q^T + nu * Q^R exactly
        th.testing.assert_close(model.q_net_target(obs), target_before + shrinkage * residual, rtol=1e-5, atol=1e-5)
    assert model.policy.shrinkage == shrinkage
    # the cache follows the shrunk member too
    model.learn(200, reset_num_timesteps=False)
    model.refresh_target_cache()  # the newest transitions' values are computed lazily
    data = model.replay_buffer.sample(32)
    with th.no_grad():
        th.testing.assert_close(data.target_q, model.q_net_target(data.observations), rtol=1e-5, atol=1e-5)


def test_warm_start_keeps_hidden_layers_and_zeroes_the_output(make_model):
    model = make_model(policy_kwargs=dict(net_arch=[8, 8], residual_init="warm_start"))
    linears = [m for m in model.policy.residual if isinstance(m, th.nn.Linear)]
    assert th.count_nonzero(linears[-1].weight) == 0
    model.learn(250)
    hidden = [linear.weight.detach().clone() for linear in linears[:-1]]
    obs = th.randn(16, 4)
    with th.no_grad():
        before = model.q_net(obs)
    model.policy.merge()
    for weight, linear in zip(hidden, linears[:-1], strict=True):
        assert th.equal(weight, linear.weight)
    assert th.count_nonzero(linears[-1].weight) == 0 and th.count_nonzero(linears[-1].bias) == 0
    with th.no_grad():
        th.testing.assert_close(model.q_net(obs), before, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("loss", ["huber", "mse"])
def test_loss_option(make_model, loss, monkeypatch):
    from torch.nn import functional as F

    called = []
    original = {"huber": F.smooth_l1_loss, "mse": F.mse_loss}[loss]
    from sb3_bdqn.bdqn import residual_step

    monkeypatch.setitem(residual_step.LOSSES, loss, lambda *a, **k: called.append(loss) or original(*a, **k))
    # autograd's step (the NumPy step's losses are compared with these in test_numpy_update.py)
    model = make_model(loss=loss, numpy_update=False)
    model.learn(100)
    assert called and set(called) == {loss}
