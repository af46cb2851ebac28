"""
``policy_kwargs=dict(layer_norm=True)``: a LayerNorm after each hidden Linear of every member and of the residual
(docs/modules/bdqn.md, "Corrective boosting"): the networks, merges, the target cache, the options, and save/load of
the image and dict policies (the round trip of the MLP ones: tests/test_save_load.py).
"""

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import FakeImageEnv, SimpleMultiObsEnv
from torch import nn

from sb3_bdqn import BDQN, PrioritizedReplayBuffer
from sb3_bdqn.bdqn.boosting import scheduled_arch
from sb3_bdqn.bdqn.ensemble import norm_layers
from sb3_bdqn.bdqn.policies import CnnPolicy, MultiInputPolicy


@pytest.fixture
def make_model(make_bdqn: Callable[..., BDQN]) -> Callable[..., BDQN]:
    """This file's models: hidden layers of 16 and 8 with LayerNorm, learning from step 40, a merge every 60 steps."""

    def make(env: Any = "CartPole-v1", **kwargs: Any) -> BDQN:
        policy_kwargs = dict(net_arch=[16, 8], layer_norm=True, **kwargs.pop("policy_kwargs", {}))
        settings = dict(learning_starts=40, target_update_interval=60, learning_rate=3e-3, seed=1)
        return make_bdqn(env, policy_kwargs=policy_kwargs, **{**settings, **kwargs})

    return make


def _observations(model: BDQN) -> th.Tensor:
    return th.as_tensor(model.replay_buffer.observations[: model.replay_buffer.size(), 0])


def _parameters(model: BDQN) -> dict[str, th.Tensor]:
    return {name: value.clone() for name, value in model.policy.state_dict().items()}


def test_layer_norm_in_every_hidden_layer(make_model: Callable[..., BDQN]) -> None:
    model = make_model()
    assert [type(module) for module in model.policy.residual] == [
        nn.Linear, nn.LayerNorm, nn.ReLU, nn.Linear, nn.LayerNorm, nn.ReLU, nn.Linear,
    ]  # fmt: skip
    assert [norm.normalized_shape for norm in norm_layers(model.policy.residual)] == [(16,), (8,)]
    assert model.q_net_target.ensemble.layer_norm and model.policy.layer_norm
    # the optimizer trains the LayerNorm's weights and biases too
    assert {id(param) for param in model.policy.optimizer.param_groups[0]["params"]} == {
        id(param) for param in model.policy.residual.parameters()
    }
    model.learn(300)
    ensemble = model.q_net_target.ensemble
    assert model.n_members == 5 and ensemble.member_nbytes == 4 * sum(p.numel() for p in model.policy.residual.parameters())
    # the merged members keep the LayerNorm parameters they learned (not PyTorch's initial 1 and 0)
    for index in range(model.n_members):
        for weight, bias in ensemble.member_norms(index):
            assert not th.equal(weight, th.ones_like(weight)) and not th.equal(bias, th.zeros_like(bias))
    # the fused pass is the sum of the members one by one
    obs = _observations(model)
    with th.no_grad():
        th.testing.assert_close(ensemble(obs), ensemble.member_outputs(obs).sum(dim=0), rtol=1e-5, atol=1e-5)


def test_default_has_no_layer_norm_and_is_unchanged(make_bdqn: Callable[..., BDQN]) -> None:
    runs = []
    for policy_kwargs in ({}, {"layer_norm": False}):
        model = make_bdqn(policy_kwargs=policy_kwargs)
        model.learn(200)
        assert not norm_layers(model.policy) and not model.policy.layer_norm
        runs.append(_parameters(model))
    assert runs[0].keys() == runs[1].keys() and not any("norm" in key for key in runs[0])
    assert all(th.equal(runs[0][key], runs[1][key]) for key in runs[0])


