"""
What SB3's own DQN tests check, on BDQN: the n-step buffer is SB3's ``NStepReplayBuffer``, ``tau`` (the fraction of
the residual a merge moves into the target), batch norm and dropout in train and eval mode, and the other assertions
of the SB3 tests whose premise contradicts BDQN (``scripts/sb3_suite_conftest.py``).
"""

import copy
import functools
import importlib.util
import io
import pathlib
import tarfile
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_bdqn import BDQN, IndexedDictReplayBuffer, IndexedNStepReplayBuffer, IndexedReplayBuffer


class BatchNormDropoutExtractor(BaseFeaturesExtractor):
    """SB3's test extractor: the flattened observation, batch-normalised, with dropout 0.5."""

    def __init__(self, observation_space: gym.Space) -> None:
        super().__init__(observation_space, get_flattened_obs_dim(observation_space))
        self.flatten = nn.Flatten()
        self.batch_norm = nn.BatchNorm1d(self._features_dim)
        self.dropout = nn.Dropout(0.5)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.dropout(self.batch_norm(self.flatten(observations)))


BATCH_NORM_POLICY = dict(net_arch=[16], features_extractor_class=BatchNormDropoutExtractor)


@pytest.fixture(scope="module")
def make_model(make_bdqn: Callable[..., BDQN]) -> Callable[..., BDQN]:
    """This file's models: learning from step 10, a merge every 20 steps, a buffer of 500."""
    return functools.partial(make_bdqn, buffer_size=500, learning_starts=10, target_update_interval=20)


def observations(n: int = 16, seed: int = 0) -> th.Tensor:
    """CartPole-like observations ``[n, 4]``."""
    return th.as_tensor(np.random.default_rng(seed).normal(size=(n, 4)).astype(np.float32))


def clones(tensors: Any) -> list[th.Tensor]:
    return [tensor.detach().clone() for tensor in tensors]


def all_equal(first: list[th.Tensor], second: Any) -> bool:
    second = list(second)
    return len(first) == len(second) and all(th.equal(a, b) for a, b in zip(first, second, strict=True))


# --- n-step returns: SB3's NStepReplayBuffer ---


def test_n_step_buffer_is_sb3s_with_the_same_training(make_model):
    model = make_model(n_steps=3, gamma=0.9)
    assert isinstance(model.replay_buffer, NStepReplayBuffer)
    assert type(model.replay_buffer) is IndexedNStepReplayBuffer
    assert (model.replay_buffer.n_steps, model.replay_buffer.gamma) == (3, 0.9)
    model.learn(80)
    # built after the first one learned: the seed sets the global random generators at construction
    reference = make_model(n_steps=3, gamma=0.9, replay_buffer_class=IndexedReplayBuffer)
    assert type(reference.replay_buffer) is IndexedReplayBuffer and reference.replay_buffer.n_steps == 3
    reference.learn(80)
    assert model.n_members == reference.n_members > 0
    # the same batches and the same n-step returns: the same training, bit for bit
    assert all_equal(clones(model.policy.state_dict().values()), reference.policy.state_dict().values())
    # one-step and Dict buffers are as before
    assert type(make_model().replay_buffer) is IndexedReplayBuffer
    dict_env = gym.wrappers.TransformObservation(
        gym.make("CartPole-v1"), lambda obs: {"x": obs}, spaces.Dict({"x": gym.make("CartPole-v1").observation_space})
    )
    assert type(make_model(env=dict_env, policy="MultiInputPolicy", n_steps=3).replay_buffer) is IndexedDictReplayBuffer


def test_n_step_buffer_refuses_optimize_memory_usage():
    space = spaces.Box(-1, 1, (3,), np.float32)
    with pytest.raises(ValueError, match="n_steps > 1 is not supported with optimize_memory_usage=True"):
        IndexedNStepReplayBuffer(10, space, spaces.Discrete(2), optimize_memory_usage=True)
    buffer = IndexedNStepReplayBuffer(10, space, spaces.Discrete(2), "cpu")
    assert (buffer.n_steps, buffer.gamma) == (3, 0.99)  # SB3's defaults


def test_n_step_buffer_round_trip(make_model, tmp_path):
    model = make_model(n_steps=3)
    model.learn(60)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = make_model(n_steps=3)
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert type(loaded.replay_buffer) is IndexedNStepReplayBuffer and loaded.replay_buffer.n_steps == 3
    assert np.array_equal(loaded.replay_buffer.rewards, model.replay_buffer.rewards)


# --- tau: Q^T <- Q^T + tau * Q^R, the residual going on as (1 - tau) * Q^R ---


