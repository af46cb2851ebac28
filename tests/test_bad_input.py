import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces


@pytest.mark.parametrize(
    "name, value",
    [
        ("buffer_size", 0),
        ("buffer_size", -5),
        ("target_update_interval", 0),
        ("target_update_interval", -1),
        ("batch_size", 0),
        ("gamma", -0.1),
        ("gamma", 1.5),
        ("exploration_initial_eps", 1.2),
        ("exploration_final_eps", -0.01),
        ("exploration_fraction", 2.0),
        ("learning_starts", -1),
        ("gradient_steps", 0.5),
        ("gradient_steps", -2),
        ("learning_rate", -1e-3),
        ("max_grad_norm", 0.0),
        ("n_steps", 0),
    ],
)
def test_bad_hyperparameter(algorithm, make_algorithm, name, value):
    # SB3's DQN takes each of these silently or fails later; both algorithms name the option and its allowed values
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__}: {name} must be"):
        make_algorithm(**{name: value})


@pytest.mark.parametrize(
    "name, value, allowed",
    [
        ("tau", 0.0, r"in \(0, 1\]"),
        ("tau", 1.5, r"in \(0, 1\]"),
        ("max_grad_norm", None, "a positive number"),
        ("max_grad_norm", float("nan"), "a positive number"),
        ("max_grad_norm", -1.0, "a positive number"),
    ],
)
def test_bad_baseline_option(make_baseline_dqn, name, value, allowed):
    with pytest.raises(ValueError, match=rf"^BaselineDQN: {name} must be {allowed}"):
        make_baseline_dqn(**{name: value})


def test_baseline_takes_soft_updates_and_no_clipping(make_baseline_dqn):
    # what SB3's DQN allows stays allowed: a soft target update and max_grad_norm=inf (no clipping)
    model = make_baseline_dqn(tau=0.5, max_grad_norm=float("inf"))
    assert model.tau == 0.5 and model.max_grad_norm == float("inf")


@pytest.mark.parametrize(
    "name, value",
    [
        ("exploration_decay", -1e-4),
        ("exploration_decay", -1.0),
        ("exploration_decay", float("nan")),
        ("double_q", "yes"),
    ],
)
def test_bad_option_of_both_algorithms(algorithm, make_algorithm, name, value):
    # (exploration_schedule_type: tests/test_shared.py)
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__}: {name} must"):
        make_algorithm(**{name: value})


@pytest.mark.parametrize("name, value", [("gamma", 2.0), ("batch_size", 0), ("target_update_interval", 0)])
def test_bad_hyperparameter_on_load(algorithm, make_algorithm, tmp_path, name, value):
    make_algorithm().save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__}: {name} must be"):
        algorithm.load(tmp_path / "model.zip", **{name: value})


class _SpaceEnv(gym.Env):
    def __init__(self, action_space: spaces.Space, observation_space: spaces.Space | None = None) -> None:
        self.action_space = action_space
        self.observation_space = observation_space or spaces.Box(-1, 1, (3,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


NON_DISCRETE = [spaces.Box(-1, 1, (2,), np.float32), spaces.MultiDiscrete([2, 3]), spaces.MultiBinary(3)]


@pytest.mark.parametrize("action_space", NON_DISCRETE)
def test_non_discrete_action_space(make_bdqn, action_space):
    with pytest.raises(ValueError, match="BDQN supports only Discrete action spaces"):
        make_bdqn(_SpaceEnv(action_space))
    # also what SB3's algorithms raise for an unsupported space, so code written for SB3's DQN catches it
    with pytest.raises(AssertionError, match="BDQN supports only Discrete action spaces") as caught:
        make_bdqn(_SpaceEnv(action_space))
    assert type(caught.value).__name__ == "UnsupportedSpaceError" and isinstance(caught.value, ValueError)


@pytest.mark.parametrize("action_space", NON_DISCRETE)
def test_non_discrete_action_space_is_sb3s_assertion(make_algorithm, action_space):
    # SB3's error type, naming the supported space and the one given
    with pytest.raises(AssertionError, match=rf"Discrete.* action spaces.*{re.escape(str(action_space))}"):
        make_algorithm(_SpaceEnv(action_space))


def test_discrete_with_offset(algorithm, make_algorithm):
    # SB3's DQN would act with the Q-values' indices 0..n-1, outside a space starting at 1
    with pytest.raises(ValueError, match=rf"^{algorithm.__name__} supports only .* starting at 0.*start=1"):
        make_algorithm(_SpaceEnv(spaces.Discrete(3, start=1)))


def test_image_observations_rejected(make_bdqn):
    env = _SpaceEnv(spaces.Discrete(2), spaces.Box(0, 255, (36, 36, 1), np.uint8))
    with pytest.raises(ValueError, match="image observations"):
        make_bdqn(env)


@pytest.mark.parametrize(
    "policy_kwargs, match", [(dict(residual_init="xavier"), "residual_init"), (dict(net_arch=[0]), "net_arch")]
)
def test_bad_policy_kwargs(make_bdqn, identity_env, policy_kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_bdqn(identity_env, policy_kwargs=policy_kwargs)


@pytest.mark.parametrize("shrinkage", [0.0, -0.5, 1.5])
def test_bad_shrinkage(make_bdqn, identity_env, shrinkage):
    with pytest.raises(ValueError, match="shrinkage"):
        make_bdqn(identity_env, policy_kwargs=dict(shrinkage=shrinkage))


def test_bad_loss(make_bdqn, identity_env):
    with pytest.raises(ValueError, match="loss"):
        make_bdqn(identity_env, loss="l1")
