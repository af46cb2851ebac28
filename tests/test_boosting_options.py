"""
Residual schedules, early stopping of boosting and shrinkage (docs/beyond_the_thesis.md): mechanics, exactness,
smoke runs (their save/load round trips: tests/test_save_load.py).
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn

from sb3_bdqn.bdqn.boosting import BoostingStop, scheduled_arch
from sb3_bdqn.bdqn.policies import FusedEnsemble


@pytest.fixture
def make_model(make_bdqn):
    """This file's models: learning from step 32 on batches of 32, a merge every 40 steps, hidden layers of 32 and 16."""

    def make(**kwargs):
        settings = dict(learning_starts=32, batch_size=32, target_update_interval=40, policy_kwargs=dict(net_arch=[32, 16]))
        return make_bdqn(gym.make("CartPole-v1"), **{**settings, **kwargs})

    return make


def stored_observations(model):
    return th.as_tensor(model.replay_buffer.observations[: model.replay_buffer.size(), 0])


# ------------------------------------------------------------------ the schedule


def test_geometric_schedule_sizes():
    schedule = {"type": "geometric", "factor": 0.5, "min": 3}
    sizes = [scheduled_arch(schedule, [64, 20], k) for k in range(6)]
    assert sizes == [[64, 20], [32, 10], [16, 5], [8, 3], [4, 3], [3, 3]]
    # the floor never exceeds the first residual's size
    assert scheduled_arch({"type": "geometric", "factor": 0.5, "min": 8}, [4], 3) == [4]
    assert scheduled_arch(None, [7, 5], 10) == [7, 5]


def test_bellman_schedule_sizes():
    schedule = {"type": "bellman", "min": 2}
    assert scheduled_arch(schedule, [40], 5, bellman_ratio=0.25) == [10]
    assert scheduled_arch(schedule, [40], 5, bellman_ratio=3.0) == [40]  # never larger than net_arch
    assert scheduled_arch(schedule, [40], 5, bellman_ratio=0.0) == [2]
    assert scheduled_arch({"type": "bellman", "power": 2.0}, [40], 1, bellman_ratio=0.5) == [10]
    assert scheduled_arch(schedule, [40], 1, bellman_ratio=None) == [40]


@pytest.mark.parametrize(
    "schedule",
    [
        "geometric",
        {"type": "linear"},
        {"type": "geometric"},
        {"type": "geometric", "factor": 0.0},
        {"type": "geometric", "factor": 1.5},
        {"type": "geometric", "factor": 0.9, "min": 0},
        {"type": "geometric", "factor": 0.9, "min": 2.5},
        {"type": "geometric", "factor": 0.9, "floor": 2},
        {"type": "bellman", "power": -1},
    ],
)
def test_bad_residual_schedule(make_model, schedule):
    with pytest.raises(ValueError, match="residual_schedule"):
        make_model(residual_schedule=schedule)


@pytest.mark.parametrize(
    "stop",
    [
        "bellman",
        {"criterion": "returns"},
        {"criterion": "bellman", "patience": 0},
        {"criterion": "bellman", "tol": 1.0},
        {"criterion": "bellman", "tol": -0.1},
        {"criterion": "bellman", "min_members": -1},
        {"criterion": "bellman", "wait": 3},
    ],
)
def test_bad_boosting_stop(make_model, stop):
    with pytest.raises(ValueError, match="boosting_stop"):
        make_model(boosting_stop=stop)


def test_schedule_refuses_warm_start(make_model):
    with pytest.raises(ValueError, match="warm_start"):
        make_model(
            residual_schedule={"type": "geometric", "factor": 0.5},
            policy_kwargs=dict(net_arch=[8], residual_init="warm_start"),
        )


# ------------------------------------------------------------------ members of several widths


def _mlp(widths, seed, input_dim=5, n_outputs=3):
    th.manual_seed(seed)
    return nn.Sequential(*create_mlp(input_dim, n_outputs, widths))


