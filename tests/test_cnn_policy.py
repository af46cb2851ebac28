"""Image observations: CnnPolicy and MultiInputPolicy with image keys (a features extractor per member)."""

import copy
import functools
import importlib.util
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, NatureCNN
from stable_baselines3.common.vec_env import VecFrameStack, VecTransposeImage
from torch import nn

import sb3_bdqn.bdqn.target_cache as target_cache_module
import sb3_bdqn.bdqn.member_ensemble as member_ensemble_module
from sb3_bdqn import BDQN, MinAtarCNN
from sb3_bdqn.bdqn.member_ensemble import FusedMemberEnsemble
from sb3_bdqn.bdqn.networks import MemberBoostedQNetwork
from sb3_bdqn.bdqn.policies import CnnPolicy, MultiInputPolicy

IMAGE = spaces.Box(0, 255, (2, 36, 36), np.uint8)
DICT = spaces.Dict({"image": IMAGE, "vector": spaces.Box(-1, 1, (3,), np.float32)})
ACTIONS = spaces.Discrete(3)


class BrightnessEnv(gym.Env):
    """Random images; reward 1 for action 1 on a bright image and action 0 on a dark one (learnable, non-zero targets)."""

    def __init__(self, channels_last: bool = False, dict_obs: bool = False) -> None:
        shape = (36, 36, 2) if channels_last else (2, 36, 36)
        image = spaces.Box(0, 255, shape, np.uint8)
        self.dict_obs = dict_obs
        self.observation_space = spaces.Dict({"image": image, "vector": DICT["vector"]}) if dict_obs else image
        self.action_space = spaces.Discrete(2)
        self._steps = 0

    def _obs(self) -> Any:
        self._bright = bool(self.np_random.random() < 0.5)
        image = self.np_random.integers(128 if self._bright else 0, 256 if self._bright else 128, self._shape, np.uint8)
        if self.dict_obs:
            return {"image": image, "vector": self.np_random.uniform(-1, 1, 3).astype(np.float32)}
        return image

    @property
    def _shape(self) -> tuple[int, ...]:
        space = self.observation_space["image"] if self.dict_obs else self.observation_space
        return space.shape

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._steps = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict]:
        reward = float(int(action) == int(self._bright))
        self._steps += 1
        return self._obs(), reward, False, self._steps >= 20, {}


SMALL_CNN = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=16))


@pytest.fixture(scope="module")
def make_model(make_bdqn):
    """This file's models: CnnPolicy with ``SMALL_CNN``, learning from step 40 every 2 steps, a merge every 60 steps."""
    return functools.partial(
        make_bdqn,
        policy="CnnPolicy",
        policy_kwargs=SMALL_CNN,
        buffer_size=600,
        learning_starts=40,
        train_freq=2,
        target_update_interval=60,
    )


def _policy(policy_class: type = CnnPolicy, space: spaces.Space = IMAGE, **kwargs: Any) -> Any:
    return policy_class(space, ACTIONS, lambda _: 1e-3, **kwargs)


def _obs(space: spaces.Space, n: int = 7, seed: int = 0) -> Any:
    generator = th.Generator().manual_seed(seed)
    if isinstance(space, spaces.Dict):
        return {key: _obs(subspace, n, seed + i) for i, (key, subspace) in enumerate(space.spaces.items())}
    if space.dtype == np.uint8:
        return th.randint(0, 256, (n, *space.shape), generator=generator, dtype=th.uint8)
    return th.rand((n, *space.shape), generator=generator) * 2 - 1


@th.no_grad()
def _randomize(module: nn.Module, seed: int) -> None:
    """PyTorch's initialisation of every layer (the output layer too), from a seed."""
    th.manual_seed(seed)
    for submodule in module.modules():
        if submodule is not module and hasattr(submodule, "reset_parameters"):
            submodule.reset_parameters()
        if isinstance(submodule, nn.BatchNorm2d):  # distinct running statistics per member
            submodule.running_mean.uniform_(-1, 1)
            submodule.running_var.uniform_(0.5, 2)


@th.no_grad()
def _grow(policy: Any, n_members: int) -> list[nn.Module]:
    """Merge ``n_members`` random residuals; return independent copies of them (the per-member reference)."""
    members = []
    for seed in range(n_members):
        _randomize(policy.residual, seed)
        members.append(copy.deepcopy(policy.residual).eval())
        policy.merge()
    return members


