"""
The corrective window (``trainable_members``): the chain of targets, which members train, ``q_net_target`` between
merges, the optimizer state, refusals, loading with a smaller window, and the combinations with PER, double Q,
n-step and vec envs (the window's save/load round trip: tests/test_save_load.py).
"""

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env

from sb3_bdqn import BDQN
from sb3_bdqn.bdqn.options import check_trainable_members_policy
from sb3_bdqn.bdqn.window import chain_targets
from sb3_bdqn.common.buffers import PrioritizedReplayBuffer


@pytest.fixture
def make_model(make_bdqn):
    """This file's models: learning from step 32 on batches of 32, a merge every 50 steps, a hidden layer of 16."""

    def make(**kwargs):
        settings = dict(learning_starts=32, batch_size=32, target_update_interval=50, policy_kwargs=dict(net_arch=[16]))
        return make_bdqn(gym.make("CartPole-v1"), **{**settings, **kwargs})

    return make


def flat(module: th.nn.Module) -> th.Tensor:
    return th.cat([param.detach().reshape(-1) for param in module.parameters()]).clone()


OBS = th.randn(64, 4, generator=th.Generator().manual_seed(3))


# ------------------------------------------------------------------ the chain of targets


class Batch:
    def __init__(self, actions, rewards, dones):
        self.actions, self.rewards, self.dones = actions, rewards, dones


def test_chain_targets_of_three_members_by_hand():
    """Frozen sum F, window member W, residual R: W fits the residual of F, R that of F + nu * W."""
    batch = Batch(th.tensor([[0], [1]]), th.tensor([[1.0], [-2.0]]), th.tensor([[0.0], [1.0]]))
    frozen, next_frozen = th.tensor([[1.0, 2.0], [3.0, 0.0]]), th.tensor([[0.5, 4.0], [1.0, 2.0]])
    window, next_window = th.tensor([[0.2, -1.0], [1.0, 1.0]]), th.tensor([[3.0, -1.0], [0.0, 5.0]])
    residual, next_residual = th.tensor([[9.0, 9.0], [9.0, 9.0]]), th.tensor([[0.0, 10.0], [-10.0, 0.0]])
    gamma, nu = 0.9, 0.5
    prefixes, targets = chain_targets(
        batch, frozen, next_frozen, [window, residual], [next_window, next_residual], gamma, False, nu
    )
    # W: r + gamma (1 - d) max_a' F(s', a') - F(s, a)
    th.testing.assert_close(prefixes[0], th.tensor([[1.0], [0.0]]))
    th.testing.assert_close(targets[0], th.tensor([[1.0 + 0.9 * 4.0 - 1.0], [-2.0 - 0.0]]))
    # R: with Q^T = F + nu * W; max_a' Q^T(s') = max(0.5 + 1.5, 4 - 0.5) = 3.5 for the first sample
    th.testing.assert_close(prefixes[1], th.tensor([[1.1], [0.5]]))
    th.testing.assert_close(targets[1], th.tensor([[1.0 + 0.9 * 3.5 - 1.1], [-2.0 - 0.5]]))
    # double Q: link j chooses a' by Q_{<j} + W_j and evaluates it by Q_{<j}
    _, double = chain_targets(batch, frozen, next_frozen, [window, residual], [next_window, next_residual], gamma, True, nu)
    # W chooses argmax(F + W)(s') = argmax(3.5, 3.0) = 0: F(s', 0) = 0.5
    th.testing.assert_close(double[0], th.tensor([[1.0 + 0.9 * 0.5 - 1.0], [-2.0]]))
    # R chooses argmax(Q^T + R)(s') = argmax(2.0, 13.5) = 1: Q^T(s', 1) = 3.5
    th.testing.assert_close(double[1], th.tensor([[1.0 + 0.9 * 3.5 - 1.1], [-2.0 - 0.5]]))
    # one member (no window): Algorithm 2's Bellman residual
    _, alone = chain_targets(batch, frozen, next_frozen, [residual], [next_residual], gamma, False, nu)
    th.testing.assert_close(alone[0], th.tensor([[1.0 + 0.9 * 4.0 - 1.0], [-2.0 - 0.0]]))


