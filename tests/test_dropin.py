"""BDQN as a drop-in for SB3's DQN: what DQN code and SB3's conventions expect of an algorithm works as in DQN."""

import functools
import io
import math
import os
import pathlib
import re
import stat
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import HerReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import BitFlippingEnv
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, NatureCNN
from stable_baselines3.common.utils import LinearSchedule
from torch import nn
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_bdqn import BDQN, NonFiniteError, PrioritizedReplayBuffer
from sb3_bdqn.bdqn.loaded_buffer import _constructor_defaults
from sb3_bdqn.common.exploration import ExponentialSchedule
from sb3_bdqn.common.indexed_buffers import IndexedNStepReplayBuffer, IndexedReplayBuffer


@pytest.fixture(scope="module")
def make_model(make_bdqn: Callable[..., BDQN]) -> Callable[..., BDQN]:
    """This file's models: learning from step 10, a merge every 20 steps, a buffer of 500."""
    return functools.partial(make_bdqn, buffer_size=500, learning_starts=10, target_update_interval=20)


class ImageEnv(gym.Env):
    """Small random uint8 images (or a Dict of an image and a vector); reward for action 1 on bright images."""

    def __init__(self, dict_obs: bool = False) -> None:
        image = spaces.Box(0, 255, (1, 36, 36), np.uint8)
        vector = spaces.Box(-1, 1, (3,), np.float32)
        self.dict_obs = dict_obs
        self.observation_space = spaces.Dict({"image": image, "vector": vector}) if dict_obs else image
        self.action_space = spaces.Discrete(2)
        self._steps = 0

    def _obs(self) -> Any:
        image = self.np_random.integers(0, 256, (1, 36, 36), np.uint8)
        self._bright = image.mean() > 127.5
        if self.dict_obs:
            return {"image": image, "vector": self.np_random.uniform(-1, 1, 3).astype(np.float32)}
        return image

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._steps = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        self._steps += 1
        return self._obs(), float(int(action) == int(self._bright)), False, self._steps >= 15, {}


SMALL_CNN = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8))
#: (policy, env factory, policy_kwargs) of each ensemble kind
ENSEMBLES = {
    "mlp_one_hidden": ("MlpPolicy", lambda: "CartPole-v1", dict(net_arch=[16])),
    "mlp_two_hidden": ("MlpPolicy", lambda: "CartPole-v1", dict(net_arch=[16, 16])),
    "cnn": ("CnnPolicy", ImageEnv, SMALL_CNN),
    "multi_input_image": (
        "MultiInputPolicy",
        lambda: ImageEnv(dict_obs=True),
        dict(net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=8)),
    ),
}


def _model(make_model: Callable[..., BDQN], kind: str, **kwargs: Any) -> BDQN:
    policy, env, policy_kwargs = ENSEMBLES[kind]
    return make_model(env(), policy, policy_kwargs=policy_kwargs, **kwargs)


def _batch(model: BDQN, n: int = 5) -> Any:
    space = model.observation_space
    if isinstance(space, spaces.Dict):
        obs: Any = {key: np.stack([sub.sample() for _ in range(n)]) for key, sub in space.spaces.items()}
    else:
        obs = np.stack([space.sample() for _ in range(n)])
    return model.policy.obs_to_tensor(obs)[0]


@th.no_grad()
def _q(model: BDQN, obs: Any) -> tuple[th.Tensor, th.Tensor]:
    return model.q_net(obs), model.q_net_target(obs)


# --- the empty ensemble has no state_dict entries --------------------------------------------------------------------


