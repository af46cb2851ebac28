"""The NumPy gradient step of the residual (``numpy_update``) against autograd + PyTorch's Adam."""

import copy
import functools
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import set_random_seed
from torch import nn

from sb3_bdqn import BDQN, PrioritizedReplayBuffer
from sb3_bdqn.bdqn.ensemble import member_mlp
from sb3_bdqn.bdqn.numpy_update import NumpyResidualUpdate, numpy_update_unsupported


@pytest.fixture
def make_model(make_bdqn: Callable[..., BDQN]) -> Callable[..., BDQN]:
    """This file's models: learning from step 60 at a rate of 3e-3, a merge every 120 steps, a buffer of 1,000, seed 3."""
    return functools.partial(
        make_bdqn, learning_starts=60, buffer_size=1000, target_update_interval=120, learning_rate=3e-3, seed=3
    )


def _parameters(model: BDQN) -> th.Tensor:
    return th.cat([param.detach().reshape(-1) for param in model.policy.parameters()])


def _pair(
    make_model: Callable[..., BDQN], steps: int = 500, env: str | gym.Env = "CartPole-v1", **kwargs: object
) -> tuple[BDQN, BDQN]:
    models = []
    for numpy_update in (True, False):
        model = make_model(env, numpy_update=numpy_update, **kwargs)
        model.learn(steps)
        models.append(model)
    return models[0], models[1]


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"double_q": True},
        {"max_grad_norm": 0.05},
        {"loss": "mse"},
        {"cache_targets": False},
        {"policy_kwargs": {"net_arch": [16, 8], "activation_fn": nn.Tanh}},
        {"policy_kwargs": {"net_arch": []}},
        {"gradient_steps": 3, "policy_kwargs": {"residual_init": "default", "reset_optimizer": False}},
        {"replay_buffer_class": PrioritizedReplayBuffer, "replay_buffer_kwargs": {"alpha": 0.6}},
        {"n_steps": 3},
        {"policy_kwargs": {"net_arch": [16, 8], "layer_norm": True}},
        {"double_q": True, "policy_kwargs": {"net_arch": [16], "activation_fn": nn.Tanh, "layer_norm": True}},
    ],
)
def test_same_training_as_autograd(make_model: Callable[..., BDQN], kwargs: dict) -> None:
    prioritized = "replay_buffer_class" in kwargs
    # Prioritized sampling is chaotic: a rounding difference in one priority can move a stratified draw to a
    # neighbouring transition, after which the runs differ (from step 118 on on an AMD EPYC on 2026-12-24, from step
    # 130 on the machines before); compare it over a shorter run, 40 steps of learning with merges every 20 steps
    if prioritized:
        kwargs = dict(kwargs, target_update_interval=20)
    fast, reference = _pair(make_model, steps=100 if prioritized else 500, **kwargs)
    assert fast._numpy_step() is not None and reference._numpy_step() is None
    assert fast.n_members == reference.n_members >= (2 if prioritized else 3)
    assert fast._n_updates == reference._n_updates
    np.testing.assert_allclose(_parameters(fast).numpy(), _parameters(reference).numpy(), atol=1e-4 if prioritized else 1e-5)
    if prioritized:
        np.testing.assert_allclose(
            fast.replay_buffer.sum_tree.leaves, reference.replay_buffer.sum_tree.leaves, rtol=1e-3, atol=1e-3
        )


def test_same_training_with_several_envs(make_model: Callable[..., BDQN]) -> None:
    fast, reference = _pair(make_model, env=make_vec_env("CartPole-v1", n_envs=2, seed=0))  # type: ignore[arg-type]
    np.testing.assert_allclose(_parameters(fast).numpy(), _parameters(reference).numpy(), atol=1e-5)