# ------------------------------------------------------------------ which members train


def test_default_is_one_and_equals_algorithm_2(make_model):
    default = make_model().learn(260)  # each model learns right after it is made: they draw from the global generators
    explicit = make_model(trainable_members=1).learn(260)
    assert default.trainable_members == 1
    assert len(default.policy.window) == len(explicit.policy.window) == 0
    assert default.n_members == explicit.n_members == 5
    assert th.equal(flat(default.policy), flat(explicit.policy))


def test_window_of_two_keeps_the_previous_residual_training(make_model):
    model = make_model(trainable_members=2)
    model.learn(160)  # merges at 50, 100 and 150: the last merged member is in the window, two are frozen
    window, ensemble = model.policy.window, model.q_net_target.ensemble
    assert (model.n_members, len(window), ensemble.n_members) == (3, 1, 2)
    assert not any(param.requires_grad for param in ensemble.parameters())
    frozen_before, window_before, residual_before = flat(ensemble), flat(window[0]), flat(model.policy.residual)
    model.learn(39, reset_num_timesteps=False)  # steps 160-199: no merge
    assert model.n_members == 3
    assert th.equal(flat(ensemble), frozen_before)
    assert not th.equal(flat(window[0]), window_before)
    assert not th.equal(flat(model.policy.residual), residual_before)
    # the merge at 200: the member of the window freezes with its trained values; the residual joins the window
    leaving, residual = copy.deepcopy(window[0]), copy.deepcopy(model.policy.residual)
    model.learn(1, reset_num_timesteps=False)
    assert (model.n_members, len(window), ensemble.n_members) == (4, 1, 3)
    with th.no_grad():
        th.testing.assert_close(ensemble.member_outputs(OBS)[2], leaving(OBS))
        th.testing.assert_close(ensemble.member_outputs(OBS)[:2].sum(0), ensemble(OBS) - leaving(OBS))
    # the new window member started from the merged residual and took one gradient step since
    assert not th.equal(flat(window[0]), flat(residual))
    assert th.allclose(flat(window[0]), flat(residual), atol=1e-2)


@pytest.mark.parametrize("trainable_members", [1, 2])
def test_q_net_target_between_merges(make_model, trainable_members):
    model = make_model(trainable_members=trainable_members)
    model.learn(160)
    with th.no_grad():
        before = model.q_net_target(OBS)
    model.learn(30, reset_num_timesteps=False)  # no merge
    with th.no_grad():
        after = model.q_net_target(OBS)
    assert th.equal(before, after) == (trainable_members == 1)
    with th.no_grad():
        # q_net_target is the sum of every member but the residual; acting uses it plus the residual
        window_sum = sum(member(OBS) for member in model.policy.window) if trainable_members > 1 else 0
        th.testing.assert_close(after, model.q_net_target.ensemble(OBS) + window_sum)
        th.testing.assert_close(model.q_net(OBS), after + model.policy.residual(OBS))


def test_merge_moves_the_residual_and_its_optimizer_state(make_model):
    model = make_model(trainable_members=3)
    model.learn(49)
    residual_values = flat(model.policy.residual)
    moments = [model.policy.optimizer.state[param]["exp_avg"].clone() for param in model.policy.residual.parameters()]
    model.merge()
    member = model.policy.window[0]
    assert th.equal(flat(member), residual_values)
    for param, moment in zip(member.parameters(), moments, strict=True):
        assert th.equal(model.policy.optimizer.state[param]["exp_avg"], moment)
    # reset_optimizer (the default): the new residual starts with a fresh state; one optimizer over the window
    assert all(param not in model.policy.optimizer.state for param in model.policy.residual.parameters())
    assert model.policy.optimizer.param_groups[0]["params"] == model.policy.trainable_parameters()
    assert len(model.policy.trainable_parameters()) == 8