@pytest.mark.parametrize("kind", list(ENSEMBLES))
def test_empty_ensemble_has_no_state_dict_entries(make_model, kind, tmp_path):
    model = _model(make_model, kind)
    assert model.n_members == 0
    state = model.policy.state_dict()
    assert not [key for key in state if ".ensemble." in key]
    # every remaining entry holds values (SB3's generic save/load tests compare them)
    assert all(value.numel() > 0 for value in state.values())
    obs = _batch(model)

    # policy state_dict into a fresh policy (strict)
    fresh = _model(make_model, kind, seed=1)
    fresh.policy.load_state_dict(state)
    assert fresh.n_members == 0
    for a, b in zip(_q(fresh, obs), _q(model, obs), strict=True):
        assert th.equal(a, b)
    # get_parameters / set_parameters(exact_match=True)
    fresh = _model(make_model, kind, seed=2)
    fresh.set_parameters(model.get_parameters(), exact_match=True)
    for a, b in zip(_q(fresh, obs), _q(model, obs), strict=True):
        assert th.equal(a, b)
    # save / load
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip")
    assert loaded.n_members == 0
    for a, b in zip(_q(loaded, obs), _q(model, obs), strict=True):
        assert th.equal(a, b)
    # the entries appear with the first member
    model.learn(45)
    assert model.n_members == 2
    assert [key for key in model.policy.state_dict() if ".ensemble." in key]


@pytest.mark.parametrize("kind", list(ENSEMBLES))
def test_empty_state_dict_empties_a_grown_ensemble(make_model, kind):
    empty_state = _model(make_model, kind).policy.state_dict()
    model = _model(make_model, kind)
    model.learn(45)
    assert model.n_members == 2
    model.policy.load_state_dict(empty_state)
    assert model.n_members == 0
    obs = _batch(model)
    assert th.equal(model.q_net_target(obs), th.zeros(5, 2))
    # and it grows again from there
    model.learn(45, reset_num_timesteps=False)
    assert model.n_members == 2


@pytest.mark.parametrize("kind", ["mlp_two_hidden", "cnn"])
def test_state_dict_with_zero_size_entries_still_loads(make_model, kind):
    model = _model(make_model, kind)
    model.learn(45)
    # the earlier format: zero-size entries for the empty ensemble
    ensemble = model.q_net_target.ensemble
    old_state = {key: value for key, value in model.policy.state_dict().items() if ".ensemble." not in key}
    old_state.update({f"q_net.target.ensemble.{name}": value.detach()[:0] for name, value in ensemble.named_parameters()})
    fresh = _model(make_model, kind)
    fresh.learn(45)
    fresh.policy.load_state_dict(old_state)
    assert fresh.n_members == 0
    assert th.equal(fresh.q_net_target(_batch(fresh)), th.zeros(5, 2))


# --- cache_targets="auto": cached where exact, evaluated on every batch elsewhere ------------------------------------


def _her_model(make_model: Callable[..., BDQN], **kwargs: Any) -> BDQN:
    return make_model(
        BitFlippingEnv(n_bits=4, continuous=False, max_steps=4),
        "MultiInputPolicy",
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=2, goal_selection_strategy="future"),
        **kwargs,
    )


def test_cache_auto_is_off_for_her_with_one_info_line(make_model, capsys):
    model = _her_model(make_model, verbose=1)
    assert model.cache_targets == "auto" and model.target_cache is None
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("BDQN: cached targets off")]
    assert len(lines) == 1 and "HerReplayBuffer" in lines[0]
    model.verbose = 0
    model.learn(60)
    assert model.n_members == 3 and model._n_updates > 40
    _her_model(make_model).learn(20)
    assert "cached targets off" not in capsys.readouterr().out  # verbose=0: no line
    with pytest.raises(ValueError, match=r"cache_targets=True .*HerReplayBuffer gives samples without their indices"):
        _her_model(make_model, cache_targets=True)


@pytest.mark.parametrize("bad", ["yes", 1, None, "True"])
def test_cache_targets_values(make_bdqn, bad):
    with pytest.raises(ValueError, match=r"cache_targets must be True, False or 'auto'"):
        make_bdqn(cache_targets=bad)


@pytest.mark.parametrize("replay_buffer_class", [None, PrioritizedReplayBuffer], ids=["indexed", "prioritized"])
def test_cache_auto_trains_as_cache_true(make_model, replay_buffer_class):
    models = {}
    for cache_targets in ("auto", True):
        model = make_model(cache_targets=cache_targets, replay_buffer_class=replay_buffer_class)
        model.learn(120)
        assert model.target_cache is not None and model.n_members == 6
        model.refresh_target_cache()
        models[cache_targets] = model
    auto, true = models["auto"], models[True]
    for a, b in zip(auto.policy.state_dict().values(), true.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)
    assert np.array_equal(auto.target_cache.values, true.target_cache.values)
    assert np.array_equal(auto.target_cache.next_values, true.target_cache.next_values)