@pytest.mark.parametrize("arch", [[6], [6, 4]])
def test_mixed_widths_forward_is_the_sum_of_members(arch):
    ensemble = FusedEnsemble(5, 3, arch)
    widths = [arch, [max(1, w // 2) for w in arch], arch, [w + 3 for w in arch], [max(1, w // 2) for w in arch]]
    members = [_mlp(w, seed) for seed, w in enumerate(widths)]
    scales = [1.0, 0.5, 1.0, 0.25, 1.0]
    for member, scale in zip(members, scales, strict=True):
        ensemble.append(member, scale=scale, other_widths=True)
    assert ensemble.n_members == 5
    assert ensemble.member_widths == widths
    assert len(ensemble.groups) == 2  # one group per other architecture, not per member
    features = th.randn(11, 5)
    expected = sum(scale * member(features) for member, scale in zip(members, scales, strict=True))
    th.testing.assert_close(ensemble(features), expected, rtol=1e-5, atol=1e-5)
    outputs = ensemble.member_outputs(features)
    for index, (member, scale) in enumerate(zip(members, scales, strict=True)):
        th.testing.assert_close(outputs[index], scale * member(features), rtol=1e-5, atol=1e-5)
        # member_state in merge order, nn.Linear layout
        linears = [m for m in member.modules() if isinstance(m, nn.Linear)]
        for (weight, bias), linear in zip(ensemble.member_state(index)[:-1], linears[:-1], strict=True):
            th.testing.assert_close(weight, linear.weight)
            th.testing.assert_close(bias, linear.bias)


def test_mixed_widths_state_dict_round_trip():
    ensemble = FusedEnsemble(5, 3, [6, 4])
    for seed, widths in enumerate([[6, 4], [3, 2], [6, 4], [3, 2], [1, 1]]):
        ensemble.append(_mlp(widths, seed), other_widths=True)
    state = ensemble.state_dict()
    assert state["member_widths"].tolist() == [[6, 4], [3, 2], [6, 4], [3, 2], [1, 1]]
    fresh = FusedEnsemble(5, 3, [6, 4])
    fresh.load_state_dict(state)
    features = th.randn(9, 5)
    th.testing.assert_close(fresh(features), ensemble(features))
    assert fresh.member_widths == ensemble.member_widths
    assert fresh.fingerprint == ensemble.fingerprint
    # a fingerprint depends on the order of merge, not only on the set of members
    other = FusedEnsemble(5, 3, [6, 4])
    for seed, widths in [(1, [3, 2]), (0, [6, 4]), (2, [6, 4]), (3, [3, 2]), (4, [1, 1])]:
        other.append(_mlp(widths, seed), other_widths=True)
    assert other.fingerprint != ensemble.fingerprint
    # growing the loaded ensemble goes on in merge order
    fresh.append(_mlp([3, 2], 9), other_widths=True)
    ensemble.append(_mlp([3, 2], 9), other_widths=True)
    th.testing.assert_close(fresh(features), ensemble(features))
    assert fresh.fingerprint == ensemble.fingerprint
    # an ensemble of one architecture has no member_widths (checkpoints as before)
    plain = FusedEnsemble(5, 3, [6, 4])
    plain.append(_mlp([6, 4], 0))
    assert "member_widths" not in plain.state_dict()
    fresh.load_state_dict(plain.state_dict())
    assert fresh.n_members == 1 and not fresh.groups


def test_other_depth_is_refused():
    ensemble = FusedEnsemble(5, 3, [6, 4])
    with pytest.raises(ValueError, match="Cannot merge"):
        ensemble.append(_mlp([6], 0), other_widths=True)
    # other widths only when asked for
    with pytest.raises(ValueError, match="Cannot merge"):
        ensemble.append(_mlp([3, 2], 0))


# ------------------------------------------------------------------ BDQN with a schedule


def test_bdqn_geometric_schedule_members_and_cache_exact(make_model):
    schedule = {"type": "geometric", "factor": 0.7, "min": 4}
    model = make_model(residual_schedule=schedule, policy_kwargs=dict(net_arch=[32, 16], shrinkage=0.5))
    model.learn(500)
    n_members = model.n_members
    assert n_members >= 8
    ensemble = model.q_net_target.ensemble
    assert ensemble.member_widths == [scheduled_arch(schedule, [32, 16], k) for k in range(n_members)]
    assert model.q_net.residual_arch == scheduled_arch(schedule, [32, 16], n_members)
    # the numpy step follows the new residual and its optimizer
    numpy_step = model._numpy_step()
    assert numpy_step is not None and numpy_step.matches(model.policy.residual, model.policy.optimizer)
    assert {id(p) for p in model.policy.optimizer.param_groups[0]["params"]} == {
        id(p) for p in model.policy.residual.parameters()
    }
    # cached targets stay exact across merges of different widths
    model.refresh_target_cache()
    size = model.replay_buffer.size()
    expected = ensemble(stored_observations(model)).numpy()
    np.testing.assert_allclose(model.target_cache.values[:size, 0], expected, rtol=1e-5, atol=1e-5)


def test_bdqn_bellman_schedule_shrinks_with_the_bellman_residual(make_model, monkeypatch):
    model = make_model(residual_schedule={"type": "bellman", "min": 2}, policy_kwargs=dict(net_arch=[40]))
    model.learn(100)  # learning, one merge
    assert model.n_members >= 1
    first = model._boosting.first_bellman
    assert first is not None and first > 0
    # a residual that saw a quarter of the first Bellman residual is followed by one of a quarter of the width
    model._boosting.bellman_sum = 0.25 * first * max(model._boosting.updates, 1)
    model._boosting.updates = max(model._boosting.updates, 1)
    assert model.merge()
    assert model.q_net.residual_arch == [10]


# ------------------------------------------------------------------ early stopping


def test_boosting_stop_criterion():
    stop = BoostingStop(patience=2, tol=0.1, min_members=2)
    # before min_members: only the best is recorded
    assert stop.update(10.0, 0) and stop.update(20.0, 1)
    assert stop.best == 10.0
    assert stop.update(8.9, 2)  # below 0.9 * 10: progress
    assert stop.update(8.5, 3)  # not below 0.9 * 8.9 = 8.01: failure 1
    assert stop.update(7.0, 4)  # progress resets the count
    assert stop.update(6.5, 5)  # failure 1
    assert not stop.update(6.4, 6)  # failure 2: stop
    assert stop.stopped and not stop.update(0.1, 7)
    assert stop.history == [10.0, 20.0, 8.9, 8.5, 7.0, 6.5, 6.4]


def test_bdqn_stops_boosting_and_keeps_training(make_model):
    # tol 0.99: a merge must cut the Bellman residual a hundredfold, so the second scheduled merge stops boosting
    model = make_model(boosting_stop={"criterion": "bellman", "patience": 1, "tol": 0.99, "min_members": 1})
    with pytest.warns(UserWarning, match="boosting stopped"):
        model.learn(300)
    assert model.n_members == 1
    assert model.boosting_stopped_at == 80  # merges at steps 40 (the first: no criterion yet) and 80 (fails, stops)
    residual_before = [p.detach().clone() for p in model.policy.residual.parameters()]
    updates = model._n_updates
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning
        model.learn(100, reset_num_timesteps=False)
    assert model.n_members == 1 and model._n_updates == updates + 100 and model.boosting_stopped_at == 80
    changed = [not th.equal(a, b) for a, b in zip(residual_before, model.policy.residual.parameters(), strict=True)]
    assert any(changed)


def test_no_early_stop_by_default(make_model):
    model = make_model()
    model.learn(300)
    assert model.boosting_stopped_at is None and model._boosting.stopper is None
    assert model.n_members == 300 // 40


# ------------------------------------------------------------------ shrinkage


@pytest.mark.parametrize("shrinkage", [0.3, 1.0])
def test_shrinkage_exact_in_the_cache(make_model, shrinkage):
    model = make_model(policy_kwargs=dict(net_arch=[16], shrinkage=shrinkage))
    model.learn(120)
    obs = stored_observations(model)
    target_before = model.q_net_target(obs).clone()
    residual = model.q_net.residual_forward(obs).clone()
    assert model.merge()
    th.testing.assert_close(model.q_net_target(obs), target_before + shrinkage * residual, rtol=1e-6, atol=1e-6)
    # the member is stored scaled: its own output is nu * Q^R
    th.testing.assert_close(model.q_net_target.ensemble.member_outputs(obs)[-1], shrinkage * residual, rtol=1e-6, atol=1e-6)
    model.refresh_target_cache()
    np.testing.assert_allclose(model.target_cache.values[: len(obs), 0], model.q_net_target(obs).numpy(), rtol=1e-5, atol=1e-5)
