"""
Save and load: one round trip with the model's setting (policy kind and options) as the parameter, and the ways of
saving that are not the model's zip (a file-like object, the policy alone, ``get_parameters``).

The round trip (:func:`test_model_save_load`) learns, saves the model and its replay buffer, loads both, and asserts
for every setting that

- the hyperparameters and options come back (every value saved in the zip, and the setting's own arguments);
- the networks come back bit for bit: the policy's state (the frozen members, the window of trainable members, the
  residual), ``q_net`` and ``q_net_target`` on stored observations, the greedy actions, the ensemble's fingerprint;
  the policy and ``q_net`` saved on their own load the same values;
- the optimizer comes back: its state, bit for bit, on the loaded policy's trainable parameters;
- the replay buffer (with its priorities and sum tree under prioritized replay), the cached targets and the boosting
  state (counters, the last fit, early stopping) come back;
- learning goes on exactly as the model that was not saved: both continue on a fresh environment from the same seed,
  merge on the setting's schedule and end with bit-identical parameters, optimizer state and replay buffer.

Checks that belong to one setting (a window's sizes, a counter's value) are its ``check`` and ``check_resumed``.
"""

import copy
import dataclasses
import io
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, TrainFreq, TrainFrequencyUnit

from sb3_bdqn import BDQN, PrioritizedReplayBuffer
from sb3_bdqn.bdqn.boosting import scheduled_arch
from sb3_bdqn.bdqn.ensemble import norm_layers
from test_cnn_policy import SMALL_CNN, BrightnessEnv  # the image policy's small members and learnable environment


def _cartpole() -> GymEnv:
    return gym.make("CartPole-v1")


@dataclasses.dataclass(frozen=True)
class Setting:
    """
    A model's setting for the round trip.

    :param kwargs: BDQN's arguments on top of the tests' small settings (``policy_kwargs`` included)
    :param steps: Steps learned before saving
    :param members: Members after ``steps``
    :param resume: Steps learned after loading (by the loaded model and by the model that was not saved)
    :param members_after: Members after ``steps + resume``: the merges go on on schedule
    :param policy: The policy
    :param env: A fresh environment of the setting (the model's, the loaded model's, and theirs for ``resume``)
    :param warns: A warning that learning ``steps`` gives (a regular expression), if any
    :param check: This setting's asserts on ``(model, loaded)``, right after loading
    :param check_resumed: This setting's asserts on ``(model, loaded)``, after both learned ``resume`` steps more
    """

    kwargs: dict[str, Any]
    steps: int
    members: int
    resume: int
    members_after: int
    policy: str = "MlpPolicy"
    env: Callable[[], GymEnv] = _cartpole
    warns: str | None = None
    check: Callable[[BDQN, BDQN], None] | None = None
    check_resumed: Callable[[BDQN, BDQN], None] | None = None


# ------------------------------------------------------------------ the settings' own checks


def _check_shared_extractor(model: BDQN, loaded: BDQN) -> None:
    assert loaded.policy.share_features_extractor
    assert loaded.policy.residual.extractor is loaded.q_net_target.ensemble.extractor
    # another shared extractor is another ensemble (cached targets are recomputed); set_parameters brings it back
    # on a copy: set_parameters takes the model's optimizer state tensors themselves (torch's load_state_dict keeps
    # tensors of the right dtype and device), and the loaded model must learn on apart from the model
    other = copy.deepcopy(loaded)
    with th.no_grad():
        next(other.q_net_target.ensemble.extractor.parameters()).add_(1.0)
    other.q_net_target.ensemble._recompute_extractor_digest()
    assert other.q_net_target.ensemble.fingerprint != model.q_net_target.ensemble.fingerprint
    other.set_parameters(model.get_parameters())
    assert other.q_net_target.ensemble.fingerprint == model.q_net_target.ensemble.fingerprint


def _frozen_and_window(model: BDQN) -> tuple[int, int]:
    return model.q_net_target.ensemble.n_members, len(model.policy.window)