def test_shrinkage_scales_the_window_members(make_model):
    model = make_model(trainable_members=2, policy_kwargs=dict(net_arch=[16], shrinkage=0.5))
    model.learn(120)
    with th.no_grad():
        expected = model.q_net_target.ensemble(OBS) + 0.5 * model.policy.window[0](OBS)
        th.testing.assert_close(model.q_net_target(OBS), expected)


def test_max_members_counts_the_window_and_keeps_it_training(make_model):
    model = make_model(trainable_members=3, max_members=2)
    with pytest.warns(UserWarning, match="max_members=2"):
        model.learn(200)
    assert model.n_members == 2 and len(model.policy.window) == 2 and model.q_net_target.ensemble.n_members == 0
    before = flat(model.policy.window[0])
    model.learn(30, reset_num_timesteps=False)
    assert not th.equal(before, flat(model.policy.window[0]))


def test_residual_schedule_with_a_window(make_model):
    model = make_model(trainable_members=2, residual_schedule={"type": "geometric", "factor": 0.5, "min": 2})
    model.learn(210)  # four merges
    assert model.q_net_target.ensemble.member_widths == [[16], [8], [4]]
    assert model.policy.window[0][0].out_features == 2 and model.q_net.residual_arch == [2]
    assert model.policy.optimizer.param_groups[0]["params"] == model.policy.trainable_parameters()


def test_boosting_stop_with_a_window(make_model):
    model = make_model(trainable_members=2, boosting_stop={"criterion": "bellman", "patience": 1, "min_members": 1})
    with pytest.warns(UserWarning, match="boosting stopped"):
        model.learn(600)
    assert model.boosting_stopped_at is not None and len(model.policy.window) == 1
    members = model.n_members
    before = flat(model.policy.window[0])
    model.learn(30, reset_num_timesteps=False)
    assert model.n_members == members and not th.equal(before, flat(model.policy.window[0]))


# ------------------------------------------------------------------ combinations


def test_per_double_q_n_steps_vec_env(make_bdqn):
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = make_bdqn(
        env,
        trainable_members=2,
        double_q=True,
        n_steps=3,
        replay_buffer_class=PrioritizedReplayBuffer,
        learning_starts=32,
        batch_size=32,
        target_update_interval=50,
        policy_kwargs=dict(net_arch=[16]),
    )
    model.learn(160)
    assert model.n_members == 3 and len(model.policy.window) == 1
    before = flat(model.policy.window[0])
    model.learn(20, reset_num_timesteps=False)
    assert not th.equal(before, flat(model.policy.window[0]))
    # the priorities are the residual's TD errors, one per sampled transition
    priorities = model.replay_buffer.priorities[: model.replay_buffer.size()]
    assert len(np.unique(priorities)) > 10


@pytest.mark.parametrize("trainable_members", [2, 3])
def test_cached_targets_of_a_window_are_the_frozen_members_and_train_as_without(make_model, trainable_members):
    cached = make_model(trainable_members=trainable_members, cache_targets=True).learn(260)
    uncached = make_model(trainable_members=trainable_members, cache_targets=False).learn(260)
    assert cached.target_cache is not None and uncached.target_cache is None
    assert cached.n_members == uncached.n_members == 5 and len(cached.policy.window) == trainable_members - 1
    # the cache holds the frozen members' sum (Q^T without the window's members) of every stored transition
    cache, buffer = cached.target_cache, cached.replay_buffer
    cache.refresh()
    size = buffer.size()
    with th.no_grad():
        frozen = cached.q_net_target.ensemble(th.as_tensor(buffer.observations[:size, 0]))
        next_frozen = cached.q_net_target.ensemble(th.as_tensor(buffer.next_observations[:size, 0]))
    th.testing.assert_close(th.as_tensor(cache.values[:size, 0]), frozen, atol=1e-5, rtol=1e-5)
    th.testing.assert_close(th.as_tensor(cache.next_values[:size, 0]), next_frozen, atol=1e-5, rtol=1e-5)
    # the same batches and targets, up to rounding: the same training
    th.testing.assert_close(flat(cached.policy), flat(uncached.policy), atol=1e-4, rtol=1e-4)
    # the chain is trained with autograd (the NumPy update trains one plain MLP)
    assert cached._chain_step._chosen is None
    plain = make_model()  # trainable_members=1 keeps the NumPy update
    plain.learn(60)
    assert plain.target_cache is not None and plain._numpy_step() is not None