def test_one_step_equals_autograd_and_adam() -> None:
    th.manual_seed(0)
    rng = np.random.default_rng(0)
    residual = nn.Sequential(nn.Linear(5, 7), nn.ReLU(), nn.Linear(7, 6), nn.Tanh(), nn.Linear(6, 3))
    reference = nn.Sequential(nn.Linear(5, 7), nn.ReLU(), nn.Linear(7, 6), nn.Tanh(), nn.Linear(6, 3))
    reference.load_state_dict(residual.state_dict())
    optimizer = th.optim.Adam(residual.parameters(), lr=0.01, betas=(0.8, 0.95), eps=1e-6)
    reference_optimizer = th.optim.Adam(reference.parameters(), lr=0.01, betas=(0.8, 0.95), eps=1e-6)
    step = NumpyResidualUpdate(residual, optimizer, "huber")
    for _ in range(5):
        x = rng.standard_normal((32, 5)).astype(np.float32)
        actions = rng.integers(0, 3, size=(32, 1))
        y = (3 * rng.standard_normal((32, 1))).astype(np.float32)  # |diff| on both sides of the Huber kink
        weights = rng.random((32, 1)).astype(np.float32)
        activations = step.forward(x)
        with th.no_grad():
            np.testing.assert_allclose(activations[-1], reference(th.from_numpy(x)).numpy(), atol=1e-6)
        loss, td_errors = step.step(activations, actions, y, weights, max_grad_norm=0.5)

        q = reference(th.from_numpy(x)).gather(1, th.from_numpy(actions))
        reference_loss = (th.from_numpy(weights) * F_huber(q, th.from_numpy(y))).mean()
        reference_optimizer.zero_grad()
        reference_loss.backward()
        th.nn.utils.clip_grad_norm_(reference.parameters(), 0.5)
        reference_optimizer.step()
        assert loss == pytest.approx(reference_loss.item(), rel=1e-5)
        np.testing.assert_allclose(td_errors, (q - th.from_numpy(y)).detach().numpy(), atol=1e-6)
        for param, reference_param in zip(residual.parameters(), reference.parameters(), strict=True):
            np.testing.assert_allclose(param.detach().numpy(), reference_param.detach().numpy(), atol=1e-6)
    # The optimizer's state is PyTorch's: same moments and step counts
    for param, reference_param in zip(residual.parameters(), reference.parameters(), strict=True):
        ours, theirs = optimizer.state[param], reference_optimizer.state[reference_param]
        assert float(ours["step"]) == float(theirs["step"]) == 5
        np.testing.assert_allclose(ours["exp_avg"].numpy(), theirs["exp_avg"].numpy(), atol=1e-6)
        np.testing.assert_allclose(ours["exp_avg_sq"].numpy(), theirs["exp_avg_sq"].numpy(), atol=1e-7)


@pytest.mark.parametrize("loss", ["huber", "mse"])
def test_one_step_with_layer_norm_equals_autograd_and_adam(loss: str) -> None:
    """LayerNorm's forward and backward by hand: the same step as autograd, LayerNorm's weights and biases included."""
    th.manual_seed(0)
    rng = np.random.default_rng(1)
    residual = member_mlp(5, 3, [7, 6], nn.ReLU, layer_norm=True)
    with th.no_grad():
        for param in residual.parameters():  # LayerNorm weights and biases away from 1 and 0
            param.normal_(0.0, 0.5)
    reference = copy.deepcopy(residual)
    optimizer = th.optim.Adam(residual.parameters(), lr=0.01)
    reference_optimizer = th.optim.Adam(reference.parameters(), lr=0.01)
    step = NumpyResidualUpdate(residual, optimizer, loss)
    for _ in range(5):
        # 40 rows, as with double_q: the step uses the first 32
        x = (2 * rng.standard_normal((40, 5))).astype(np.float32)
        actions = rng.integers(0, 3, size=(32, 1))
        y = (3 * rng.standard_normal((32, 1))).astype(np.float32)
        activations = step.forward(x)
        with th.no_grad():
            np.testing.assert_allclose(activations[-1], reference(th.from_numpy(x)).numpy(), atol=1e-5)
        loss_value, td_errors = step.step(activations, actions, y, None, max_grad_norm=None)

        q = reference(th.from_numpy(x[:32])).gather(1, th.from_numpy(actions))
        loss_fn = th.nn.functional.smooth_l1_loss if loss == "huber" else th.nn.functional.mse_loss
        reference_loss = loss_fn(q, th.from_numpy(y))
        reference_optimizer.zero_grad()
        reference_loss.backward()
        reference_optimizer.step()
        assert loss_value == pytest.approx(reference_loss.item(), rel=1e-5)
        np.testing.assert_allclose(td_errors, (q - th.from_numpy(y)).detach().numpy(), atol=1e-5)
        for param, reference_param in zip(residual.parameters(), reference.parameters(), strict=True):
            np.testing.assert_allclose(param.detach().numpy(), reference_param.detach().numpy(), atol=1e-6)
    for param, reference_param in zip(residual.parameters(), reference.parameters(), strict=True):
        np.testing.assert_allclose(
            optimizer.state[param]["exp_avg"].numpy(), reference_optimizer.state[reference_param]["exp_avg"].numpy(), atol=1e-6
        )


