"""Fixtures shared by the tests: small models of both algorithms and the settings they start from."""

from collections.abc import Callable
from typing import Any

import pytest
import torch as th
from stable_baselines3.common.envs import IdentityEnv

from sb3_bdqn import BDQN, BaselineDQN

#: Small settings of the tests' models: learning from step 50, a merge (BDQN) or target update every 100 steps
SMALL_SETTINGS: dict[str, Any] = dict(
    learning_starts=50,
    batch_size=16,
    buffer_size=2000,
    train_freq=1,
    target_update_interval=100,
    seed=0,
)

#: Settings that learn ``IdentityEnv(4)`` in 3,000 steps: no discount, a merge (BDQN) or target update every 250 steps
IDENTITY_SETTINGS: dict[str, Any] = dict(
    learning_rate=1e-3,
    buffer_size=1_000_000,  # the default of BDQN and SB3: every transition stays
    learning_starts=100,
    batch_size=64,
    train_freq=1,
    target_update_interval=250,
    exploration_fraction=0.3,
    exploration_final_eps=0.02,
    gamma=0.0,
    policy_kwargs=dict(net_arch=[32]),
    seed=0,
)


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread() -> None:
    # Tiny networks: one thread is faster and keeps parallel test workers from competing
    th.set_num_threads(1)


@pytest.fixture
def small_settings() -> dict[str, Any]:
    """A copy of :data:`SMALL_SETTINGS`."""
    return dict(SMALL_SETTINGS)


@pytest.fixture
def identity_settings() -> dict[str, Any]:
    """A copy of :data:`IDENTITY_SETTINGS` (with its own ``policy_kwargs``)."""
    return dict(IDENTITY_SETTINGS, policy_kwargs=dict(IDENTITY_SETTINGS["policy_kwargs"]))


@pytest.fixture(scope="session")
def make_bdqn() -> Callable[..., BDQN]:
    """
    ``make_bdqn(env="CartPole-v1", policy="MlpPolicy", **kwargs)``: a BDQN with the small settings and ``kwargs``
    (session-scoped: the factory holds no state, so module-scoped fixtures build their models with it too).
    """

    def make(env: Any = "CartPole-v1", policy: str = "MlpPolicy", **kwargs: Any) -> BDQN:
        return BDQN(policy, env, **{**SMALL_SETTINGS, **kwargs})

    return make


@pytest.fixture(scope="session")
def make_baseline_dqn() -> Callable[..., BaselineDQN]:
    """``make_baseline_dqn(env="CartPole-v1", policy="MlpPolicy", **kwargs)``: a BaselineDQN with the small settings."""

    def make(env: Any = "CartPole-v1", policy: str = "MlpPolicy", **kwargs: Any) -> BaselineDQN:
        return BaselineDQN(policy, env, **{**SMALL_SETTINGS, **kwargs})

    return make


@pytest.fixture(params=[BDQN, BaselineDQN], ids=["BDQN", "BaselineDQN"])
def algorithm(request: pytest.FixtureRequest) -> type[BDQN | BaselineDQN]:
    """Each algorithm class in turn (the class of ``make_algorithm``'s models in the same test)."""
    return request.param


@pytest.fixture
def make_algorithm(algorithm: type, make_bdqn: Callable, make_baseline_dqn: Callable) -> Callable:
    """Each algorithm's factory in turn: for behaviour that BDQN and BaselineDQN share."""
    return make_bdqn if algorithm is BDQN else make_baseline_dqn


@pytest.fixture
def identity_env() -> IdentityEnv:
    """SB3's ``IdentityEnv`` with 4 actions: the reward is 1 for the action equal to the observation."""
    return IdentityEnv(4)
