"""
Target-difference residuals (``residual_target``), fit-triggered merges (``merge_trigger``) and the fit metric logged at
every merge (``train/relative_fit_error``, ``train/residual_rms``): values, exactness, combinations (the save/load round
trip: tests/test_save_load.py).
"""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.env_util import make_vec_env

from sb3_bdqn import BDQN, PrioritizedReplayBuffer
from sb3_bdqn.bdqn import residual_step
from sb3_bdqn.bdqn.numpy_update import NumpyResidualUpdate
from sb3_bdqn.bdqn.residual_step import fit_of, target_difference


@pytest.fixture
def make_model(make_bdqn):
    """This file's models: one hidden layer of 16, a merge every 100 steps from step 50 on (conftest's settings)."""

    def make(env="CartPole-v1", **kwargs):
        settings = dict(policy_kwargs=dict(net_arch=[16]))
        return make_bdqn(gym.make(env) if isinstance(env, str) else env, **{**settings, **kwargs})

    return make


def _parameters(model):
    return {name: value.clone() for name, value in model.policy.state_dict().items()}


def _merge_steps(model):
    """Record the steps at which ``model.merge`` adds a member."""
    steps = []
    merge = model.merge

    def recording_merge():
        merged = merge()
        if merged:
            steps.append(model.num_timesteps)
        return merged

    model.merge = recording_merge
    return steps


def _stored(model, next_obs=False):
    buffer = model.replay_buffer
    stored = buffer.next_observations if next_obs else buffer.observations
    return th.as_tensor(stored[: buffer.size()].reshape(-1, *stored.shape[2:]))


# ------------------------------------------------------------------ options


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("residual_target", "difference"),
        ("residual_target", None),
        ("merge_trigger", "loss"),
        ("merge_fit_threshold", -0.1),
        ("merge_fit_threshold", float("nan")),
        ("merge_fit_threshold", "0.5"),
        ("merge_max_periods", 0),
        ("merge_max_periods", 2.0),
    ],
)
def test_bad_values_name_the_option(make_model, name, value):
    with pytest.raises(ValueError, match=name):
        make_model(**{name: value})


def test_target_difference_refuses_cnn_members():
    env = gym.make("CartPole-v1")
    image_env = gym.wrappers.TransformObservation(
        env,
        lambda obs: np.zeros((36, 36, 1), dtype=np.uint8),
        gym.spaces.Box(0, 255, (36, 36, 1), dtype=np.uint8),
    )
    with pytest.raises(ValueError, match="residual_target='target_difference' needs MlpPolicy"):
        BDQN("CnnPolicy", image_env, residual_target="target_difference", buffer_size=100)


# ------------------------------------------------------------------ target differences


def test_target_difference_formula():
    batch = type("Batch", (), {})()
    batch.rewards = th.tensor([[1.0], [2.0]])
    batch.dones = th.tensor([[0.0], [1.0]])
    next_target = th.tensor([[3.0, 5.0], [1.0, 0.0]])
    previous = th.tensor([[4.0, 1.0], [7.0, 7.0]])
    residual = th.tensor([[2.5, 0.0], [0.0, 0.0]])
    # the first member fits y_0 = r
    assert th.equal(target_difference(batch, next_target, None, None, 0.5, False, True), batch.rewards)
    # later ones gamma (1 - d) (max Q^T_k(s') - max Q^T_{k-1}(s')): the reward cancels
    plain = target_difference(batch, next_target, previous, None, 0.5, False, False)
    assert th.equal(plain, th.tensor([[0.5 * (5.0 - 4.0)], [0.0]]))
    # double: y_k chooses by Q~ = Q^T_k + Q^R (action 0), y_{k-1} evaluated Q^T_{k-1} at argmax Q^T_k (action 1)
    double = target_difference(batch, next_target, previous, residual, 0.5, True, False)
    assert th.equal(double, th.tensor([[0.5 * (3.0 - 1.0)], [0.0]]))
    numpy_batch = type("Batch", (), {"rewards": batch.rewards, "dones": batch.dones})()
    for double_q, expected in ((False, plain), (True, double)):
        values = target_difference(numpy_batch, next_target.numpy(), previous.numpy(), residual.numpy(), 0.5, double_q, False)
        np.testing.assert_array_equal(values, expected.numpy())


@pytest.mark.parametrize("n_envs", [1, 2])
def test_cache_keeps_the_previous_target(make_model, n_envs):
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0) if n_envs > 1 else "CartPole-v1"
    model = make_model(env, residual_target="target_difference", n_steps=3)
    model.learn(450)
    assert model.n_members == 4
    model.refresh_target_cache()
    cache = model.target_cache
    next_obs = _stored(model, next_obs=True)
    members = model.q_net_target.ensemble.member_outputs(next_obs)
    n_rows = len(next_obs)
    np.testing.assert_allclose(
        cache.previous_next_values.reshape(-1, 2)[:n_rows], members[:-1].sum(dim=0).numpy(), rtol=1e-5, atol=1e-5
    )
    np.testing.assert_allclose(cache.next_values.reshape(-1, 2)[:n_rows], members.sum(dim=0).numpy(), rtol=1e-5, atol=1e-5)
    # samples carry it
    data = model.replay_buffer.sample(32)
    previous = model.q_net_target.previous_values(data.next_observations, model.q_net_target(data.next_observations))
    th.testing.assert_close(data.previous_next_target_q, previous, rtol=1e-5, atol=1e-5)
    # not kept where the residual fits the Bellman residual
    assert make_model().target_cache.previous_next_values is None