def _check_window_of_three(model: BDQN, loaded: BDQN) -> None:
    # four merges: two frozen members, two in the window; the optimizer trains the residual's 4 tensors and theirs 8
    assert loaded.trainable_members == 3 and _frozen_and_window(loaded) == (2, 2)
    assert len(loaded.policy.optimizer.param_groups[0]["params"]) == 12


def _check_window_of_three_resumed(model: BDQN, loaded: BDQN) -> None:
    assert _frozen_and_window(loaded) == (3, 2)  # the merge at 250: the oldest member left the window


def _check_window_of_two(model: BDQN, loaded: BDQN) -> None:
    assert loaded.trainable_members == 2 and not loaded.policy.reset_optimizer and _frozen_and_window(loaded) == (1, 1)


def _check_window_with_layer_norm(model: BDQN, loaded: BDQN) -> None:
    assert any(isinstance(module, th.nn.LayerNorm) for module in loaded.policy.window[0])
    assert [type(module) for module in loaded.policy.window[0]] == [type(module) for module in model.policy.window[0]]


def _check_window_of_scheduled_sizes(model: BDQN, loaded: BDQN) -> None:
    assert [member[0].out_features for member in loaded.policy.window] == [16, 8]


def _check_layer_norm(model: BDQN, loaded: BDQN) -> None:
    assert loaded.policy.layer_norm and loaded.q_net_target.ensemble.layer_norm
    assert "q_net.target.ensemble.norm_weights.1" in loaded.policy.state_dict()


SCHEDULE = {"type": "geometric", "factor": 0.6, "min": 3}


def _check_schedule_with_layer_norm(model: BDQN, loaded: BDQN) -> None:
    # a saved residual of another width (LayerNorm weights are 1-D: not taken for Linear layers) rebuilds the residual
    assert loaded.q_net.residual_arch == scheduled_arch(SCHEDULE, [16, 8], 3) != [16, 8]
    assert [norm.normalized_shape for norm in norm_layers(loaded.policy.residual)] == [
        norm.normalized_shape for norm in norm_layers(model.policy.residual)
    ]


def _check_schedule_with_layer_norm_resumed(model: BDQN, loaded: BDQN) -> None:
    assert loaded.q_net.residual_arch == scheduled_arch(SCHEDULE, [16, 8], 4)


def _check_schedule_resumed(model: BDQN, loaded: BDQN) -> None:
    widths = loaded.q_net_target.ensemble.member_widths
    assert widths == [scheduled_arch(SCHEDULE, [32, 16], k) for k in range(loaded.n_members)]


def _check_shrinkage(model: BDQN, loaded: BDQN) -> None:
    assert loaded.policy.shrinkage == loaded.q_net.shrinkage == 0.3


def _check_numpy_update(model: BDQN, loaded: BDQN) -> None:
    assert model._numpy_step() is not None and loaded._numpy_step() is not None
    # 140 NumPy steps into the second residual: Adam's state matters
    steps = [float(loaded.policy.optimizer.state[param]["step"]) for param in loaded.policy.residual.parameters()]
    assert steps == [float(model.policy.optimizer.state[param]["step"]) for param in model.policy.residual.parameters()]
    assert steps[0] > 50
    # the saved optimizer state holds no view of the live buffers
    buffer = io.BytesIO()
    th.save(loaded.policy.optimizer.state_dict(), buffer)
    buffer.seek(0)
    assert th.load(buffer)["state"][0]["exp_avg"].shape == loaded.policy.residual[0].weight.shape


def _check_fit_trigger(model: BDQN, loaded: BDQN) -> None:
    # two intervals since the merge at 400 that did not merge; the previous member's targets are cached
    assert loaded._boosting.periods == 2 and loaded.last_fit is not None and loaded._boosting.fit_step is not None
    assert loaded.target_cache.previous_next_values is not None


def _check_fit_trigger_resumed(model: BDQN, loaded: BDQN) -> None:
    # the counter goes on: the fourth interval since the merge at 400 merged at 800 (not at 1000), one interval since
    assert loaded._boosting.periods == 1


