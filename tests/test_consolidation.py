"""
Consolidation (consolidate_every): member counts, the distillation, the cached targets, interactions (the save/load
round trip: tests/test_save_load.py).
"""

import functools
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

import sb3_bdqn.bdqn.bdqn as bdqn_module
import sb3_bdqn.bdqn.consolidation as consolidation_module
from sb3_bdqn import BDQN, PrioritizedReplayBuffer
from sb3_bdqn.bdqn.consolidation import distillation_error
from sb3_bdqn.bdqn.memory_budget import EnsembleMemoryWarning, warn_memory_budget


@pytest.fixture
def make_model(make_bdqn):
    """This file's models: the small settings (a merge every 100 steps) with one hidden layer of 16."""
    return functools.partial(make_bdqn, policy_kwargs=dict(net_arch=[16]), consolidation_steps=200)


def _parameters(model: BDQN) -> list[th.Tensor]:
    return [value.detach().clone() for value in model.policy.state_dict().values()]


def _stored_obs(model: BDQN) -> th.Tensor:
    buffer = model.replay_buffer
    return th.as_tensor(buffer.observations[: buffer.size()].reshape(-1, *model.observation_space.shape))


def _spy_on_consolidations(model: BDQN, monkeypatch: pytest.MonkeyPatch) -> list[tuple[th.Tensor, th.Tensor, float]]:
    """``Q^T`` on the stored states just before and after each consolidation, and the error it returned."""
    seen = []
    original = consolidation_module.consolidate

    def spy(policy, buffer, *args):
        obs = _stored_obs(model)
        with th.no_grad():
            before = policy.q_net_target(obs)
        error = original(policy, buffer, *args)
        with th.no_grad():
            seen.append((before, policy.q_net_target(obs), error))
        return error

    monkeypatch.setattr(consolidation_module, "consolidate", spy)
    return seen


def test_default_is_unchanged(make_model):
    # no consolidation before the consolidate_every-th merge: bit for bit the run without the option
    runs = [make_model(consolidate_every=every).learn(450) for every in (None, 10)]
    assert all(model.n_members == 4 and model.n_consolidations == 0 for model in runs)
    for a, b in zip(_parameters(runs[0]), _parameters(runs[1]), strict=True):
        assert th.equal(a, b)
    assert BDQN("MlpPolicy", "CartPole-v1").consolidate_every is None


def test_members_after_four_merges_and_the_distillation_fits(make_model, monkeypatch):
    model = make_model(consolidate_every=2, consolidation_steps=1500)
    seen = _spy_on_consolidations(model, monkeypatch)
    recorded = []
    model.learn(450)  # merges at 100, 200 (consolidation), 300, 400 (consolidation)
    assert (model.n_merges, model.n_consolidations, model.n_members) == (4, 2, 1)
    logger = configure(None, [])
    model.set_logger(logger)  # kept by the next learn calls
    monkeypatch.setattr(logger, "record", lambda key, value, *args, **kwargs: recorded.append((key, value)))
    model.learn(100, reset_num_timesteps=False)  # merge 5: 1 plus those merged since
    assert (model.n_merges, model.n_consolidations, model.n_members) == (5, 2, 2)
    model.learn(100, reset_num_timesteps=False)  # merge 6: the third consolidation
    assert (model.n_merges, model.n_consolidations, model.n_members) == (6, 3, 1)
    assert len(seen) == 3
    for before, after, error in seen:
        # the distilled Q^T approximates the previous one on the replay states, and the logged error says so
        relative = float((after - before).pow(2).mean() / before.pow(2).mean())
        assert relative < 0.02 and error < 0.02
    keys = dict(recorded)
    assert keys["train/n_consolidations"] == 3 and keys["train/distillation_error"] == seen[-1][2]
    assert keys["train/n_members"] == 1


def test_distillation_error_is_relative():
    network = th.nn.Linear(3, 2)
    inputs = th.randn(50, 3)
    with th.no_grad():
        values = network(inputs)
    assert distillation_error(network, inputs, lambda x: network(x)) == 0.0
    assert distillation_error(network, inputs, lambda x: 2 * network(x)) == pytest.approx(0.25, rel=1e-5)
    assert distillation_error(network, inputs, lambda x: th.zeros_like(values)) == float("inf")