@pytest.mark.parametrize("policy_kwargs", [None, BATCH_NORM_POLICY], ids=["mlp", "batch_norm_member"])
def test_soft_merge(make_model, policy_kwargs):
    model = make_model(tau=0.25, policy_kwargs=policy_kwargs, target_update_interval=10_000)
    model.learn(60)
    assert model.n_members == 0
    obs = observations()
    model.policy.set_training_mode(False)
    with th.no_grad():
        q_before, target_before = model.q_net(obs), model.q_net_target(obs)
        residual_before = model.q_net.residual_forward(obs)
    assert residual_before.abs().max() > 0
    optimizer_state = copy.deepcopy(model.policy.optimizer.state_dict()["state"])
    assert model.merge()
    assert model.n_members == 1
    with th.no_grad():
        q_after, target_after = model.q_net(obs), model.q_net_target(obs)
        residual_after = model.q_net.residual_forward(obs)
    # Q~ is unchanged, as DQN's online network by a soft update; the target moved by tau * Q^R
    th.testing.assert_close(q_after, q_before)
    th.testing.assert_close(target_after, target_before + 0.25 * residual_before)
    th.testing.assert_close(residual_after, 0.75 * residual_before)
    # the residual goes on: its optimizer state is kept
    kept = model.policy.optimizer.state_dict()["state"]
    assert kept.keys() == optimizer_state.keys() and len(kept) > 0
    assert all(th.equal(kept[key]["exp_avg"], optimizer_state[key]["exp_avg"]) for key in kept)


def test_soft_merge_keeps_cached_targets_exact(make_model):
    model = make_model(tau=0.5)
    model.learn(100)
    assert model.n_members > 0 and model.target_cache is not None
    model.refresh_target_cache()
    buffer = model.replay_buffer
    stored = th.as_tensor(buffer.observations[: buffer.pos, 0])
    with th.no_grad():
        expected = model.q_net_target(stored).numpy()
    np.testing.assert_allclose(model.target_cache.values[: buffer.pos, 0], expected, rtol=1e-5, atol=1e-5)


def test_tau_zero_keeps_the_target(make_model):
    model = make_model(tau=0.0)
    model.learn(100)
    assert model.n_members == 0 and model._n_updates > 0
    residual = clones(model.policy.residual.parameters())
    assert not model.merge()
    assert model.n_members == 0 and all_equal(residual, model.policy.residual.parameters())


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "0.5", None])
def test_tau_outside_zero_one_is_an_error(make_model, bad):
    with pytest.raises(ValueError, match=r"tau must be a number in \[0, 1\]"):
        make_model(tau=bad)


def test_tau_with_shrinkage_or_residual_schedule_is_an_error(make_model):
    with pytest.raises(ValueError, match=r"tau=0.5 and shrinkage=0.5 cannot both differ from 1"):
        make_model(tau=0.5, policy_kwargs=dict(shrinkage=0.5))
    with pytest.raises(ValueError, match=r"tau=0.5 needs residual_schedule=None"):
        make_model(tau=0.5, residual_schedule=dict(kind="linear", final=[8]))
    assert make_model(policy_kwargs=dict(shrinkage=0.5)).tau == 1.0


def test_tau_set_after_construction_is_checked_at_the_merge(make_model):
    model = make_model()
    model.learn(15)
    model.tau = 2.0
    with pytest.raises(ValueError, match=r"tau must be a number in \[0, 1\]"):
        model.merge()


def test_tau_save_load(make_model, tmp_path):
    model = make_model(tau=0.3)
    model.learn(100)
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip")
    assert loaded.tau == 0.3 and loaded.n_members == model.n_members > 0
    obs = observations()
    with th.no_grad():
        th.testing.assert_close(loaded.q_net(obs), model.q_net(obs), rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"tau must be a number in \[0, 1\]"):
        BDQN.load(tmp_path / "model.zip", custom_objects=dict(tau=-1.0))


# --- batch norm and dropout: train and eval modes as SB3 sets them ---


def member_state(model: BDQN) -> list[th.Tensor]:
    ensemble = model.q_net_target.ensemble
    return clones([*ensemble.member_params, *ensemble.member_buffers])


def test_batch_norm_residual_trains_and_frozen_members_never_change(make_model):
    model = make_model(policy_kwargs=BATCH_NORM_POLICY)
    batch_norm = model.q_net.residual.extractor.batch_norm
    bias, running_mean = clones([batch_norm.bias, batch_norm.running_mean])
    model.learn(65)
    assert model.n_members == 3
    # the residual's statistics and parameters change in train mode
    assert not th.isclose(batch_norm.running_mean, running_mean).any()
    assert not th.isclose(batch_norm.bias, bias).all()
    members = member_state(model)
    model.learn(40, reset_num_timesteps=False)
    assert model.n_members == 5
    # the frozen members' parameters and running statistics are those they were merged with
    for before, after in zip(members, member_state(model), strict=True):
        assert th.equal(before, after[: len(before)])
    # the members evaluate in eval mode: no dropout (the same output twice), running statistics used
    assert not model.q_net_target.training
    obs = observations()
    model.policy.set_training_mode(True)
    with th.no_grad():
        assert th.equal(model.q_net_target(obs), model.q_net_target(obs))
    first = model.q_net_target.ensemble.member(0)
    assert not first.training
    with th.no_grad():
        th.testing.assert_close(first(obs), model.q_net_target.ensemble.member(0)(obs))


def test_batch_norm_collecting_only_changes_nothing(make_model):
    model = make_model(policy_kwargs=BATCH_NORM_POLICY, gradient_steps=0)
    state = clones(model.policy.state_dict().values())
    model.learn(60)
    assert model.n_members == 0
    assert all_equal(state, model.policy.state_dict().values())