@pytest.mark.parametrize("residual_init", ["zero_output", "warm_start", "default"])
def test_residual_init_and_merges(make_model: Callable[..., BDQN], residual_init: str) -> None:
    model = make_model(policy_kwargs=dict(residual_init=residual_init))
    obs = th.randn(32, 4)
    if residual_init != "default":
        # a zero_output (warm_start) residual with LayerNorm outputs 0: Q~ = Q^T at the start
        assert th.equal(model.q_net.residual_forward(obs), th.zeros(32, 2))
    model.learn(100)  # one merge at step 60, then 40 gradient steps
    assert model.n_members == 1
    residual = model.policy.residual
    merged_norms = [(norm.weight.clone(), norm.bias.clone()) for norm in norm_layers(residual)]
    merged_hidden = [module.weight.clone() for module in residual if isinstance(module, nn.Linear)][:-1]
    with th.no_grad():
        before = model.q_net(obs)
        target_before, residual_before = model.q_net_target(obs), model.q_net.residual_forward(obs)
    model.merge()
    with th.no_grad():
        # Q^T <- Q^T + Q^R, the LayerNorms included
        th.testing.assert_close(model.q_net_target(obs), target_before + residual_before, rtol=1e-5, atol=1e-5)
        if residual_init != "default":
            assert th.equal(model.q_net.residual_forward(obs), th.zeros(32, 2))
            th.testing.assert_close(model.q_net(obs), before, rtol=1e-5, atol=1e-5)
    norms = norm_layers(model.policy.residual)
    hidden = [module.weight for module in model.policy.residual if isinstance(module, nn.Linear)][:-1]
    if residual_init == "warm_start":
        # the merged residual's hidden layers, its LayerNorms included
        assert all(
            th.equal(norm.weight, w) and th.equal(norm.bias, b) for norm, (w, b) in zip(norms, merged_norms, strict=True)
        )
        assert all(th.equal(new, old) for new, old in zip(hidden, merged_hidden, strict=True))
    else:
        # PyTorch's initialisation: LayerNorm weight 1, bias 0
        assert all(th.equal(norm.weight, th.ones_like(norm.weight)) for norm in norms)
        assert all(th.equal(norm.bias, th.zeros_like(norm.bias)) for norm in norms)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"cache_targets": True},
        {"cache_targets": False},
        {"double_q": True},
        {"n_steps": 3},
        {"replay_buffer_class": PrioritizedReplayBuffer},
        {"policy_kwargs": {"shrinkage": 0.5, "activation_fn": nn.Tanh}},
        {"residual_schedule": {"type": "geometric", "factor": 0.7, "min": 4}},
        {"numpy_update": False},
    ],
    ids=["cached", "uncached", "double_q", "n_steps", "per", "shrinkage_tanh", "schedule", "autograd"],
)
def test_combinations_learn_with_exact_targets(make_model: Callable[..., BDQN], kwargs: dict[str, Any]) -> None:
    model = make_model(**kwargs)
    model.learn(300)
    ensemble = model.q_net_target.ensemble
    assert model.n_members == 5 and ensemble.layer_norm
    assert (model._numpy_step() is not None) == kwargs.get("numpy_update", True)
    if "residual_schedule" in kwargs:
        widths = [scheduled_arch(kwargs["residual_schedule"], [16, 8], k) for k in range(6)]
        assert ensemble.member_widths == widths[:5] and len(ensemble.groups) >= 2
        assert [norm.normalized_shape for norm in norm_layers(model.policy.residual)] == [(w,) for w in widths[5]]
    obs = _observations(model)
    with th.no_grad():
        values = ensemble(obs)
        th.testing.assert_close(values, ensemble.member_outputs(obs).sum(dim=0), rtol=1e-5, atol=1e-5)
    assert bool(th.isfinite(values).all()) and values.abs().max() > 0.1
    if model.target_cache is not None:
        model.refresh_target_cache()
        np.testing.assert_allclose(model.target_cache.values[: len(obs), 0], values.numpy(), rtol=1e-5, atol=1e-5)


def test_vec_env(make_model: Callable[..., BDQN]) -> None:
    runs = []
    for numpy_update in (True, False):
        # seed 3: with seed 1 a greedy action tied up to rounding (Q~ = 0 at the start) splits the two runs, with or
        # without LayerNorm
        model = make_model(make_vec_env("CartPole-v1", n_envs=2, seed=0), numpy_update=numpy_update, seed=3)
        model.learn(300)
        assert model.n_members == 5
        runs.append(th.cat([param.detach().reshape(-1) for param in model.policy.parameters()]))
    # the NumPy step (LayerNorm's backward by hand) trains as autograd does
    np.testing.assert_allclose(runs[0].numpy(), runs[1].numpy(), atol=1e-5)


@pytest.mark.parametrize("value", ["yes", 1, None, 0.0])
def test_bad_layer_norm(make_bdqn: Callable[..., BDQN], value: Any) -> None:
    with pytest.raises(ValueError, match=r"layer_norm must be a bool .*got"):
        make_bdqn(policy_kwargs=dict(layer_norm=value))


def test_layer_norm_needs_a_hidden_layer(make_bdqn: Callable[..., BDQN]) -> None:
    with pytest.raises(ValueError, match=r"layer_norm=True needs at least one hidden layer"):
        make_bdqn(policy_kwargs=dict(net_arch=[], layer_norm=True))
    image = spaces.Box(0, 255, (2, 36, 36), np.uint8)
    with pytest.raises(ValueError, match="layer_norm must be a bool"):
        CnnPolicy(image, spaces.Discrete(2), lambda _: 1e-3, layer_norm="on")
    with pytest.raises(ValueError, match="layer_norm must be a bool"):
        MultiInputPolicy(spaces.Dict({"x": spaces.Box(-1, 1, (3,))}), spaces.Discrete(2), lambda _: 1e-3, layer_norm=1)


@pytest.mark.parametrize(
    "policy, env, policy_kwargs",
    [
        ("CnnPolicy", FakeImageEnv(3, 36, 36, channel_first=True), dict(features_extractor_kwargs=dict(features_dim=16))),
        ("CnnPolicy", FakeImageEnv(3, 36, 36, channel_first=True), dict(share_features_extractor=True)),
        ("MultiInputPolicy", SimpleMultiObsEnv(), {}),
    ],
    ids=["cnn", "cnn_shared_extractor", "dict_with_image"],
)
def test_image_and_dict_policies(
    make_bdqn: Callable[..., BDQN], tmp_path, policy: str, env: gym.Env, policy_kwargs: dict[str, Any]
) -> None:
    model = make_bdqn(
        env,
        policy=policy,
        buffer_size=300,
        learning_starts=30,
        train_freq=2,
        target_update_interval=40,
        policy_kwargs=dict(net_arch=[8, 6], layer_norm=True, **policy_kwargs),
    )
    assert len(norm_layers(model.policy.residual)) == 2
    model.learn(130)
    assert model.n_members == 3
    head = model.policy.residual.head
    ensemble = model.q_net_target.ensemble
    assert ensemble.member_numel == sum(
        param.numel()
        for param in (head if policy_kwargs.get("share_features_extractor") else model.policy.residual).parameters()
    )
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip", env=env)
    assert loaded.policy.layer_norm and ensemble.fingerprint == loaded.q_net_target.ensemble.fingerprint
    obs = model.replay_buffer.sample(9).observations
    with th.no_grad():
        assert th.equal(loaded.q_net(obs), model.q_net(obs))