def test_distillation_starts_from_the_first_member(make_model):
    model = make_model(consolidate_every=2, consolidation_steps=1)
    model.learn(150)
    ensemble = model.q_net_target.ensemble
    first = [tensor.clone() for tensor in ensemble.member_tensors(0)]
    model.learn(100, reset_num_timesteps=False)  # the consolidation: one Adam step from the first member
    assert model.n_consolidations == 1
    moved = [(tensor - start).abs().max() for tensor, start in zip(ensemble.member_tensors(0), first, strict=True)]
    learning_rate = model.learning_rate
    assert all(0 < float(delta) <= 1.01 * learning_rate for delta in moved)


def test_cache_is_recomputed_exactly(make_model):
    env = make_vec_env("CartPole-v1", n_envs=2, seed=0)
    model = make_model(env=env, consolidate_every=2, buffer_size=300, n_steps=3)
    model.learn(700)
    assert model.n_consolidations >= 1 and model.replay_buffer.full
    cache = model.target_cache
    assert cache.version == model.q_net_target.ensemble.fingerprint
    model.refresh_target_cache()
    buffer = model.replay_buffer
    with th.no_grad():
        for values, next_obs in ((cache.values, False), (cache.next_values, True)):
            obs = th.as_tensor(buffer.stored_observations(next_obs).reshape(-1, 4))
            np.testing.assert_allclose(values.reshape(-1, 2), model.q_net_target(obs).numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("double_q", [False, True])
def test_same_training_with_and_without_cache(make_model, double_q):
    runs = [make_model(consolidate_every=2, cache_targets=cached, double_q=double_q).learn(550) for cached in (True, False)]
    assert [model.n_consolidations for model in runs] == [2, 2]
    for a, b in zip(_parameters(runs[0]), _parameters(runs[1]), strict=True):
        th.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("value", [0, -1, 1.5, "2", True])
def test_bad_consolidate_every(make_model, value):
    with pytest.raises(ValueError, match=r"consolidate_every must be an integer >= 1 .* or None"):
        make_model(consolidate_every=value)


@pytest.mark.parametrize(
    ("name", "value"),
    [("consolidation_steps", 0), ("consolidation_steps", 2.5), ("consolidation_arch", [0]), ("consolidation_arch", "64")],
)
def test_bad_consolidation_settings(make_model, name, value):
    with pytest.raises(ValueError, match=f"{name} must be"):
        make_model(consolidate_every=2, **{name: value})


def test_consolidation_arch_needs_the_depth_of_net_arch(make_model):
    with pytest.raises(ValueError, match="consolidation_arch must have as many hidden layers as net_arch"):
        make_model(consolidate_every=2, consolidation_arch=[8, 8])


def test_wider_distilled_network(make_model, tmp_path):
    model = make_model(consolidate_every=2, consolidation_arch=[32])
    model.learn(450)
    ensemble = model.q_net_target.ensemble
    # the distilled member lives in the group of its width, the members merged since in the own storages
    assert ensemble.member_widths == [[32]]
    model.learn(100, reset_num_timesteps=False)
    assert ensemble.member_widths == [[32], [16]]
    obs = _stored_obs(model)
    with th.no_grad():
        expected = sum(ensemble.member(index)(obs) for index in range(2))
        th.testing.assert_close(ensemble(obs), expected, rtol=1e-5, atol=1e-5)
    model.save(tmp_path / "model.zip")
    loaded = BDQN.load(tmp_path / "model.zip")
    assert loaded.consolidation_arch == [32] and loaded.q_net_target.ensemble.member_widths == [[32], [16]]
    assert loaded.q_net_target.ensemble.fingerprint == ensemble.fingerprint
    assert th.equal(loaded.q_net(obs), model.q_net(obs))


def test_merge_under_no_grad(make_model):
    model = make_model(consolidate_every=1)
    model.learn(150)
    assert model.n_consolidations == 1
    with th.no_grad():
        model._boosting.updates = max(model._boosting.updates, 1)
        assert model.merge()
    assert (model.n_merges, model.n_consolidations, model.n_members) == (2, 2, 1)


def test_memory_budget_counts_the_members_held(make_model, monkeypatch):
    member_nbytes = 1000
    with pytest.warns(EnsembleMemoryWarning, match="about 20 members"):
        warn_memory_budget(2000, 0, member_nbytes, 100, None, 5 * member_nbytes)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # at most consolidate_every + 1 members held
        warn_memory_budget(2000, 0, member_nbytes, 100, None, 5 * member_nbytes, max_held=4)
    calls = []
    monkeypatch.setattr(bdqn_module, "warn_memory_budget", lambda *args: calls.append(args))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # learn(1) merges nothing, and says so
        make_model(consolidate_every=3).learn(1)
        make_model().learn(1)
    assert [args[-1] for args in calls] == [4, None]


def test_memory_and_members_stay_bounded(make_model):
    counts, sizes = {}, {}
    for every in (None, 3):  # 12 merges: at steps 100, 200, ..., 1200
        model = make_model(consolidate_every=every, consolidation_steps=20)
        counts[every], sizes[every] = [], []
        for _ in range(12):
            model.learn(100, reset_num_timesteps=False)
            counts[every].append(model.n_members)
            sizes[every].append(model.q_net_target.ensemble.nbytes)
    member_nbytes = model.q_net_target.ensemble.member_nbytes
    assert counts[None] == list(range(1, 13)) and sizes[None][-1] == 12 * member_nbytes
    # consolidations at merges 3, 6, 9 and 12: between 1 and consolidate_every members held
    assert counts[3] == [1, 2, 1, 2, 3, 1, 2, 3, 1, 2, 3, 1]
    assert sizes[3] == [count * member_nbytes for count in counts[3]]


def test_max_members_counts_merges(make_model):
    model = make_model(consolidate_every=2, max_members=3)
    with pytest.warns(UserWarning, match="max_members=3 reached"):
        model.learn(650)
    assert (model.n_merges, model.n_consolidations, model.n_members) == (3, 1, 2)


def test_prioritized_replay_and_boosting_stop(make_model):
    stop = {"criterion": "bellman", "patience": 50}
    model = make_model(consolidate_every=2, replay_buffer_class=PrioritizedReplayBuffer, boosting_stop=stop, double_q=True)
    model.learn(450)
    assert (model.n_merges, model.n_consolidations, model.n_members) == (4, 2, 1)
    # the stopper saw one Bellman residual per scheduled merge
    assert len(model._boosting.stopper.history) == 4
    buffer = model.replay_buffer
    assert np.all(buffer.priorities[: buffer.size()] > 0)


def test_residual_schedule_follows_the_merges(make_model):
    schedule = {"type": "geometric", "factor": 0.8, "min": 2}
    model = make_model(consolidate_every=2, residual_schedule=schedule)
    model.learn(550)
    # the distilled member has the first member's sizes; the residuals' sizes follow the merges (5), not the members
    assert model.q_net_target.ensemble.member_widths == [[16], [round(16 * 0.8**4)]]
    assert model.q_net.residual_arch == [round(16 * 0.8**5)]
    assert model._numpy_step() is not None  # the NumPy update trains the residual as before


class BrightnessEnv(gym.Env):
    """Random 2x36x36 images; reward 1 for action 1 on a bright image and action 0 on a dark one."""

    observation_space = gym.spaces.Box(0, 255, (2, 36, 36), np.uint8)
    action_space = gym.spaces.Discrete(2)

    def _obs(self) -> np.ndarray:
        self._bright = bool(self.np_random.random() < 0.5)
        low = 128 if self._bright else 0
        return self.np_random.integers(low, low + 128, self.observation_space.shape, np.uint8)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self._steps = 0
        return self._obs(), {}

    def step(self, action):
        reward = float(int(action) == int(self._bright))
        self._steps += 1
        return self._obs(), reward, False, self._steps >= 20, {}


SMALL_CNN = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))