def test_dropout_predict_is_deterministic_in_eval_mode(make_model):
    model = make_model(policy_kwargs=BATCH_NORM_POLICY)
    model.learn(45)
    assert model.n_members == 2
    state = clones(model.policy.state_dict().values())
    obs = np.random.default_rng(1).normal(size=(32, 4)).astype(np.float32)
    first, _ = model.predict(obs, deterministic=True)
    for _ in range(5):
        np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], first)
    assert all_equal(state, model.policy.state_dict().values())
    # in train mode the residual's dropout acts
    model.policy.set_training_mode(True)
    with th.no_grad():
        outputs = [model.q_net.residual_forward(th.as_tensor(obs)) for _ in range(2)]
    assert not th.equal(*outputs)


def test_batch_norm_save_load(make_model, tmp_path):
    model = make_model(policy_kwargs=BATCH_NORM_POLICY)
    model.learn(65)
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip")
    assert loaded.n_members == model.n_members == 3
    assert all_equal(member_state(model), member_state(loaded))
    residual = model.q_net.residual.extractor.batch_norm
    assert th.equal(loaded.q_net.residual.extractor.batch_norm.running_mean, residual.running_mean)
    obs = np.random.default_rng(2).normal(size=(32, 4)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])


def target_state(model: BDQN) -> list[th.Tensor]:
    return clones(model.q_net_target.state_dict().values())


# --- SB3's test_features_extractor_target_net, its premise (paired parameters) set aside ---


class SmallImageEnv(gym.Env):
    """Random 1x36x36 uint8 images, two actions, reward 1 for action 1, episodes of 20 steps."""

    observation_space = spaces.Box(0, 255, (1, 36, 36), np.uint8)
    action_space = spaces.Discrete(2)

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._steps += 1
        return self.observation_space.sample(), float(action == 1), False, self._steps >= 20, {}


@pytest.mark.parametrize("share_features_extractor", [False, True], ids=["own_extractors", "shared_extractor"])
def test_cnn_target_and_residual_updates(make_bdqn, share_features_extractor):
    kwargs = dict(
        buffer_size=100,
        learning_starts=50,
        policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=8), share_features_extractor=share_features_extractor),
        learning_rate=1e-3,
        target_update_interval=10,
        batch_size=16,
    )
    model = make_bdqn(SmallImageEnv(), "CnnPolicy", **kwargs).learn(10)
    residual, target = clones(model.q_net.residual.parameters()), target_state(model)
    # tau=0: a gradient step changes the residual, not the target
    model.tau = 0.0
    model.train(gradient_steps=1, batch_size=16)
    assert all_equal(target, target_state(model))
    assert not all_equal(residual, model.q_net.residual.parameters())
    # learning rate 0 and a merge with tau=0.01: the target changes (one member more), the residual's training does not
    model.lr_schedule = lambda _: 0.0
    model.tau = 0.01
    model.target_update_interval = 1
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(4)]))
    with th.no_grad():
        q_before = model.q_net(obs)
    model._on_step()
    assert model.n_members == 1
    with th.no_grad():
        th.testing.assert_close(model.q_net(obs), q_before)  # the soft merge leaves Q~ as it is
    residual = clones(model.q_net.residual.parameters())
    model.train(gradient_steps=1, batch_size=16)
    assert all_equal(residual, model.q_net.residual.parameters())
    assert not all_equal(target, target_state(model))


# --- the runner of SB3's suite (scripts/run_sb3_suite.py), on a local source distribution ---


def test_sb3_suite_runner_unpacks_only_the_tests(tmp_path):
    path = pathlib.Path(__file__).resolve().parent.parent / "scripts" / "run_sb3_suite.py"
    spec = importlib.util.spec_from_file_location("run_sb3_suite", path)
    assert spec is not None and spec.loader is not None
    runner = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(runner)
    cache = tmp_path / "cache"
    cache.mkdir()
    with tarfile.open(cache / "stable_baselines3-9.9.9.tar.gz", "w:gz") as tar:
        for name in ("tests/test_a.py", "pyproject.toml", "stable_baselines3/__init__.py", "setup.py"):
            data = f"# {name}\n".encode()
            info = tarfile.TarInfo(f"stable_baselines3-9.9.9/{name}")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    folder = runner.sb3_tests("9.9.9", cache)
    # the tests and pytest's settings, not SB3's package: the installed SB3 is the one tested
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == ["pyproject.toml", "tests", "tests/test_a.py"]
    (cache / "stable_baselines3-9.9.9.tar.gz").unlink()
    assert runner.sb3_tests("9.9.9", cache) == folder  # unpacked once


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(trainable_members=2), r"tau=0\.5 needs trainable_members=1 \(got 2\)"),
        (dict(residual_target="target_difference"), r"tau=0\.5 needs residual_target='bellman'"),
    ],
)
def test_soft_merge_refuses_the_window_and_target_differences(kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        BDQN("MlpPolicy", "CartPole-v1", tau=0.5, **kwargs)