def _check_consolidation(model: BDQN, loaded: BDQN) -> None:
    assert (loaded.n_merges, loaded.n_consolidations, loaded.n_members) == (3, 1, 2)


def _check_consolidation_resumed(model: BDQN, loaded: BDQN) -> None:
    assert (loaded.n_merges, loaded.n_consolidations, loaded.n_members) == (6, 3, 1)  # merges 4 and 6 consolidated


def _check_prioritized_replay(model: BDQN, loaded: BDQN) -> None:
    assert isinstance(loaded.replay_buffer, PrioritizedReplayBuffer)


def _check_prioritized_replay_settings(model: BDQN, loaded: BDQN) -> None:
    buffer = loaded.replay_buffer
    assert isinstance(buffer, PrioritizedReplayBuffer) and (buffer.alpha, buffer.initial_beta, buffer.n_steps) == (0.7, 0.5, 3)


def _check_boosting_stop(model: BDQN, loaded: BDQN) -> None:
    # merges at steps 40 (the first: no criterion yet) and 80 (fails, stops)
    assert loaded.boosting_stopped_at == 80 and loaded._boosting.stopper.stopped


# ------------------------------------------------------------------ the settings

#: The image policy's settings: learning from step 40 every 2 steps, a merge every 60 steps
CNN = dict(buffer_size=600, learning_starts=40, train_freq=2, target_update_interval=60)
#: The corrective window's settings: learning from step 32 on batches of 32, a merge every 50 steps
WINDOW = dict(learning_starts=32, batch_size=32, target_update_interval=50)
#: LayerNorm's settings: hidden layers of 16 and 8 with LayerNorm, learning from step 40, a merge every 60 steps
LAYER_NORM = dict(learning_starts=40, target_update_interval=60, learning_rate=3e-3, seed=1)
#: The boosting options' settings: learning from step 32 on batches of 32, a merge every 40 steps
BOOSTING = dict(learning_starts=32, batch_size=32, target_update_interval=40)
#: Fit-triggered merges that never fit: a merge every fourth interval of 100 steps
FIT_TRIGGER = dict(
    residual_target="target_difference", merge_trigger="fit", merge_fit_threshold=0.0, merge_max_periods=4, double_q=True
)

