import functools

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_bdqn.bdqn.residual_step import bellman_residual
from sb3_bdqn.common.buffers import PrioritizedReplayBuffer


@pytest.fixture
def make_model(make_bdqn):
    """This file's models: the small settings with prioritized replay, a buffer of 1,000 and one hidden layer of 16."""
    return functools.partial(
        make_bdqn, buffer_size=1000, replay_buffer_class=PrioritizedReplayBuffer, policy_kwargs=dict(net_arch=[16])
    )


@pytest.mark.parametrize("cache_targets", [True, False])
@pytest.mark.parametrize("double_q", [False, True])
def test_bdqn_per_learns_identity(make_bdqn, identity_env, identity_settings, cache_targets, double_q):
    model = make_bdqn(
        identity_env,
        cache_targets=cache_targets,
        double_q=double_q,
        replay_buffer_class=PrioritizedReplayBuffer,
        replay_buffer_kwargs=dict(alpha=0.6, beta=0.4),
        **identity_settings,
    )
    model.learn(3000)
    mean_reward, _ = evaluate_policy(model, IdentityEnv(4), n_eval_episodes=10, deterministic=True)
    assert mean_reward >= 90
    # beta annealed towards 1 over training
    assert model.replay_buffer.beta == pytest.approx(0.4 + 0.6 * (1 - model._current_progress_remaining))


def test_priorities_are_the_new_errors_of_the_batch(make_model):
    model = make_model()
    model.learn(300)
    buffer = model.replay_buffer
    np.random.seed(0)
    data = buffer.sample(16)
    with th.no_grad():
        _, y = bellman_residual(data, data.target_q, data.next_target_q, None, model.gamma, model.double_q)
        residual_q = model.policy.residual(data.observations).gather(1, data.actions.long())
    expected = (np.abs((residual_q - y).numpy().ravel()) + buffer.eps) ** buffer.alpha
    # train() draws the same batch again with the same NumPy state
    np.random.seed(0)
    model.train(gradient_steps=1, batch_size=16)
    got = buffer.priorities.reshape(-1)[data.indices]
    # duplicates in a batch: the last write wins, and the values match those computed before the step
    np.testing.assert_allclose(got, expected, rtol=1e-5)


def test_importance_weights_scale_the_loss(make_model, monkeypatch):
    model = make_model()
    model.learn(200)
    buffer = model.replay_buffer
    sample = buffer.sample

    def zero_weights(*args, **kwargs):
        data = sample(*args, **kwargs)
        return data._replace(weights=th.zeros_like(data.weights))

    monkeypatch.setattr(buffer, "sample", zero_weights)
    before = [p.detach().clone() for p in model.policy.residual.parameters()]
    model.policy.optimizer.state.clear()
    model.train(gradient_steps=3, batch_size=16)
    # all weights zero: zero gradients, Adam leaves the parameters unchanged
    for a, b in zip(before, model.policy.residual.parameters(), strict=True):
        assert th.equal(a, b)


@pytest.mark.parametrize("n_envs", [1, 2])
def test_bdqn_per_multi_env_n_step_and_cache(make_model, n_envs):
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0)
    model = make_model(env, n_steps=3)
    assert model.replay_buffer.n_steps == 3
    model.learn(600)
    assert model.n_members == 6
    model.refresh_target_cache()  # the newest transitions' values are computed lazily
    data = model.replay_buffer.sample(32)
    with th.no_grad():
        th.testing.assert_close(data.target_q, model.q_net_target(data.observations), rtol=1e-5, atol=1e-5)
        th.testing.assert_close(data.next_target_q, model.q_net_target(data.next_observations), rtol=1e-5, atol=1e-5)
    # every stored (position, env) pair has a priority
    assert np.all(model.replay_buffer.priorities[: model.replay_buffer.size()] > 0)
