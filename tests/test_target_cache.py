import functools
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_bdqn import BDQN
from sb3_bdqn.bdqn import residual_step


@pytest.fixture
def make_model(make_bdqn):
    """This file's models: the small settings with a buffer of 600 (it wraps around) and hidden layers of 16 and 8."""
    return functools.partial(make_bdqn, buffer_size=600, policy_kwargs=dict(net_arch=[16, 8]))


def _expected_cache(model: BDQN) -> tuple[np.ndarray, np.ndarray]:
    buffer = model.replay_buffer
    with th.no_grad():
        values = [
            model.q_net_target(th.as_tensor(buffer.stored_observations(next_obs).reshape(-1, 4))).numpy()
            for next_obs in (False, True)
        ]
    return values[0], values[1]


def _cached(model: BDQN) -> tuple[np.ndarray, np.ndarray]:
    model.refresh_target_cache()
    size = model.replay_buffer.size()
    cache = model.target_cache
    return cache.values[:size].reshape(-1, 2), cache.next_values[:size].reshape(-1, 2)


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("n_steps", [1, 3])
def test_cache_matches_target_after_many_merges(make_model, n_envs, n_steps):
    # buffer of 600 wraps around during 2,000 steps: transitions from before and after merges are overwritten
    env = make_vec_env("CartPole-v1", n_envs=n_envs, seed=0)
    model = make_model(env, n_steps=n_steps)
    model.learn(2000)
    assert model.n_members == 20
    assert model.replay_buffer.full
    for cached, expected in zip(_cached(model), _expected_cache(model), strict=True):
        np.testing.assert_allclose(cached, expected, rtol=1e-5, atol=1e-5)
    assert model.target_cache.version == model.q_net_target.ensemble.fingerprint