def test_vec_normalize_end_to_end(make_model, make_bdqn, tmp_path):
    def env() -> VecNormalize:
        return VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]))

    model = make_model(env())
    assert model.target_cache is None
    model.learn(50)
    assert model.n_members == 2
    # off is the uncached computation: the same as cache_targets=False, bit for bit
    uncached = make_model(env(), cache_targets=False).learn(50)
    for a, b in zip(model.policy.state_dict().values(), uncached.policy.state_dict().values(), strict=True):
        assert th.equal(a, b)

    model.save(tmp_path / "model.zip")
    model.get_vec_normalize_env().save(tmp_path / "vec_normalize.pkl")
    venv = VecNormalize.load(tmp_path / "vec_normalize.pkl", DummyVecEnv([lambda: gym.make("CartPole-v1")]))
    loaded = BDQN.load(tmp_path / "model.zip", env=venv)
    assert loaded.target_cache is None and loaded.cache_targets == "auto"
    raw = np.random.default_rng(0).normal(size=(8, 4)).astype(np.float32)
    expected, _ = model.predict(model.get_vec_normalize_env().normalize_obs(raw), deterministic=True)
    actions, _ = loaded.predict(venv.normalize_obs(raw), deterministic=True)
    assert np.array_equal(actions, expected)
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.n_members == 4

    # set_env decides again: observations not normalized -> cached
    loaded.set_env(VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), norm_obs=False))
    assert loaded.target_cache is not None
    loaded.learn(20, reset_num_timesteps=False)
    loaded.refresh_target_cache()
    data = loaded.replay_buffer.sample(8)
    with th.no_grad():
        th.testing.assert_close(data.target_q, loaded.q_net_target(data.observations))
    assert make_bdqn(VecNormalize(DummyVecEnv([lambda: gym.make("CartPole-v1")]), norm_obs=False)).target_cache


@pytest.mark.slow
def test_her_learns_bit_flipping():
    """As SB3's test_performance_her, with BDQN's settings: 6 bits in 1500 steps (a random policy almost never succeeds)."""
    env = make_vec_env(lambda: BitFlippingEnv(n_bits=6, continuous=False), n_envs=2)
    model = BDQN(
        "MultiInputPolicy",
        env,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs=dict(n_sampled_goal=5, goal_selection_strategy="future"),
        learning_rate=2e-3,
        train_freq=1,
        gradient_steps=2,
        learning_starts=20,
        exploration_final_eps=0.02,
        target_update_interval=100,
        batch_size=32,
        buffer_size=int(1e5),
        stats_window_size=50,
        seed=0,
    )
    assert model.target_cache is None
    model.learn(1500)
    assert model.n_members > 0
    assert np.mean(model.ep_success_buffer) > 0.9


# --- CnnPolicy(normalize_images=False): images already normalized --------------------------------------------------


def _float_image_env() -> gym.Env:
    space = spaces.Box(0.0, 1.0, (1, 36, 36), np.float32)
    return gym.wrappers.TransformObservation(ImageEnv(), lambda obs: (obs / 255.0).astype(np.float32), space)


def test_cnn_policy_takes_normalized_float_images(make_model):
    # (fresh dicts: SB3 adds normalized_image=True to the features_extractor_kwargs it is given)
    policy_kwargs = dict(normalize_images=False, net_arch=[8], features_extractor_kwargs=dict(features_dim=8))
    model = make_model(_float_image_env(), "CnnPolicy", policy_kwargs=policy_kwargs)
    assert isinstance(model.q_net.residual.extractor, NatureCNN)
    assert not model.policy.normalize_images
    model.learn(64)
    assert model.n_members == 3
    obs = th.rand(6, 1, 36, 36)
    with th.no_grad():
        q_values = model.q_net(obs)
        # no division by 255: the values are the network's on the observations as given
        residual = model.q_net.residual(obs.flatten(1))
    assert q_values.shape == (6, 2) and th.isfinite(q_values).all()
    th.testing.assert_close(q_values, model.q_net_target(obs) + residual)
    with pytest.raises(ValueError, match=r"needs image observations .*normalize_images=False"):
        make_model(_float_image_env(), "CnnPolicy", policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8)))