class BatchNormExtractor(BaseFeaturesExtractor):
    """A custom extractor with buffers (batch norm statistics): members keep their own."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = 8) -> None:
        super().__init__(observation_space, features_dim)
        self.net = nn.Sequential(
            nn.Conv2d(observation_space.shape[0], 4, 5, stride=3), nn.BatchNorm2d(4), nn.ReLU(), nn.Flatten()
        )
        self.linear = nn.Linear(4 * 11 * 11, features_dim)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.linear(self.net(observations))


# --- The fused pass ---


@pytest.mark.parametrize(
    "policy_class, space, kwargs",
    [
        (CnnPolicy, IMAGE, SMALL_CNN),
        (CnnPolicy, IMAGE, dict(net_arch=[])),  # NatureCNN's defaults, linear head
        (CnnPolicy, IMAGE, dict(net_arch=[6, 5], features_extractor_class=BatchNormExtractor)),
        (MultiInputPolicy, DICT, dict(net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=16))),
    ],
    ids=["nature_cnn", "nature_cnn_linear_head", "custom_with_buffers", "dict_with_image"],
)
def test_fused_pass_equals_per_member_reference(policy_class, space, kwargs):
    policy = _policy(policy_class, space, **kwargs)
    assert isinstance(policy.q_net, MemberBoostedQNetwork)
    members = _grow(policy, 4)
    obs = _obs(space)
    features = policy.q_net.features(obs)
    with th.no_grad():
        reference = sum(member(features) for member in members)
        fused = policy.q_net_target(obs)
    assert fused.shape == (7, ACTIONS.n)
    th.testing.assert_close(fused, reference, rtol=1e-5, atol=1e-5)
    # member(i) gives each member back exactly
    for index, member in enumerate(members):
        th.testing.assert_close(policy.q_net_target.ensemble.member(index)(features), member(features), rtol=0, atol=0)


@pytest.mark.parametrize(
    "space, kwargs",
    [
        (IMAGE, SMALL_CNN),
        (spaces.Box(0, 255, (4, 10, 10), np.uint8), dict(net_arch=[], features_extractor_class=MinAtarCNN)),
        (IMAGE, dict(net_arch=[6], activation_fn=nn.Tanh, features_extractor_kwargs=dict(features_dim=5))),
    ],
    ids=["nature_cnn", "minatar_cnn", "tanh_head"],
)
def test_grouped_layer_plan_equals_vmap(space, kwargs):
    # NatureCNN-like chains take the grouped-convolution plan; any other architecture takes vmap: both are exact
    policy = _policy(CnnPolicy, space, **kwargs)
    _grow(policy, 5)
    ensemble = policy.q_net_target.ensemble
    assert ensemble._plan is not None
    features = policy.q_net.features(_obs(space))
    with th.no_grad():
        planned = ensemble(features)
        ensemble._plan = None
        th.testing.assert_close(planned, ensemble(features), rtol=1e-5, atol=1e-5)


def test_other_architectures_take_vmap():
    for policy in (
        _policy(CnnPolicy, IMAGE, net_arch=[6], features_extractor_class=BatchNormExtractor),
        _policy(MultiInputPolicy, DICT, net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=16)),
    ):
        assert policy.q_net_target.ensemble._plan is None


def test_members_are_independent_of_the_residual():
    policy = _policy(**SMALL_CNN)
    _grow(policy, 2)
    obs = _obs(IMAGE)
    with th.no_grad():
        before = policy.q_net_target(obs)
        _randomize(policy.residual, 99)
        assert th.equal(policy.q_net_target(obs), before)
    # the optimizer trains the residual's extractor and head, nothing of the ensemble
    optimized = {id(param) for group in policy.optimizer.param_groups for param in group["params"]}
    assert optimized == {id(param) for param in policy.residual.parameters()}
    assert all(not param.requires_grad for param in policy.q_net_target.parameters())


def test_chunked_pass_is_the_same(monkeypatch):
    policy = _policy(**SMALL_CNN)
    _grow(policy, 5)
    obs = _obs(IMAGE, n=13)
    with th.no_grad():
        whole = policy.q_net_target(obs)
        monkeypatch.setattr(member_ensemble_module, "MAX_MEMBER_ROWS", 10)  # 2 rows per chunk at 5 members
        th.testing.assert_close(policy.q_net_target(obs), whole, rtol=1e-6, atol=1e-6)


def test_memory_is_linear_in_members():
    policy = _policy(**SMALL_CNN)
    ensemble = policy.q_net_target.ensemble
    member_numel = sum(param.numel() for param in policy.residual.parameters())
    assert ensemble.member_numel == member_numel
    _grow(policy, 3)
    assert sum(param.numel() for param in ensemble.parameters()) == 3 * member_numel
    assert ensemble.nbytes == 3 * member_numel * 4


# --- Merge ---


@pytest.mark.parametrize("shrinkage", [1.0, 0.5])
def test_merge_exactness(shrinkage):
    policy = _policy(**SMALL_CNN, shrinkage=shrinkage)
    _grow(policy, 2)
    _randomize(policy.residual, 7)
    obs = _obs(IMAGE)
    with th.no_grad():
        target_before = policy.q_net_target(obs)
        residual = policy.q_net.residual_forward(obs)
        policy.merge()
        th.testing.assert_close(policy.q_net_target(obs), target_before + shrinkage * residual, rtol=1e-5, atol=1e-5)
        # zero_output: the new residual adds nothing, Q~ = Q^T
        assert th.equal(policy.q_net(obs), policy.q_net_target(obs))


@pytest.mark.parametrize("residual_init", ["default", "zero_output", "warm_start"])
def test_residual_init(residual_init):
    policy = _policy(**SMALL_CNN, residual_init=residual_init)
    _randomize(policy.residual, 3)
    merged = copy.deepcopy(policy.residual)
    policy.merge()
    last = policy.residual.head[-1]
    assert bool((last.weight == 0).all()) == (residual_init != "default")
    same_extractor = all(
        th.equal(a, b) for a, b in zip(policy.residual.extractor.parameters(), merged.extractor.parameters(), strict=True)
    )
    assert same_extractor == (residual_init == "warm_start")


def test_merge_refuses_another_architecture_or_non_finite():
    policy = _policy(**SMALL_CNN)
    other = _policy(net_arch=[5], features_extractor_kwargs=dict(features_dim=16))
    with pytest.raises(ValueError, match="Cannot merge a network with parameters"):
        policy.q_net_target.ensemble.append(other.residual)
    with th.no_grad():
        policy.residual.head[0].weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        policy.merge()
    assert policy.n_members == 0
    with pytest.raises(IndexError, match="out of range"):
        policy.q_net_target.ensemble.member(0)


# --- Save / load ---


def test_policy_state_dict_round_trip():
    policy = _policy(**SMALL_CNN)
    _grow(policy, 3)
    fresh = _policy(**SMALL_CNN)
    fresh.load_state_dict(policy.state_dict())
    obs = _obs(IMAGE)
    assert fresh.n_members == 3
    assert fresh.q_net_target.ensemble.fingerprint == policy.q_net_target.ensemble.fingerprint
    with th.no_grad():
        assert th.equal(fresh.q_net(obs), policy.q_net(obs))
    # only the members' values are saved, not the storages' spare capacity
    state = policy.q_net_target.ensemble.state_dict()
    assert all(value.untyped_storage().nbytes() == value.numel() * value.element_size() for value in state.values())


@pytest.fixture(scope="module")
def grown_model(make_model) -> BDQN:
    model = make_model(BrightnessEnv())
    model.learn(200)
    assert model.n_members == 3  # merges at 60, 120, 180
    return model


def test_target_cache_is_exact_with_images(grown_model, monkeypatch):
    # small chunks: the passes over stored observations are split
    monkeypatch.setattr(target_cache_module, "OBSERVATION_CHUNK_BYTES", 50 * 4 * 2 * 36 * 36)
    assert target_cache_module.observation_chunk_rows(grown_model.observation_space) == 50
    grown_model.refresh_target_cache()
    cache = grown_model.target_cache
    assert np.abs(cache.values).max() > 0  # the members learned something non-zero
    size = grown_model.replay_buffer.size()
    with th.no_grad():
        for cached, next_obs in ((cache.values, False), (cache.next_values, True)):
            stored = grown_model.replay_buffer.stored_observations(next_obs)[:, 0]
            expected = grown_model.q_net_target(th.as_tensor(stored)).numpy()
            np.testing.assert_allclose(cached[:size, 0], expected, rtol=1e-5, atol=1e-5)
    # a full recomputation in chunks gives the same values
    values = cache.values.copy()
    cache.version = None
    cache.sync()
    np.testing.assert_allclose(cache.values, values, rtol=1e-5, atol=1e-5)


# --- Runs on image environments ---


def test_smoke_channels_last_frame_stack(make_model):
    # SB3's image wrappers: frames stacked channels last, then transposed to channels first
    env = VecTransposeImage(VecFrameStack(make_vec_env(lambda: BrightnessEnv(channels_last=True), n_envs=2), n_stack=2))
    assert env.observation_space.shape == (4, 36, 36)
    model = make_model(env)
    model.learn(200)
    assert model.n_members == 3
    actions, _ = model.predict(env.reset(), deterministic=True)
    assert actions.shape == (2,)


def test_deterministic_with_seed_and_single_observation(make_model):
    models = [make_model(BrightnessEnv()).learn(130) for _ in range(2)]
    obs = _obs(IMAGE)
    with th.no_grad():
        assert th.equal(models[0].q_net(obs), models[1].q_net(obs))
    action, _ = models[0].predict(obs[0].numpy(), deterministic=True)
    assert action.shape == () and 0 <= int(action) < 2


def test_smoke_dict_with_image_and_cache_off(make_model):
    model = make_model(
        BrightnessEnv(dict_obs=True),
        policy="MultiInputPolicy",
        policy_kwargs=dict(net_arch=[8], features_extractor_kwargs=dict(cnn_output_dim=16)),
        cache_targets=False,
        double_q=True,
    )
    assert isinstance(model.policy.residual.extractor, CombinedExtractor)
    model.learn(130)
    assert model.n_members == 2


@pytest.mark.skipif(importlib.util.find_spec("minatar") is None, reason="needs minatar (tests extra)")
def test_smoke_minatar_zoo_block():
    from sb3_bdqn.zoo_config import load_hyperparams, model_kwargs

    kwargs = model_kwargs(load_hyperparams("bdqn", "sb3_bdqn/MinAtar-Breakout-v1"))
    assert kwargs["policy_kwargs"]["features_extractor_class"] is MinAtarCNN
    kwargs.update(buffer_size=1000, learning_starts=100, target_update_interval=200)
    model = BDQN(env="sb3_bdqn/MinAtar-Breakout-v1", seed=0, **kwargs)
    assert model.observation_space == spaces.Box(0, 255, (4, 10, 10), np.uint8)
    model.learn(400)
    assert model.n_members == 2


@pytest.mark.skipif(importlib.util.find_spec("minatar") is None, reason="needs minatar (tests extra)")
def test_minatar_zoo_command(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from sb3_bdqn.cli import main

    monkeypatch.chdir(tmp_path)
    env_id = "sb3_bdqn/MinAtar-Breakout-v1"
    argv = ["train", "--algo", "bdqn", "--env", env_id, "-n", "300", "-f", str(tmp_path / "logs"), "--seed", "0"]
    argv += ["--eval-freq", "-1", "-params", "learning_starts:100", "target_update_interval:100", "buffer_size:1000"]
    assert main(argv) == 0
    (run,) = (tmp_path / "logs" / "bdqn").glob("sb3_bdqn-MinAtar-Breakout-v1_*")
    model = BDQN.load(run / "sb3_bdqn-MinAtar-Breakout-v1.zip")
    assert model.n_members == 2 and isinstance(model.policy.residual.extractor, MinAtarCNN)


@pytest.mark.skipif(
    importlib.util.find_spec("ale_py") is None or importlib.util.find_spec("cv2") is None,
    reason="needs ale-py and opencv (the 'atari' extra)",
)
def test_smoke_atari_wrappers():
    import ale_py
    from stable_baselines3.common.env_util import make_atari_env

    gym.register_envs(ale_py)
    env = VecFrameStack(make_atari_env("PongNoFrameskip-v4", n_envs=1, seed=0), n_stack=4)
    model = BDQN("CnnPolicy", env, buffer_size=300, learning_starts=20, target_update_interval=50, train_freq=4, seed=0)
    assert model.observation_space.shape == (4, 84, 84)  # VecTransposeImage added by SB3
    model.learn(120)
    assert model.n_members == 2
    assert isinstance(model.policy.residual.extractor, NatureCNN)


# --- Bad input ---


def test_mlp_policy_refuses_images(make_bdqn):
    with pytest.raises(ValueError, match="CnnPolicy"):
        make_bdqn(BrightnessEnv())


def test_cnn_policy_refuses_vectors(make_bdqn):
    with pytest.raises(ValueError, match=r"CnnPolicy .* needs image observations"):
        make_bdqn(policy="CnnPolicy")


def test_minatar_cnn_refuses_vectors():
    with pytest.raises(ValueError, match="MinAtarCNN needs image observations"):
        MinAtarCNN(spaces.Box(-1, 1, (4,), np.float32))


@pytest.mark.skipif(importlib.util.find_spec("minatar") is None, reason="needs minatar (tests extra)")
def test_minatar_images():
    from minatar.gym import BaseEnv

    from sb3_bdqn.envs import make_minatar

    with pytest.raises(ValueError, match="game must be one of"):
        make_minatar("pong")
    env = gym.make("sb3_bdqn/MinAtar-Breakout-v1")
    raw = BaseEnv("breakout", use_minimal_action_set=True)
    obs, _ = env.reset(seed=3)
    raw_obs, _ = raw.reset(seed=3)
    assert env.observation_space == spaces.Box(0, 255, (4, 10, 10), np.uint8) and env.action_space.n == 3
    np.testing.assert_array_equal(obs, np.moveaxis(raw_obs, -1, 0).astype(np.uint8) * 255)


def test_fused_ensemble_type():
    assert isinstance(_policy(**SMALL_CNN).q_net_target.ensemble, FusedMemberEnsemble)


# --- Shared, frozen extractor ---

SHARED = dict(SMALL_CNN, share_features_extractor=True)


def test_shared_extractor_pass_equals_reference_and_merges_exactly():
    policy = _policy(**SHARED)
    obs = _obs(IMAGE)
    _randomize(policy.residual, 0)
    first = copy.deepcopy(policy.residual)
    with th.no_grad():
        expected = policy.q_net(obs)
        policy.merge()
        th.testing.assert_close(policy.q_net_target(obs), expected, rtol=1e-5, atol=1e-5)
    # the extractor is frozen and shared; later residuals are Q heads on its features
    ensemble = policy.q_net_target.ensemble
    assert policy.residual.extractor is ensemble.extractor
    assert all(not param.requires_grad for param in policy.residual.extractor.parameters())
    assert all(param.requires_grad for param in policy.residual.head.parameters())
    heads = [first.head]
    for seed in (1, 2):
        _randomize(policy.residual.head, seed)
        heads.append(copy.deepcopy(policy.residual.head))
        with th.no_grad():
            expected = policy.q_net(obs)
            policy.merge()
            th.testing.assert_close(policy.q_net_target(obs), expected, rtol=1e-5, atol=1e-5)
    with th.no_grad():
        features = first.extractor(policy.q_net.features(obs).view(-1, *IMAGE.shape))
        th.testing.assert_close(policy.q_net_target(obs), sum(head(features) for head in heads), rtol=1e-5, atol=1e-5)
    assert policy.n_members == 3 and ensemble.member_numel == sum(p.numel() for p in first.head.parameters())


def test_shared_extractor_training(make_model):
    # (its save/load round trip: tests/test_save_load.py)
    model = make_model(BrightnessEnv(), policy_kwargs=SHARED)
    model.learn(70)  # one merge at 60
    extractor = copy.deepcopy(model.policy.residual.extractor)
    model.learn(130, reset_num_timesteps=False)
    assert model.n_members == 3
    # trained residual heads, unchanged shared extractor
    for a, b in zip(extractor.parameters(), model.policy.residual.extractor.parameters(), strict=True):
        assert th.equal(a, b)
    model.refresh_target_cache()  # exact cached targets with the shared extractor too
    stored = th.as_tensor(model.replay_buffer.stored_observations(False)[:, 0])
    with th.no_grad():
        expected = model.q_net_target(stored).numpy()
    np.testing.assert_allclose(model.target_cache.values[: len(stored), 0], expected, rtol=1e-5, atol=1e-5)


def test_shared_extractor_optimizer_holds_the_trainable_parameters(make_model):
    # after the first merge the optimizer holds the trainable parameters (the residual's head), as a loaded model's
    # does, not the first residual's own extractor (out of the network)
    model = make_model(BrightnessEnv(), policy_kwargs=SHARED)
    model.learn(130)
    params = [param for group in model.policy.optimizer.param_groups for param in group["params"]]
    assert all(a is b for a, b in zip(params, model.policy.trainable_parameters(), strict=True))


def test_bad_share_features_extractor():
    with pytest.raises(ValueError, match="share_features_extractor must be a bool"):
        _policy(share_features_extractor="yes")