def test_samples_carry_cached_targets(make_model):
    model = make_model()
    model.learn(500)
    model.refresh_target_cache()  # the newest transitions' values are computed lazily
    data = model.replay_buffer.sample(32)
    with th.no_grad():
        th.testing.assert_close(data.target_q, model.q_net_target(data.observations), rtol=1e-5, atol=1e-5)
        th.testing.assert_close(data.next_target_q, model.q_net_target(data.next_observations), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("double_q", [False, True])
def test_same_trajectory_with_and_without_cache(make_model, double_q):
    params = []
    for cache_targets in (True, False):
        model = make_model(cache_targets=cache_targets, double_q=double_q)
        model.learn(600)
        params.append(th.nn.utils.parameters_to_vector(model.policy.parameters()).detach())
        assert model.n_members == 6
    th.testing.assert_close(params[0], params[1], rtol=1e-4, atol=1e-5)


def test_cache_survives_save_and_load_of_the_buffer(make_model, tmp_path):
    model = make_model()
    model.learn(450)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = BDQN.load(tmp_path / "model.zip", env=model.get_env())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    # the saved cache was complete (refreshed before saving) and matches the loaded ensemble: loaded as is
    assert loaded.target_cache.n_stale == 0
    assert np.array_equal(loaded.target_cache.values, model.target_cache.values)
    assert loaded.target_cache.version == loaded.q_net_target.ensemble.fingerprint
    loaded.learn(300, reset_num_timesteps=False)
    for cached, expected in zip(_cached(loaded), _expected_cache(loaded), strict=True):
        np.testing.assert_allclose(cached, expected, rtol=1e-5, atol=1e-5)


def test_stale_cache_is_recomputed(make_model, tmp_path):
    model = make_model()
    model.learn(350)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.learn(300, reset_num_timesteps=False)
    # the buffer's cache belongs to the ensemble of 3 members, the model now has 6
    model.load_replay_buffer(tmp_path / "buffer.pkl")
    assert model.target_cache.version == model.q_net_target.ensemble.fingerprint
    for cached, expected in zip(_cached(model), _expected_cache(model), strict=True):
        np.testing.assert_allclose(cached, expected, rtol=1e-5, atol=1e-5)


def test_dict_observations_are_cached(make_model):
    env = gym.make("CartPole-v1")
    space = spaces.Dict(
        {"a": spaces.Box(-np.inf, np.inf, (2,), np.float32), "b": spaces.Box(-np.inf, np.inf, (2,), np.float32)}
    )
    env = gym.wrappers.TransformObservation(env, lambda obs: {"a": obs[:2], "b": obs[2:]}, space)
    model = make_model(env, "MultiInputPolicy")
    model.learn(400)
    model.refresh_target_cache()  # the newest transitions' values are computed lazily
    data = model.replay_buffer.sample(16)
    with th.no_grad():
        th.testing.assert_close(data.target_q, model.q_net_target(data.observations), rtol=1e-5, atol=1e-5)


def test_cache_refuses_buffers_without_indices(make_model):
    with pytest.raises(ValueError, match=r"cache_targets=True .* ReplayBuffer gives samples without their indices"):
        make_model(replay_buffer_class=ReplayBuffer, cache_targets=True)
    model = make_model(replay_buffer_class=ReplayBuffer, cache_targets=False)
    model.learn(200)
    # SB3's buffer, uncached targets: trains and merges on schedule
    assert model.target_cache is None and model.n_members == 2


def test_cache_refuses_observation_normalization(make_model):
    env = VecNormalize(make_vec_env("CartPole-v1"), norm_obs=True, norm_reward=False)
    with pytest.raises(ValueError, match=r"cache_targets=True .* VecNormalize\(norm_obs=True\)"):
        make_model(env, cache_targets=True)
    env = VecNormalize(make_vec_env("CartPole-v1"), norm_obs=False, norm_reward=True)
    model = make_model(env)
    model.learn(100)
    # normalized rewards only: the observations are stored as given, so the targets are cached
    assert model.target_cache is not None and model.n_members == 1


def test_new_transitions_are_filled_in_batches(make_model):
    model = make_model()
    model.learn(350)
    cache = model.target_cache
    # positions written since the last merge wait for a refresh unless a batch needed them
    assert 0 <= cache.n_stale <= 50
    model.refresh_target_cache()
    assert cache.n_stale == 0
    for cached, expected in zip(_cached(model), _expected_cache(model), strict=True):
        np.testing.assert_allclose(cached, expected, rtol=1e-5, atol=1e-5)


def test_training_never_uses_stale_values(make_model, monkeypatch):
    model = make_model()
    model.learn(250)
    checked = []
    bellman = residual_step.bellman_residual

    def check(replay_data, target_values, next_target_values, *args):
        if isinstance(target_values, np.ndarray):  # the path train() takes on the CPU (NumPy step or autograd)
            with th.no_grad():
                np.testing.assert_allclose(
                    target_values, model.q_net_target(replay_data.observations).numpy(), rtol=1e-5, atol=1e-5
                )
                np.testing.assert_allclose(
                    next_target_values, model.q_net_target(replay_data.next_observations).numpy(), rtol=1e-5, atol=1e-5
                )
            checked.append(True)
        return bellman(replay_data, target_values, next_target_values, *args)

    monkeypatch.setattr(residual_step, "bellman_residual", check)
    model.learn(300, reset_num_timesteps=False)
    assert len(checked) == 300


def test_merge_is_one_call(make_model):
    model = make_model()
    model.learn(450)  # the last transitions wait for a refresh; a residual has trained since the last merge
    cache, policy = model.target_cache, model.policy
    assert cache.n_stale > 0 and cache.buffer is model.replay_buffer and cache.target is model.q_net_target
    merged = []

    def merge_target():
        merged.append(policy.n_members)
        policy.merge(1, 1.0)

    n_members = policy.n_members
    cache.merge(model.q_net.residual_forward, policy.shrinkage, merge_target)
    assert merged == [n_members] and policy.n_members == n_members + 1
    assert cache.n_stale == 0 and cache.version == model.q_net_target.ensemble.fingerprint
    size = model.replay_buffer.size()
    for cached, expected in zip(
        (cache.values[:size].reshape(-1, 2), cache.next_values[:size].reshape(-1, 2)), _expected_cache(model), strict=True
    ):
        np.testing.assert_allclose(cached, expected, rtol=1e-5, atol=1e-5)


def test_pickled_cache_leaves_out_what_it_serves(make_model):
    model = make_model()
    model.learn(300)
    model.refresh_target_cache()
    copy = pickle.loads(pickle.dumps(model.replay_buffer)).target_cache
    assert not {"_buffer", "_target", "_device"} & set(vars(copy))
    assert np.array_equal(copy.values, model.target_cache.values) and copy.version == model.target_cache.version
    copy.stored()
    with pytest.raises(AssertionError, match="bind"):
        copy.refresh()
    copy.bind(model.replay_buffer, model.q_net_target, model.device).refresh()  # bound, it serves the model's buffer
    assert copy.n_stale == 0 and copy.stale_start == model.replay_buffer.pos