# --- optimize_memory_usage=True ------------------------------------------------------------------------------------


class NaNAtStep(gym.Wrapper):
    """Returns a NaN observation at its step ``step``."""

    def __init__(self, env: gym.Env, step: int) -> None:
        super().__init__(env)
        self.nan_step, self.steps = step, 0

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps == self.nan_step:
            obs = np.full_like(obs, np.nan)
        return obs, reward, terminated, truncated, info


OMU = dict(optimize_memory_usage=True, replay_buffer_kwargs=dict(handle_timeout_termination=False), buffer_size=64)


def test_optimize_memory_usage(make_model, tmp_path):
    model = make_model(**OMU)
    model.learn(100)
    buffer = model.replay_buffer
    assert buffer.optimize_memory_usage and not hasattr(buffer, "next_observations")
    assert buffer.full and model.n_members == 5 and model._n_updates == 90
    # the cached targets are exact where they count: the next observations are read from the next positions (at the
    # end of an episode the next position holds the reset observation, and the target of that transition is masked)
    model.refresh_target_cache()
    data = buffer.sample(64)
    going_on = data.dones.flatten() == 0
    assert going_on.sum() > 32
    with th.no_grad():
        th.testing.assert_close(data.next_target_q[going_on], model.q_net_target(data.next_observations)[going_on])
        th.testing.assert_close(data.target_q, model.q_net_target(data.observations))
    # the replay buffer round-trips (its check reads no next_observations)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = make_model(**OMU)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    assert np.array_equal(other.replay_buffer.observations, buffer.observations)
    with pytest.warns(UserWarning, match="last trajectory in the replay buffer will be truncated"):  # SB3's, as for DQN
        other.learn(20)
    assert other.n_members == 1


def test_optimize_memory_usage_finds_a_nan_next_observation(make_model):
    model = make_model(NaNAtStep(gym.make("CartPole-v1"), step=7), **OMU)
    with pytest.raises(NonFiniteError, match=r"non-finite next observation .* at step 7"):
        model.learn(30)


# --- q_net.save / type(q_net).load with members that have their own extractor ---------------------------------------