def test_cnn_policy_consolidates(make_bdqn):
    kwargs = dict(policy_kwargs=SMALL_CNN, buffer_size=300, learning_starts=40, train_freq=2, target_update_interval=40)
    model = make_bdqn(BrightnessEnv(), "CnnPolicy", consolidate_every=2, consolidation_steps=30, **kwargs)
    model.learn(170)  # merges at 80, 120 (consolidation) and 160
    assert (model.n_merges, model.n_consolidations, model.n_members) == (3, 1, 2)
    model.refresh_target_cache()
    data = model.replay_buffer.sample(8)
    with th.no_grad():
        th.testing.assert_close(data.target_q, model.q_net_target(data.observations), rtol=1e-5, atol=1e-5)
    shared = dict(SMALL_CNN, share_features_extractor=True)
    with pytest.raises(ValueError, match=r"consolidate_every cannot be combined with CnnPolicy\(share_features_extractor"):
        make_bdqn(BrightnessEnv(), "CnnPolicy", consolidate_every=2, policy_kwargs=shared)
    with pytest.raises(ValueError, match="consolidation_arch needs MlpPolicy"):
        make_bdqn(BrightnessEnv(), "CnnPolicy", consolidate_every=2, consolidation_arch=[8], policy_kwargs=SMALL_CNN)