def test_the_fit_metric_of_a_window_s_residual_is_against_the_whole_q_t(make_model):
    from sb3_bdqn.bdqn.residual_step import fit_of, member_fit

    model = make_model(trainable_members=2, cache_targets=False).learn(160)
    batch = model.replay_buffer.sample(64)
    fit = member_fit(model.policy, batch, model.gamma, model._step_settings())
    with th.no_grad():  # y_K = r + gamma (1 - d) max_a' Q^T(s', a') - Q^T(s, a), Q^T with the window's member
        target, next_target = model.q_net_target(batch.observations), model.q_net_target(batch.next_observations)
        y = batch.rewards + model.gamma * (1 - batch.dones) * next_target.max(dim=1, keepdim=True).values
        y = y - target.gather(1, batch.actions.long())
        residual_q = model.policy.residual(batch.observations).gather(1, batch.actions.long())
    expected = fit_of(residual_q.numpy(), y.numpy())
    assert fit.relative_fit_error == pytest.approx(expected.relative_fit_error, rel=1e-5)
    assert fit.residual_rms == pytest.approx(expected.residual_rms, rel=1e-5)


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True, None])
def test_bad_values_are_refused(make_model, bad):
    with pytest.raises(ValueError, match="trainable_members must be an integer >= 1"):
        make_model(trainable_members=bad)


class ImageEnv(gym.Env):
    observation_space = gym.spaces.Box(0, 255, (1, 36, 36), np.uint8)
    action_space = gym.spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def test_cnn_policy_is_refused(make_bdqn):
    with pytest.raises(ValueError, match="trainable_members=2 needs MlpPolicy or MultiInputPolicy over vector"):
        make_bdqn(ImageEnv(), policy="CnnPolicy", trainable_members=2, policy_kwargs=dict(net_arch=[8]))


def test_members_that_are_not_mlps_are_refused():
    class Policy:
        residual_is_mlp = False
        q_net = None

    with pytest.raises(ValueError, match="trainable_members=2 needs MlpPolicy"):
        check_trainable_members_policy(2, Policy())
    check_trainable_members_policy(1, Policy())


# ------------------------------------------------------------------ loading with another window


def test_load_with_a_smaller_window_freezes_at_the_next_merge(make_model, tmp_path):
    model = make_model(trainable_members=3)
    model.learn(130)
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip", env=gym.make("CartPole-v1"), trainable_members=1)
    assert len(loaded.policy.window) == 2 and loaded.target_cache is not None
    with th.no_grad():
        before = loaded.q_net(OBS)
    loaded.set_logger(model.logger)
    loaded.merge()  # the window and the residual freeze into the ensemble
    assert (loaded.n_members, len(loaded.policy.window), loaded.q_net_target.ensemble.n_members) == (3, 0, 3)
    with th.no_grad():
        th.testing.assert_close(loaded.q_net_target(OBS), before)
    assert loaded.policy.optimizer.param_groups[0]["params"] == list(loaded.policy.residual.parameters())


def test_window_refuses_target_differences() -> None:
    with pytest.raises(ValueError, match=r"residual_target='target_difference' cannot be combined with trainable_members=2"):
        BDQN("MlpPolicy", "CartPole-v1", trainable_members=2, residual_target="target_difference")
