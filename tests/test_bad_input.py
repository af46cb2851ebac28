import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.envs import IdentityEnv

from sb3_bdqn import BDQN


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
        ("exploration_decay", -1e-4),
        ("learning_starts", -1),
        ("gradient_steps", 0.5),
        ("gradient_steps", -2),
        ("learning_rate", -1e-3),
        ("max_grad_norm", 0.0),
        ("exploration_schedule_type", "cosine"),
    ],
)
def test_bad_hyperparameter(name, value):
    with pytest.raises(ValueError, match=name):
        BDQN("MlpPolicy", "CartPole-v1", **{name: value})


@pytest.mark.parametrize("name, value", [("gamma", 2.0), ("batch_size", 0), ("target_update_interval", 0)])
def test_bad_hyperparameter_on_load(tmp_path, name, value):
    BDQN("MlpPolicy", "CartPole-v1", buffer_size=100).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=name):
        BDQN.load(tmp_path / "model.zip", **{name: value})


class _SpaceEnv(gym.Env):
    def __init__(self, action_space: spaces.Space, observation_space: spaces.Space | None = None) -> None:
        self.action_space = action_space
        self.observation_space = observation_space or spaces.Box(-1, 1, (3,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


@pytest.mark.parametrize(
    "action_space",
    [
        spaces.Box(-1, 1, (2,), np.float32),
        spaces.MultiDiscrete([2, 3]),
        spaces.MultiBinary(3),
    ],
)
def test_non_discrete_action_space(action_space):
    with pytest.raises(ValueError, match="BDQN supports only Discrete action spaces"):
        BDQN("MlpPolicy", _SpaceEnv(action_space))
    # also what SB3's algorithms raise for an unsupported space, so code written for SB3's DQN catches it
    with pytest.raises(AssertionError, match="BDQN supports only Discrete action spaces") as caught:
        BDQN("MlpPolicy", _SpaceEnv(action_space))
    assert type(caught.value).__name__ == "UnsupportedSpaceError" and isinstance(caught.value, ValueError)


def test_discrete_with_offset():
    with pytest.raises(ValueError, match=r"starting at 0.*start=1"):
        BDQN("MlpPolicy", _SpaceEnv(spaces.Discrete(3, start=1)))


def test_image_observations_rejected():
    env = _SpaceEnv(spaces.Discrete(2), spaces.Box(0, 255, (36, 36, 1), np.uint8))
    with pytest.raises(ValueError, match="image observations"):
        BDQN("MlpPolicy", env, buffer_size=100)


@pytest.mark.parametrize(
    "policy_kwargs, match", [(dict(residual_init="xavier"), "residual_init"), (dict(net_arch=[0]), "net_arch")]
)
def test_bad_policy_kwargs(policy_kwargs, match):
    with pytest.raises(ValueError, match=match):
        BDQN("MlpPolicy", IdentityEnv(3), buffer_size=100, policy_kwargs=policy_kwargs)


@pytest.mark.parametrize("shrinkage", [0.0, -0.5, 1.5])
def test_bad_shrinkage(shrinkage):
    with pytest.raises(ValueError, match="shrinkage"):
        BDQN("MlpPolicy", IdentityEnv(3), buffer_size=100, policy_kwargs=dict(shrinkage=shrinkage))


def test_bad_loss():
    with pytest.raises(ValueError, match="loss"):
        BDQN("MlpPolicy", IdentityEnv(3), buffer_size=100, loss="l1")