def test_dict_observations(make_model):
    space = gym.spaces.Dict(
        {"a": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32), "b": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)}
    )
    env = gym.wrappers.TransformObservation(gym.make("CartPole-v1"), lambda obs: {"a": obs[:2], "b": obs[2:]}, space)
    model = make_model(env=env, policy="MultiInputPolicy", consolidate_every=2)
    model.learn(250)
    assert (model.n_merges, model.n_consolidations, model.n_members) == (2, 1, 1)


@pytest.mark.parametrize("cache_targets", [True, False])
def test_target_difference_keeps_the_last_member(make_model, monkeypatch, cache_targets):
    model = make_model(consolidate_every=2, residual_target="target_difference", cache_targets=cache_targets)
    seen = []
    original = consolidation_module.consolidate

    def spy(policy, *args):
        obs = _stored_obs(model)
        ensemble = policy.q_net_target.ensemble
        with th.no_grad():
            last = ensemble.member_output(obs, -1)
            before = policy.q_net_target(obs) - last
        error = original(policy, *args)
        with th.no_grad():
            # Q^T_{k-1} is distilled, the last member kept as it was
            assert th.equal(ensemble.member_output(obs, -1), last)
            seen.append((before, policy.q_net_target.previous_values(obs, policy.q_net_target(obs)), error))
        return error

    monkeypatch.setattr(consolidation_module, "consolidate", spy)
    model.learn(450)  # consolidations at merges 2 (of one member: a copy) and 4
    assert (model.n_merges, model.n_consolidations, model.n_members) == (4, 2, 2)
    model.learn(100, reset_num_timesteps=False)
    assert (model.n_merges, model.n_consolidations, model.n_members) == (5, 2, 3)
    for before, after, error in seen:
        relative = float((after - before).pow(2).mean() / before.pow(2).mean())
        assert relative < 0.05 and error < 0.05
    if cache_targets:
        model.refresh_target_cache()
        cache, buffer = model.target_cache, model.replay_buffer
        obs = th.as_tensor(buffer.stored_observations(True).reshape(-1, 4))
        with th.no_grad():
            next_values = model.q_net_target(obs)
            previous = model.q_net_target.previous_values(obs, next_values)
        size = buffer.size()
        np.testing.assert_allclose(cache.next_values[:size].reshape(-1, 2), next_values.numpy(), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(cache.previous_next_values[:size].reshape(-1, 2), previous.numpy(), rtol=1e-5, atol=1e-5)


def test_layer_norm_members(make_model, monkeypatch):
    model = make_model(consolidate_every=2, policy_kwargs=dict(net_arch=[16], layer_norm=True), consolidation_steps=500)
    seen = _spy_on_consolidations(model, monkeypatch)
    model.learn(450)
    assert (model.n_merges, model.n_consolidations, model.n_members) == (4, 2, 1)
    ensemble = model.q_net_target.ensemble
    obs = _stored_obs(model)
    with th.no_grad():
        # the distilled member is a LayerNorm MLP like the others, its copy exact
        th.testing.assert_close(ensemble.member(0)(obs), ensemble(obs))
        for before, after, error in seen:
            assert float((after - before).pow(2).mean() / before.pow(2).mean()) < 0.05 and error < 0.05
    model.refresh_target_cache()
    size = model.replay_buffer.size()
    np.testing.assert_allclose(model.target_cache.values[:size, 0], ensemble(obs).numpy(), rtol=1e-5, atol=1e-5)


def test_consolidation_refuses_the_window() -> None:
    with pytest.raises(ValueError, match=r"consolidate_every=10 cannot be combined with trainable_members=2"):
        BDQN("MlpPolicy", "CartPole-v1", consolidate_every=10, trainable_members=2)