class LinearExtractor(BaseFeaturesExtractor):
    """A trainable features extractor for vector observations (so every member has its own)."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = 8) -> None:
        super().__init__(observation_space, features_dim)
        self.linear = nn.Sequential(nn.Linear(int(np.prod(observation_space.shape)), features_dim), nn.ReLU())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(observations.flatten(1))


Q_NETS = {
    "mlp": ("MlpPolicy", lambda: "CartPole-v1", dict(net_arch=[16])),
    "mlp_trainable_extractor": (
        "MlpPolicy",
        lambda: "CartPole-v1",
        dict(net_arch=[8], features_extractor_class=LinearExtractor),
    ),
    "cnn": ("CnnPolicy", ImageEnv, dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8))),
    "cnn_shared_extractor": (
        "CnnPolicy",
        ImageEnv,
        dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8), share_features_extractor=True),
    ),
}


@pytest.mark.parametrize("kind", list(Q_NETS))
def test_q_net_save_load(make_model, kind, tmp_path):
    policy, env, policy_kwargs = Q_NETS[kind]
    model = make_model(env(), policy, policy_kwargs=policy_kwargs)
    model.learn(45)
    q_net = model.q_net
    assert model.n_members == 2
    q_net.save(tmp_path / "q_net.pt")
    loaded = type(q_net).load(tmp_path / "q_net.pt")
    assert loaded.n_members == q_net.n_members == 2
    state, loaded_state = q_net.state_dict(), loaded.state_dict()
    assert list(loaded_state) == list(state)
    for key, value in state.items():
        assert th.equal(loaded_state[key], value), key
    obs = _batch(model)
    with th.no_grad():
        assert th.equal(loaded(obs), q_net(obs))
        assert th.equal(loaded.target(obs), q_net.target(obs))
    # the loaded residual's extractor is its own copy, not the saving network's
    if hasattr(q_net.residual, "extractor"):
        assert loaded.residual.extractor is not q_net.residual.extractor


# --- gradient_steps=0: collect only -----------------------------------------------------------------------------------


def test_gradient_steps_zero_collects_only(make_model, make_bdqn):
    model = make_model(gradient_steps=0)
    residual = [param.detach().clone() for param in model.policy.residual.parameters()]
    model.learn(100)
    assert model.replay_buffer.size() == 100
    assert model._n_updates == 0 and model.n_members == 0
    for before, after in zip(residual, model.policy.residual.parameters(), strict=True):
        assert th.equal(before, after)
    model.train(0, batch_size=16)  # as SB3 allows
    assert model._n_updates == 0
    for bad in (-2, 0.5, True):
        with pytest.raises(ValueError, match=r"gradient_steps must be an integer >= 0 \(0: collect transitions only"):
            make_bdqn(gradient_steps=bad)


# --- exploration_schedule is SB3's callable; the kind is exploration_schedule_type ---------------------------------


def test_exploration_schedule_is_sb3s_callable(algorithm, make_algorithm, tmp_path):
    base = dict(buffer_size=500, learning_starts=10, train_freq=4)
    model = make_algorithm(exploration_fraction=0.5, exploration_final_eps=0.1, **base)
    assert model.exploration_schedule_type == "linear" and isinstance(model.exploration_schedule, LinearSchedule)
    assert model.exploration_schedule(1.0) == 1.0
    assert model.exploration_schedule(0.75) == pytest.approx(0.55)  # the midpoint of the linear part
    model.learn(100)
    assert model.exploration_rate == model.exploration_schedule(model._current_progress_remaining)

    model = make_algorithm(exploration_schedule_type="exponential", exploration_decay=1e-2, **base)
    assert isinstance(model.exploration_schedule, ExponentialSchedule) and model.exploration_schedule(1.0) == 1.0
    model.learn(150)
    assert model.num_timesteps == 152  # train_freq=4: SB3 completes the last rollout
    expected = 0.05 + 0.95 * math.exp(-1e-2 * 152)  # the thesis' closed form, bit for bit
    assert model.exploration_rate == expected == model.exploration_schedule(model._current_progress_remaining)
    model.save(tmp_path / "model.zip")
    loaded = algorithm.load(tmp_path / "model.zip", env=gym.make("CartPole-v1"))
    assert loaded.exploration_schedule_type == "exponential"
    assert loaded.exploration_schedule(loaded._current_progress_remaining) == expected
    loaded.learn(48, reset_num_timesteps=False)
    assert loaded.num_timesteps == 200 and loaded.exploration_rate == 0.05 + 0.95 * math.exp(-1e-2 * 200)

    name = algorithm.__name__
    with pytest.raises(
        ValueError, match=rf"{name}: exploration_schedule is the schedule callable .* exploration_schedule_type"
    ):
        make_algorithm(exploration_schedule="exponential")
    with pytest.raises(ValueError, match="exploration_schedule_type"):
        algorithm.load(tmp_path / "model.zip", exploration_schedule="exponential")
    with pytest.raises(ValueError, match="exploration_schedule_type must be one of"):
        make_algorithm(exploration_schedule_type="cosine")


# --- predict on a non-finite observation -------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("deterministic", [True, False])
def test_predict_refuses_non_finite_observations(make_bdqn, bad, deterministic):
    model = make_bdqn(buffer_size=100)
    obs = np.array([0.1, bad, 0.0, 0.0], np.float32)
    with pytest.raises(NonFiniteError, match=r"predict got a non-finite observation \(NaN or inf, at index \[\[1\]\]\)"):
        model.predict(obs, deterministic=deterministic)
    batch = np.zeros((3, 4), np.float32)
    batch[2, 3] = bad
    with pytest.raises(NonFiniteError, match=r"at index \[\[2, 3\]\]"):
        model.predict(batch, deterministic=deterministic)
    assert model.predict(np.zeros((3, 4), np.float32), deterministic=deterministic)[0].shape == (3,)
    # huge finite values are not refused (only their sum overflows)
    assert model.predict(np.full(4, 3e38, np.float32), deterministic=deterministic)[0] in (0, 1)

    image = ImageEnv(dict_obs=True)
    dict_model = make_bdqn(image, "MultiInputPolicy", buffer_size=100, policy_kwargs=dict(net_arch=[8]))
    obs = image.observation_space.sample()
    obs["vector"][0] = bad
    with pytest.raises(NonFiniteError, match=r"non-finite observation\['vector'\]"):
        dict_model.predict(obs, deterministic=deterministic)

    unchecked = make_bdqn(buffer_size=100, check_finite=False)
    action, _ = unchecked.predict(np.array([0.1, bad, 0.0, 0.0], np.float32), deterministic=deterministic)
    assert unchecked.action_space.contains(int(action))


# --- load_replay_buffer: a buffer built with other settings is refused ----------------------------------------------


@pytest.mark.parametrize(
    "saved, model, setting",
    [
        (dict(n_steps=3), dict(), "n_steps=3"),
        (dict(), dict(n_steps=3), "n_steps=1"),
        (dict(n_steps=3, gamma=0.9), dict(n_steps=3), "gamma=0.9"),
        (dict(replay_buffer_class=PrioritizedReplayBuffer), dict(), "is a PrioritizedReplayBuffer"),
        (dict(), dict(replay_buffer_class=PrioritizedReplayBuffer), "is a IndexedReplayBuffer"),
        (
            dict(replay_buffer_class=PrioritizedReplayBuffer, replay_buffer_kwargs=dict(alpha=0.8)),
            dict(replay_buffer_class=PrioritizedReplayBuffer),
            "alpha=0.8",
        ),
        (dict(buffer_size=300), dict(), "buffer_size"),
    ],
    ids=["n_steps_3_to_1", "n_steps_1_to_3", "gamma", "per_to_uniform", "uniform_to_per", "alpha", "buffer_size"],
)
def test_load_replay_buffer_of_other_settings(make_model, saved, model, setting, tmp_path):
    source = make_model(**saved)
    source.learn(30)
    source.save_replay_buffer(tmp_path / "buffer.pkl")
    target = make_model(**model)
    target.learn(30)
    previous = target.replay_buffer
    with pytest.raises(ValueError, match=rf"replay buffer .*buffer.pkl.* {setting}.*start a new buffer"):
        target.load_replay_buffer(tmp_path / "buffer.pkl")
    assert target.replay_buffer is previous
    # the same settings load
    same = make_model(**saved)
    same.load_replay_buffer(tmp_path / "buffer.pkl")
    assert same.replay_buffer.size() == 30


def test_loaded_buffer_defaults_come_from_the_class_and_its_bases():
    # PrioritizedReplayBuffer names alpha; n_steps and gamma reach it from IndexedReplayBuffer through **kwargs
    per = _constructor_defaults(PrioritizedReplayBuffer)
    assert (per["alpha"], per["beta"], per["n_steps"], per["gamma"], per["n_envs"]) == (0.6, 0.4, 1, 0.99, 1)
    # the nearest class' default wins
    assert _constructor_defaults(IndexedNStepReplayBuffer)["n_steps"] == 3
    assert _constructor_defaults(IndexedReplayBuffer)["n_steps"] == 1


# --- save through a symbolic link, keeping the file's permissions ---------------------------------------------------


def test_save_writes_through_links_and_keeps_permissions(make_model, tmp_path):
    model = make_model()
    (tmp_path / "real").mkdir()
    (tmp_path / "links").mkdir()
    real, link = tmp_path / "real" / "model.zip", tmp_path / "links" / "link.zip"
    model.save(real)
    link.symlink_to(real)
    model.learn(45)
    model.save(link)
    assert link.is_symlink() and link.resolve() == real.resolve()
    assert BDQN.load(real).n_members == 2  # the target holds the new model
    buffer_real, buffer_link = tmp_path / "real" / "buffer.pkl", tmp_path / "links" / "buffer.pkl"
    buffer_link.symlink_to(buffer_real)  # dangling: the save creates its target
    model.save_replay_buffer(buffer_link)
    assert buffer_link.is_symlink() and buffer_real.is_file()
    assert sorted(path.name for path in tmp_path.rglob("*")) == [
        "buffer.pkl",
        "buffer.pkl",
        "link.zip",
        "links",
        "model.zip",
        "real",
    ]

    real.chmod(0o600)
    buffer_real.chmod(0o640)
    model.save(real)
    model.save_replay_buffer(buffer_link)
    assert stat.S_IMODE(real.stat().st_mode) == 0o600 and stat.S_IMODE(buffer_real.stat().st_mode) == 0o640
    umask = os.umask(0)
    os.umask(umask)
    model.save(tmp_path / "new.zip")
    assert stat.S_IMODE((tmp_path / "new.zip").stat().st_mode) == 0o666 & ~umask


# --- a truncated checkpoint: the documented error, wherever it is cut ------------------------------------------------


@pytest.fixture(scope="module")
def checkpoint(make_model, tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("checkpoint") / "model.zip"
    model = make_model(policy_kwargs=dict(net_arch=[256, 256]))
    model.learn(25)  # an optimizer state of about 0.5 MB: the last members of the zip file are large
    model.save(path)
    return path.read_bytes()


def _cuts(size: int) -> list[int]:
    return [1, 100, 1000, 10_000, 45_000, *(size * tenth // 10 for tenth in range(1, 10))]


@pytest.mark.parametrize("cut", range(14))
def test_truncated_checkpoint(checkpoint, cut, tmp_path):
    cut = _cuts(len(checkpoint))[cut]
    (tmp_path / "cut.zip").write_bytes(checkpoint[:-cut])
    with pytest.raises(ValueError, match=r"BDQN: cannot load .*cut\.zip.*truncated or corrupted"):
        BDQN.load(tmp_path / "cut.zip")
    with open(tmp_path / "cut.zip", "rb") as file, pytest.raises(ValueError, match="truncated or corrupted"):
        BDQN.load(file)


def test_flipped_byte_and_optimized_python(checkpoint, tmp_path):
    flipped = bytearray(checkpoint)
    flipped[len(flipped) // 2] ^= 0xFF
    (tmp_path / "flipped.zip").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match="truncated or corrupted"):
        BDQN.load(tmp_path / "flipped.zip")
    (tmp_path / "cut.zip").write_bytes(checkpoint[:-1000])
    # under python -O (no assertions) the same error
    script = "import sys\nfrom sb3_bdqn import BDQN\ntry:\n    BDQN.load(sys.argv[1])\nexcept ValueError as e:\n    print(e)"
    root = str(pathlib.Path(__file__).resolve().parents[1])  # this checkout's package
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])}
    command = [sys.executable, "-O", "-c", script, str(tmp_path / "cut.zip")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)
    assert "truncated or corrupted" in result.stdout, result.stderr[-2000:]
    # a complete file object is read from where it was, and loads
    buffer = io.BytesIO(checkpoint)
    assert BDQN.load(buffer).n_members == 1


# --- sb3-bdqn train -i: a checkpoint without its replay buffer -------------------------------------------------------


def test_resume_prefers_a_checkpoint_with_its_buffer(tmp_path):
    from sb3_bdqn.cli import train_arguments
    from sb3_bdqn.zoo import resolve_trained_agent

    for name in ["rl_model_100_steps.zip", "rl_model_replay_buffer_100_steps.pkl", "rl_model_200_steps.zip"]:
        (tmp_path / name).write_bytes(b"")
    complete, incomplete = tmp_path / "rl_model_100_steps.zip", tmp_path / "rl_model_200_steps.zip"
    assert resolve_trained_agent(tmp_path) == complete
    with pytest.warns(UserWarning, match=r"rl_model_replay_buffer_200_steps\.pkl is missing .* resuming from .*100_steps"):
        assert resolve_trained_agent(incomplete) == complete
    assert resolve_trained_agent(complete) == complete
    with pytest.warns(UserWarning, match=r"rl_model_replay_buffer_200_steps\.pkl is missing"):
        arguments = train_arguments(["--algo", "bdqn", "--env", "CartPole-v1", "-i", str(incomplete)])
    assert arguments[arguments.index("-i") + 1] == str(complete)
    arguments = train_arguments(["--algo", "bdqn", f"--trained-agent={tmp_path}"])
    assert f"--trained-agent={complete}" in arguments

    (tmp_path / "rl_model_replay_buffer_100_steps.pkl").unlink()
    with pytest.warns(UserWarning, match=r"rl_model_replay_buffer_200_steps\.pkl is missing: .* EMPTY replay buffer"):
        assert resolve_trained_agent(incomplete) == incomplete
    with pytest.raises(SystemExit, match=r"no rl_model_N_steps\.zip saved with its replay buffer"):
        resolve_trained_agent(tmp_path)


# --- errors from the environment, with the step: a reward array, a Discrete observation out of range, a missing key ---


class BadEnv(gym.Env):
    """Good at reset; from its first step on: a reward array, an observation outside Discrete(4), or a missing key."""

    def __init__(self, kind: str, bad: bool = True) -> None:
        self.kind, self.bad = kind, bad
        vector = spaces.Box(-1, 1, (2,), np.float32)
        self.observation_space = {
            "reward": vector,
            "discrete": spaces.Discrete(4),
            "dict": spaces.Dict({"a": vector, "b": vector}),
        }[kind]
        self.action_space = spaces.Discrete(2)

    def _obs(self, step: bool) -> Any:
        if self.kind == "discrete":
            return 99 if step and self.bad else 1
        if self.kind == "dict":
            obs = {"a": np.zeros(2, np.float32), "b": np.zeros(2, np.float32)}
            if step and self.bad:
                del obs["b"]
            return obs
        return np.zeros(2, np.float32)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        return self._obs(False), {}

    def step(self, action: int) -> tuple[Any, Any, bool, bool, dict]:
        reward = np.array([1.0, 2.0]) if self.kind == "reward" and self.bad else 1.0
        return self._obs(True), reward, False, False, {}


@pytest.mark.parametrize("vec_env", [False, True], ids=["gym_env", "dummy_vec_env"])
@pytest.mark.parametrize(
    "kind, message",
    [
        ("reward", r"reward .*(must be a scalar|a reward must be a scalar)"),
        ("discrete", r"observation.* \[?99\]? .*outside its space Discrete\(4\)"),
        ("dict", r"(lacks the key\(s\) \['b'\]|without the key 'b')"),
    ],
)
def test_environment_errors_name_the_step(make_model, kind, message, vec_env):
    policy = "MultiInputPolicy" if kind == "dict" else "MlpPolicy"
    env: Any = DummyVecEnv([lambda: BadEnv(kind)]) if vec_env else BadEnv(kind)
    model = make_model(env, policy)
    with pytest.raises(ValueError, match=r"^BDQN: .*step 1\b") as error:
        model.learn(20)
    assert re.search(message, str(error.value)), str(error.value)
    # the same setup with a valid environment learns
    good: Any = DummyVecEnv([lambda: BadEnv(kind, bad=False)]) if vec_env else BadEnv(kind, bad=False)
    model = make_model(good, policy)
    model.learn(50)
    assert model.n_members == 2


# --- a huge finite reward: the non-finite loss it causes names it --------------------------------------------------


class HugeRewardAt(gym.Wrapper):
    """Returns the reward 1e30 at its step ``step``."""

    def __init__(self, env: gym.Env, step: int) -> None:
        super().__init__(env)
        self.huge_step, self.steps = step, 0

    def step(self, action: Any) -> Any:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        return obs, 1e30 if self.steps == self.huge_step else reward, terminated, truncated, info


def test_huge_reward_is_named_in_the_non_finite_error(make_model):
    model = make_model(HugeRewardAt(gym.make("CartPole-v1"), step=30), loss="mse", batch_size=64)
    error = r"non-finite loss .* reward of 1e\+30 \(env index 0, stored at about step 30\)"
    with np.errstate(over="ignore", invalid="ignore"), pytest.raises(NonFiniteError, match=error):  # the loss overflows
        model.learn(200)
    assert 30 <= model.num_timesteps < 60
    # without a huge reward the error says nothing of rewards
    assert make_model().learn(40)._huge_reward_hint() == ""