SETTINGS = {
    "mlp": Setting(dict(policy_kwargs=dict(net_arch=[8])), 350, 3, 200, 5),
    "mlp_two_hidden": Setting(dict(policy_kwargs=dict(net_arch=[8, 6])), 350, 3, 200, 5),
    "cnn": Setting(dict(CNN, policy_kwargs=SMALL_CNN), 200, 3, 60, 4, policy="CnnPolicy", env=BrightnessEnv),
    "cnn_shared_extractor": Setting(
        dict(CNN, policy_kwargs=dict(SMALL_CNN, share_features_extractor=True)),
        200,
        3,
        60,
        4,
        policy="CnnPolicy",
        env=BrightnessEnv,
        check=_check_shared_extractor,
    ),
    "trainable_members_3": Setting(
        dict(WINDOW, trainable_members=3, policy_kwargs=dict(net_arch=[16])),
        230,
        4,
        50,
        5,
        check=_check_window_of_three,
        check_resumed=_check_window_of_three_resumed,
    ),
    "trainable_members_2_keep_optimizer": Setting(
        dict(WINDOW, trainable_members=2, policy_kwargs=dict(net_arch=[16], reset_optimizer=False)),
        130,
        2,
        100,
        4,
        check=_check_window_of_two,
    ),
    "trainable_members_layer_norm": Setting(
        dict(WINDOW, trainable_members=3, policy_kwargs=dict(net_arch=[16, 8], layer_norm=True)),
        230,
        4,
        50,
        5,
        check=_check_window_with_layer_norm,
    ),
    "trainable_members_schedule": Setting(
        dict(
            WINDOW,
            trainable_members=3,
            residual_schedule={"type": "geometric", "factor": 0.5, "min": 2},
            policy_kwargs=dict(net_arch=[16]),
        ),
        130,
        2,
        50,
        3,
        check=_check_window_of_scheduled_sizes,
    ),
    "layer_norm": Setting(
        dict(LAYER_NORM, policy_kwargs=dict(net_arch=[16, 8], layer_norm=True)), 200, 3, 150, 5, check=_check_layer_norm
    ),
    "residual_schedule_layer_norm": Setting(
        dict(LAYER_NORM, residual_schedule=SCHEDULE, policy_kwargs=dict(net_arch=[16, 8], layer_norm=True)),
        200,
        3,
        60,
        4,
        check=_check_schedule_with_layer_norm,
        check_resumed=_check_schedule_with_layer_norm_resumed,
    ),
    "residual_schedule": Setting(
        dict(BOOSTING, residual_schedule=SCHEDULE, policy_kwargs=dict(net_arch=[32, 16])),
        200,
        5,
        120,
        8,
        check_resumed=_check_schedule_resumed,
    ),
    "shrinkage": Setting(
        dict(BOOSTING, policy_kwargs=dict(net_arch=[16], shrinkage=0.3)), 120, 3, 40, 4, check=_check_shrinkage
    ),
    "numpy_update": Setting(
        dict(learning_starts=60, buffer_size=1000, target_update_interval=120, learning_rate=3e-3, seed=3),
        200,
        1,
        100,
        2,
        check=_check_numpy_update,
    ),
    "autograd_update": Setting(dict(numpy_update=False, policy_kwargs=dict(net_arch=[16])), 350, 3, 200, 5),
    "merge_trigger_fit": Setting(
        dict(FIT_TRIGGER, policy_kwargs=dict(net_arch=[16])),
        650,
        1,
        250,
        2,
        check=_check_fit_trigger,
        check_resumed=_check_fit_trigger_resumed,
    ),
    "merge_trigger_fit_two_envs": Setting(
        dict(FIT_TRIGGER, policy_kwargs=dict(net_arch=[16])),
        650,
        1,
        250,
        2,
        env=lambda: make_vec_env("CartPole-v1", n_envs=2, seed=0),
        check=_check_fit_trigger,
        check_resumed=_check_fit_trigger_resumed,
    ),
    "residual_target_difference": Setting(
        dict(residual_target="target_difference", policy_kwargs=dict(net_arch=[16])), 350, 3, 200, 5
    ),
    "consolidate_every": Setting(
        dict(consolidate_every=2, consolidation_steps=200, policy_kwargs=dict(net_arch=[16])),
        350,
        2,
        300,
        1,
        env=lambda: make_vec_env("CartPole-v1", seed=3),
        check=_check_consolidation,
        check_resumed=_check_consolidation_resumed,
    ),
    "boosting_stop": Setting(
        dict(
            BOOSTING,
            boosting_stop={"criterion": "bellman", "patience": 1, "tol": 0.99, "min_members": 1},
            policy_kwargs=dict(net_arch=[32, 16]),
        ),
        300,
        1,
        100,
        1,
        warns="boosting stopped",
        check=_check_boosting_stop,
    ),
    "per": Setting(
        dict(buffer_size=1000, replay_buffer_class=PrioritizedReplayBuffer, policy_kwargs=dict(net_arch=[16])),
        300,
        3,
        200,
        5,
        check=_check_prioritized_replay,
    ),
    "per_n_steps_two_envs": Setting(
        dict(
            buffer_size=1000,
            replay_buffer_class=PrioritizedReplayBuffer,
            replay_buffer_kwargs=dict(alpha=0.7, beta=0.5),
            n_steps=3,
            policy_kwargs=dict(net_arch=[16]),
        ),
        300,
        3,
        200,
        5,
        env=lambda: make_vec_env("CartPole-v1", n_envs=2, seed=0),
        check=_check_prioritized_replay_settings,
    ),
    "double_q": Setting(
        dict(
            double_q=True,
            exploration_schedule_type="exponential",
            exploration_decay=0.001,
            max_grad_norm=None,
            policy_kwargs=dict(net_arch=[4], residual_init="zero_output", reset_optimizer=False),
        ),
        350,
        3,
        200,
        5,
    ),
    "n_steps": Setting(dict(n_steps=3, max_grad_norm=10.0, policy_kwargs=dict(net_arch=[16])), 350, 3, 200, 5),
    "no_target_cache": Setting(dict(cache_targets=False, loss="mse", policy_kwargs=dict(net_arch=[16])), 350, 3, 200, 5),
}