def test_previous_values_of_the_first_members_are_zero(make_model):
    model = make_model(residual_target="target_difference")
    model.learn(150)
    assert model.n_members == 1
    model.refresh_target_cache()
    assert not model.target_cache.previous_next_values.any()


@pytest.mark.parametrize("double_q", [False, True])
def test_same_trajectory_with_and_without_cache(make_model, double_q):
    params = []
    for cache_targets in (True, False):
        model = make_model(residual_target="target_difference", double_q=double_q, cache_targets=cache_targets)
        model.learn(350)
        params.append(th.cat([p.flatten() for p in model.policy.parameters()]))
    th.testing.assert_close(params[0], params[1], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("cache_targets", [True, False])
def test_numpy_step_equals_autograd(make_model, cache_targets):
    params = []
    for numpy_update in (True, False):
        model = make_model(
            residual_target="target_difference", double_q=True, cache_targets=cache_targets, numpy_update=numpy_update
        )
        model.learn(350)
        assert (model._numpy_step() is not None) == numpy_update
        params.append(th.cat([p.flatten() for p in model.policy.parameters()]))
    th.testing.assert_close(params[0], params[1], rtol=1e-4, atol=1e-5)


def test_target_difference_with_prioritized_replay(make_model):
    model = make_model(residual_target="target_difference", replay_buffer_class=PrioritizedReplayBuffer, n_steps=2)
    model.learn(350)
    assert model.n_members == 3
    tree = model.replay_buffer._tree
    priorities = tree.get(np.arange(model.replay_buffer.size()))
    assert np.isfinite(priorities).all() and len(np.unique(priorities)) > 10  # updated from the TD errors


def test_first_member_fits_the_reward(make_model):
    model = make_model(residual_target="target_difference", learning_rate=0.0)
    model.learn(120)
    # the first member's target is y_0 = r: its fit metric measures it
    fit = model.last_fit
    assert fit is not None and fit.residual_rms == pytest.approx(1.0)  # CartPole's reward is 1


@pytest.mark.parametrize("numpy_update", [True, False])
@pytest.mark.parametrize("double_q", [False, True])
def test_training_fits_the_target_difference(make_model, monkeypatch, numpy_update, double_q):
    model = make_model(
        residual_target="target_difference",
        double_q=double_q,
        numpy_update=numpy_update,
        replay_buffer_class=PrioritizedReplayBuffer,
    )
    model.learn(250)
    assert model.n_members == 2
    batches, targets, td_errors = [], [], []
    sample = model.replay_buffer.sample
    monkeypatch.setattr(
        model.replay_buffer, "sample", lambda *args, **kwargs: batches.append(sample(*args, **kwargs)) or batches[-1]
    )
    if numpy_update:
        step = NumpyResidualUpdate.step

        def recording_step(self, activations, actions, target, *args):
            targets.append(target.copy())
            return step(self, activations, actions, target, *args)

        monkeypatch.setattr(NumpyResidualUpdate, "step", recording_step)
    else:
        huber = residual_step.LOSSES["huber"]
        monkeypatch.setitem(
            residual_step.LOSSES,
            "huber",
            lambda q, target, **kwargs: targets.append(target.numpy().copy()) or huber(q, target, **kwargs),
        )
    update = model._update_priorities
    monkeypatch.setattr(
        model,
        "_update_priorities",
        lambda indices, errors, step: td_errors.append(np.array(errors)) or update(indices, errors, step),
    )
    # the residual before the step: the step's target uses it (double_q) and its TD errors are its errors
    residual_before = [param.detach().clone() for param in model.policy.residual.parameters()]
    model.train(1, batch_size=32)
    (data,), (target,), (errors,) = batches, targets, td_errors
    with th.no_grad():
        after = [param.detach().clone() for param in model.policy.residual.parameters()]
        for param, value in zip(model.policy.residual.parameters(), residual_before, strict=True):
            param.copy_(value)
        members = model.q_net_target.ensemble.member_outputs(data.next_observations)
        current, previous = members.sum(dim=0), members[:-1].sum(dim=0)
        residual_next = model.policy.residual(data.next_observations)
        residual_q = model.policy.residual(data.observations).gather(1, data.actions.long())
        for param, value in zip(model.policy.residual.parameters(), after, strict=True):
            param.copy_(value)
    if double_q:
        next_q = current.gather(1, (current + residual_next).argmax(dim=1, keepdim=True))
        previous_q = previous.gather(1, current.argmax(dim=1, keepdim=True))
    else:
        next_q, previous_q = current.max(dim=1, keepdim=True)[0], previous.max(dim=1, keepdim=True)[0]
    expected = (1 - data.dones) * model.gamma * (next_q - previous_q)
    np.testing.assert_allclose(target, expected.numpy(), rtol=1e-4, atol=1e-5)
    assert np.abs(target).max() > 1e-3
    # prioritized replay: the TD error is the residual's error on that target
    np.testing.assert_allclose(errors.reshape(-1, 1), (residual_q - expected).numpy(), rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------------ the fit metric


def test_zero_member_has_relative_fit_error_one(make_model):
    # zero_output and a learning rate of 0: the residual stays exactly zero
    model = make_model(learning_rate=0.0, policy_kwargs=dict(net_arch=[16], residual_init="zero_output"))
    model.learn(260)
    assert model.n_members == 2
    assert model.last_fit.relative_fit_error == 1.0 and model.last_fit.residual_rms > 0
    model.learn(1, reset_num_timesteps=False)
    assert model.merge()
    assert model.logger.name_to_value["train/relative_fit_error"] == 1.0
    assert model.logger.name_to_value["train/residual_rms"] == model.last_fit.residual_rms


@pytest.mark.parametrize("residual_target", ["bellman", "target_difference"])
def test_fit_metric_on_a_tiny_problem(identity_settings, residual_target):
    model = BDQN("MlpPolicy", IdentityEnv(4), residual_target=residual_target, **identity_settings)
    fits = []
    merge = model.merge

    def recording_merge():
        merged = merge()
        if merged:
            fits.append(model.last_fit)
        return merged

    model.merge = recording_merge
    model.learn(1000)
    assert len(fits) == 4
    # gamma 0: the first member fits the reward (rms sqrt(mean(r^2)), r in {0, 1}) well
    first = fits[0]
    assert 0 <= first.relative_fit_error < 0.5 and 0.3 < first.residual_rms <= 1.0
    later = fits[1:]
    if residual_target == "bellman":
        # the Bellman residual left by the first member is small: the residual shrinks
        assert all(fit.residual_rms < 0.2 * first.residual_rms for fit in later)
        assert all(fit.relative_fit_error >= 0 for fit in later)
    else:
        # gamma 0: consecutive targets are the reward, their differences exactly 0 (0 / 0 counts as 1)
        assert all(tuple(fit) == (1.0, 0.0) for fit in later)


def test_fit_of_values():
    assert fit_of(np.zeros((3, 1)), np.array([[1.0], [2.0], [2.0]])) == (1.0, np.sqrt(3.0))
    assert fit_of(np.array([[1.0], [2.0]]), np.array([[1.0], [2.0]])).relative_fit_error == 0.0
    assert fit_of(np.zeros((2, 1)), np.zeros((2, 1))).relative_fit_error == 1.0


def test_fit_measurement_does_not_change_training(make_model, monkeypatch):
    runs = []
    for measured in (True, False):
        model = make_model()
        if not measured:
            monkeypatch.setattr(model._boosting, "measure_fit", lambda measure, step: fit_of(np.zeros(1), np.ones(1)))
        model.learn(350)
        runs.append(_parameters(model))
    for name in runs[0]:
        assert th.equal(runs[0][name], runs[1][name]), name


# ------------------------------------------------------------------ fit-triggered merges


def test_threshold_zero_merges_exactly_at_the_cap(make_model):
    model = make_model(merge_trigger="fit", merge_fit_threshold=0.0, merge_max_periods=3)
    steps = _merge_steps(model)
    model.learn(950)
    # trained from step 50: intervals end at 100, 200, ...; every third one merges
    assert steps == [300, 600, 900]
    assert model.n_members == 3


@pytest.mark.parametrize("variant", [{}, {"double_q": True, "cache_targets": False}, {"residual_target": "target_difference"}])
def test_large_threshold_is_identical_to_steps(make_model, variant):
    runs = []
    for trigger in ({}, {"merge_trigger": "fit", "merge_fit_threshold": 1e9, "merge_max_periods": 2}):
        model = make_model(**variant, **trigger)
        steps = _merge_steps(model)
        model.learn(450)
        runs.append((steps, _parameters(model)))
    assert runs[0][0] == runs[1][0] == [100, 200, 300, 400]
    for name in runs[0][1]:
        assert th.equal(runs[0][1][name], runs[1][1][name]), name


def test_postponed_merges_are_logged(make_model):
    model = make_model(merge_trigger="fit", merge_fit_threshold=0.0, merge_max_periods=4)
    model.learn(101)
    assert model.n_members == 0 and model._boosting.periods == 1
    assert model.logger.name_to_value["train/merge_skipped"] == 1
    assert model.logger.name_to_value["train/relative_fit_error"] == model.last_fit.relative_fit_error