def F_huber(q: th.Tensor, y: th.Tensor) -> th.Tensor:
    return th.nn.functional.smooth_l1_loss(q, y, reduction="none")


def test_switching_to_autograd_continues_the_same_optimizer_state(make_model: Callable[..., BDQN]) -> None:
    """NumPy steps, then PyTorch's Adam on the state they left: the same as PyTorch's Adam throughout."""
    fast, reference = _pair(make_model, steps=300)
    fast.numpy_update = False
    for model in (fast, reference):
        set_random_seed(7)  # the global generators the two continuations draw from
        model.learn(200, reset_num_timesteps=False)
    assert fast._numpy_step() is None
    np.testing.assert_allclose(_parameters(fast).numpy(), _parameters(reference).numpy(), atol=1e-5)


def test_merge_with_reset_optimizer_restarts_the_moments(make_model: Callable[..., BDQN]) -> None:
    model = make_model()
    model.learn(130)  # one merge at step 120 (before that step's training), then 11 gradient steps (120-130)
    assert model.n_members == 1
    steps = {float(entry["step"]) for entry in model.policy.optimizer.state.values()}
    assert steps == {11.0}


def test_refused_cases_train_with_autograd(make_model: Callable[..., BDQN]) -> None:
    residual = nn.Sequential(nn.Linear(4, 8), nn.ReLU(), nn.Linear(8, 2))
    adam = th.optim.Adam(residual.parameters())
    assert numpy_update_unsupported(residual, adam, th.device("cpu")) is None
    assert "cuda" in numpy_update_unsupported(residual, adam, th.device("cuda"))
    assert "SGD" in numpy_update_unsupported(residual, th.optim.SGD(residual.parameters(), lr=0.1), th.device("cpu"))
    assert "amsgrad" in numpy_update_unsupported(
        residual, th.optim.Adam(residual.parameters(), amsgrad=True), th.device("cpu")
    )
    leaky = nn.Sequential(nn.Linear(4, 8), nn.LeakyReLU(), nn.Linear(8, 2))
    assert "LeakyReLU" in numpy_update_unsupported(leaky, th.optim.Adam(leaky.parameters()), th.device("cpu"))
    normed = member_mlp(4, 2, [8, 8], nn.ReLU, layer_norm=True)
    assert numpy_update_unsupported(normed, th.optim.Adam(normed.parameters()), th.device("cpu")) is None
    plain_norm = nn.Sequential(nn.Linear(4, 8), nn.LayerNorm(8, elementwise_affine=False), nn.ReLU(), nn.Linear(8, 2))
    assert "LayerNorm" in numpy_update_unsupported(plain_norm, th.optim.Adam(plain_norm.parameters()), th.device("cpu"))
    # In BDQN: another optimizer, and Dict observations, go through autograd (and still learn)
    model = make_model(policy_kwargs=dict(optimizer_class=th.optim.RMSprop))
    model.learn(100)
    assert model._numpy_step() is None and model._n_updates == 40
    model = make_model(numpy_update=False)
    assert model._numpy_step() is None


def test_bad_numpy_update(make_bdqn: Callable[..., BDQN]) -> None:
    with pytest.raises(ValueError, match="numpy_update must be a bool"):
        make_bdqn(numpy_update="yes")


def test_loss_is_huber_or_mse() -> None:
    residual = nn.Sequential(nn.Linear(4, 2))
    with pytest.raises(ValueError, match="loss must be"):
        NumpyResidualUpdate(residual, th.optim.Adam(residual.parameters()), "l1")