# ------------------------------------------------------------------ comparisons


def _assert_same(a: Any, b: Any, where: str) -> None:
    """``a`` and ``b`` hold the same values: arrays and tensors bit for bit, objects attribute by attribute."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b), where
    elif isinstance(a, th.Tensor):
        assert isinstance(b, th.Tensor) and a.dtype == b.dtype and th.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)) and not hasattr(a, "_fields"):
        assert type(a) is type(b) and len(a) == len(b), where
        for index, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{where}[{index}]")
    elif hasattr(a, "__dict__") and type(a).__eq__ is object.__eq__ and not isinstance(a, type):
        assert type(a) is type(b), where
        _assert_same(vars(a), vars(b), where)
    else:
        assert a == b, where


def _assert_same_buffer(model: BDQN, loaded: BDQN) -> None:
    """The replay buffers hold the same transitions, positions and settings, and the same cached targets and priorities."""
    buffer, other = model.replay_buffer, loaded.replay_buffer
    assert type(other) is type(buffer)
    for name, value in vars(buffer).items():
        if value is None or isinstance(value, (np.ndarray, int, float, str, tuple)):
            _assert_same(value, vars(other)[name], f"replay_buffer.{name}")
    if isinstance(buffer, PrioritizedReplayBuffer):
        assert np.array_equal(other.priorities, buffer.priorities) and other.max_priority == buffer.max_priority
        _assert_same(buffer.sum_tree.state_dict(), other.sum_tree.state_dict(), "sum_tree")
        assert other.sum_tree.min() == buffer.sum_tree.min() and other.sum_tree.total() == buffer.sum_tree.total()
    if model.target_cache is None:
        assert loaded.target_cache is None
    else:
        for name in ("values", "next_values", "previous_next_values", "version"):
            _assert_same(getattr(model.target_cache, name), getattr(loaded.target_cache, name), f"target_cache.{name}")
        assert loaded.target_cache.version == loaded.q_net_target.ensemble.fingerprint


def _assert_same_optimizer(model: BDQN, loaded: BDQN) -> None:
    """
    The optimizers have the same settings and the same state for every trainable parameter, and the loaded one trains
    the loaded policy's trainable parameters; their whole state dicts are the same too.
    """
    optimizer, other = model.policy.optimizer, loaded.policy.optimizer
    _assert_same(optimizer.state_dict(), other.state_dict(), "optimizer")
    settings = [{key: value for key, value in group.items() if key != "params"} for group in optimizer.param_groups]
    assert settings == [{key: value for key, value in group.items() if key != "params"} for group in other.param_groups]
    trained, loaded_trained = (
        [param for param in policy.trainable_parameters() if param.requires_grad] for policy in (model.policy, loaded.policy)
    )
    for a, b in zip(trained, loaded_trained, strict=True):
        _assert_same(optimizer.state.get(a, {}), other.state.get(b, {}), "optimizer.state")
    params = [param for group in other.param_groups for param in group["params"]]
    assert len(params) == len(loaded.policy.trainable_parameters())
    assert all(a is b for a, b in zip(params, loaded.policy.trainable_parameters(), strict=True))


def _observations(model: BDQN) -> th.Tensor:
    """Up to 256 stored observations."""
    stored = model.replay_buffer.observations[: model.replay_buffer.size()]
    return th.as_tensor(stored.reshape(-1, *model.observation_space.shape)[:256])


def _assert_same_values(expected: Any, got: Any, obs: th.Tensor) -> None:
    """``q_net`` and ``q_net_target`` (of a model or policy) give the same values and greedy actions on ``obs``."""
    with th.no_grad():
        assert th.equal(got.q_net(obs), expected.q_net(obs))
        assert th.equal(got.q_net_target(obs), expected.q_net_target(obs))
    actions, _ = got.predict(obs.numpy(), deterministic=True)
    assert np.array_equal(actions, expected.predict(obs.numpy(), deterministic=True)[0])


def _assert_same_networks(model: BDQN, loaded: BDQN, obs: th.Tensor) -> None:
    assert type(loaded.policy) is type(model.policy)
    _assert_same(model.policy.state_dict(), loaded.policy.state_dict(), "policy")
    assert loaded.n_members == model.n_members and len(loaded.policy.window) == len(model.policy.window)
    assert loaded.q_net_target.ensemble.fingerprint == model.q_net_target.ensemble.fingerprint
    if hasattr(model.q_net_target.ensemble, "member_widths"):  # MLP members
        assert loaded.q_net_target.ensemble.member_widths == model.q_net_target.ensemble.member_widths
    if hasattr(model.q_net, "residual_arch"):
        assert loaded.q_net.residual_arch == model.q_net.residual_arch
    _assert_same_values(model, loaded, obs)


#: What ``load`` does not restore on purpose: the last observations (loading with an environment resets it)
NOT_RESTORED = ("_last_obs", "_last_original_obs", "_last_episode_starts")


@pytest.mark.parametrize("name", list(SETTINGS))
def test_model_save_load(make_bdqn, tmp_path: Path, name: str) -> None:
    """One save/load test for every setting: the options, the networks, the optimizer, the buffer, and learning on."""
    setting = SETTINGS[name]
    model = make_bdqn(setting.env(), policy=setting.policy, **setting.kwargs)
    if setting.warns is None:
        model.learn(setting.steps)
    else:
        with pytest.warns(UserWarning, match=setting.warns):
            model.learn(setting.steps)
    assert model.n_members == setting.members
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = BDQN.load(tmp_path / "model.zip", env=setting.env())
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    obs = _observations(model)

    # (a) the hyperparameters and options: every value saved, and the setting's own arguments
    data, _, _ = load_from_zip_file(tmp_path / "model.zip")
    for key in data.keys() - NOT_RESTORED:
        _assert_same(getattr(model, key), getattr(loaded, key), key)
        if not hasattr(data[key], "__dict__") or isinstance(data[key], type):
            _assert_same(data[key], getattr(loaded, key), key)
    for key, value in setting.kwargs.items():
        if key == "replay_buffer_kwargs":  # with the model's n_steps and gamma
            assert value.items() <= loaded.replay_buffer_kwargs.items()
        else:
            assert getattr(loaded, key) == (TrainFreq(value, TrainFrequencyUnit.STEP) if key == "train_freq" else value), key
    # (b) the networks, bit for bit; the policy and q_net saved on their own too
    _assert_same_networks(model, loaded, obs)
    model.policy.save(tmp_path / "policy.pt")
    policy = type(model.policy).load(tmp_path / "policy.pt")
    for key, value in setting.kwargs.get("policy_kwargs", {}).items():
        assert getattr(loaded.policy, key) == getattr(policy, key) == value, key
    _assert_same(model.policy.state_dict(), policy.state_dict(), "policy")
    assert policy.n_members == model.n_members and len(policy.window) == len(model.policy.window)
    assert all(a is b for a, b in zip(policy.optimizer.param_groups[0]["params"], policy.trainable_parameters(), strict=True))
    _assert_same_values(model, policy, obs)
    model.q_net.save(tmp_path / "q_net.pt")
    q_net = type(model.q_net).load(tmp_path / "q_net.pt")
    assert q_net.n_members == model.n_members and len(q_net.target.window) == len(model.policy.window)
    with th.no_grad():
        assert th.equal(q_net(obs), model.q_net(obs))
    # (c) the optimizer, the replay buffer, the cached targets and the boosting state
    _assert_same_optimizer(model, loaded)
    _assert_same_buffer(model, loaded)
    _assert_same(model._boosting, loaded._boosting, "_boosting")
    assert loaded.num_timesteps == model.num_timesteps == setting.steps
    if setting.check is not None:
        setting.check(model, loaded)

    # (d) learning goes on as without the save: the same environment and seed, the same merges, the same values
    trained = [param.detach().clone() for param in loaded.policy.trainable_parameters()]
    updates = loaded._n_updates
    for current in (model, loaded):
        current.set_env(setting.env())
        current.set_random_seed(5)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no warning (early stopping's is not given again)
            current.learn(setting.resume, reset_num_timesteps=False)
    assert loaded.num_timesteps == model.num_timesteps == setting.steps + setting.resume
    assert loaded.n_members == model.n_members == setting.members_after
    assert loaded._n_updates > updates
    changed = [not th.equal(a, b) for a, b in zip(trained, loaded.policy.trainable_parameters(), strict=False)]
    assert any(changed), "the residual trains on"
    _assert_same(model.policy.state_dict(), loaded.policy.state_dict(), "policy")
    _assert_same_optimizer(model, loaded)
    _assert_same_buffer(model, loaded)
    _assert_same(model._boosting, loaded._boosting, "_boosting")
    if setting.check_resumed is not None:
        setting.check_resumed(model, loaded)


def test_q_net_save_load_with_a_scheduled_residual(make_bdqn, tmp_path: Path) -> None:
    # q_net's own load rebuilds a residual of the saved sizes, as the policy's does (test_model_save_load)
    model = make_bdqn(residual_schedule=SCHEDULE, policy_kwargs=dict(net_arch=[16]))
    model.learn(150)
    assert model.q_net.residual_arch == scheduled_arch(SCHEDULE, [16], 1) != [16]
    model.q_net.save(tmp_path / "q_net.pt")
    q_net = type(model.q_net).load(tmp_path / "q_net.pt")
    obs = _observations(model)
    with th.no_grad():
        assert th.equal(q_net(obs), model.q_net(obs))


# ------------------------------------------------------------------ the other ways of saving


@pytest.fixture(scope="module", params=[[8], [8, 6]], ids=["one_hidden", "two_hidden"])
def grown_model(make_bdqn, request) -> BDQN:
    model = make_bdqn(policy_kwargs=dict(net_arch=request.param))
    model.learn(350)
    assert model.n_members == 3
    return model


OBS = th.randn(32, 4, generator=th.Generator().manual_seed(0))


def _q_values(model_or_policy: Any, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    with th.no_grad():
        return model_or_policy.q_net(obs), model_or_policy.q_net_target(obs)


def test_save_to_file_like(grown_model):
    buffer = io.BytesIO()
    grown_model.save(buffer)
    buffer.seek(0)
    loaded = BDQN.load(buffer)
    assert loaded.n_members == grown_model.n_members
    for a, b in zip(_q_values(loaded, OBS), _q_values(grown_model, OBS), strict=True):
        assert th.equal(a, b)


def test_get_set_parameters_resize(make_bdqn, grown_model):
    fresh = make_bdqn(policy_kwargs=grown_model.policy_kwargs)
    assert fresh.n_members == 0
    fresh.set_parameters(grown_model.get_parameters(), exact_match=True)
    assert fresh.n_members == grown_model.n_members
    for a, b in zip(_q_values(fresh, OBS), _q_values(grown_model, OBS), strict=True):
        assert th.equal(a, b)


def test_other_architecture_does_not_load_silently(make_bdqn, grown_model):
    other = make_bdqn(policy_kwargs=dict(net_arch=[5]))
    with pytest.raises(RuntimeError, match="size mismatch"):
        other.set_parameters(grown_model.get_parameters())
