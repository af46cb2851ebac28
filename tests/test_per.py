import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.envs import IdentityEnv
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_bdqn.common.buffers import PrioritizedReplayBuffer, PrioritizedReplayBufferSamples
from sb3_bdqn.dqn import BaselineDQN

try:
    from scipy.stats import chi2 as scipy_chi2
except ImportError:  # pragma: no cover - scipy is optional
    scipy_chi2 = None

OBS_SPACE = spaces.Box(-10.0, 10.0, (3,), np.float32)
ACTION_SPACE = spaces.Discrete(4)


def chi2_critical(dof: int) -> float:
    """99.9% quantile of the chi-square distribution (Wilson-Hilferty approximation without scipy)."""
    if scipy_chi2 is not None:
        return float(scipy_chi2.ppf(0.999, dof))
    z = 3.090232  # standard normal 99.9% quantile
    return dof * (1 - 2 / (9 * dof) + z * math.sqrt(2 / (9 * dof))) ** 3


def make_buffer(size: int = 64, n_envs: int = 1, **kwargs) -> PrioritizedReplayBuffer:
    return PrioritizedReplayBuffer(size, OBS_SPACE, ACTION_SPACE, device="cpu", n_envs=n_envs, **kwargs)


def fill(buffer: PrioritizedReplayBuffer, n: int, rng: np.random.Generator, dones=None, truncations=None) -> None:
    """``n`` steps of ``n_envs`` transitions; observation [0] is the step, [1] the env, so samples can be traced."""
    for step in range(n):
        obs = np.stack([[step, env, 0.0] for env in range(buffer.n_envs)]).astype(np.float32)
        done = np.zeros(buffer.n_envs) if dones is None else np.full(buffer.n_envs, dones[step])
        truncated = False if truncations is None else bool(truncations[step])
        buffer.add(
            obs,
            obs + np.float32(1.0),
            rng.integers(0, 4, buffer.n_envs),
            rng.standard_normal(buffer.n_envs).astype(np.float32),
            done,
            [{"TimeLimit.truncated": truncated} for _ in range(buffer.n_envs)],
        )


def test_sample_fields_and_new_transitions_at_max_priority() -> None:
    rng = np.random.default_rng(0)
    buffer = make_buffer(32)
    fill(buffer, 10, rng)
    assert np.all(buffer.priorities[:10] == 1.0) and np.all(buffer.priorities[10:] == 0.0)
    samples = buffer.sample(8)
    assert isinstance(samples, PrioritizedReplayBufferSamples)
    assert samples._fields[:6] == ("observations", "actions", "next_observations", "dones", "rewards", "discounts")
    assert samples.observations.shape == (8, 3) and samples.actions.shape == (8, 1)
    assert samples.rewards.shape == samples.dones.shape == samples.weights.shape == (8, 1)
    assert samples.discounts is None and samples.weights.dtype == th.float32
    assert samples.indices.dtype == np.int64 and np.all(samples.indices < 10)
    # Samples are the stored transitions at their indices
    assert np.array_equal(samples.observations[:, 0].numpy(), samples.indices.astype(np.float32))
    buffer.update_priorities([0, 1], [3.0, 0.0])
    expected_max = (3.0 + buffer.eps) ** buffer.alpha
    assert buffer.max_priority == pytest.approx(expected_max)
    fill(buffer, 1, rng)  # the new transition gets the maximum priority seen
    assert buffer.priorities[10, 0] == pytest.approx(expected_max)


def test_sampling_frequencies_chi_square() -> None:
    rng = np.random.default_rng(1)
    np.random.seed(1)
    buffer = make_buffer(20, alpha=0.6)
    fill(buffer, 20, rng)
    td_errors = rng.exponential(1.0, 20)
    buffer.update_priorities(np.arange(20), td_errors)
    probabilities = (np.abs(td_errors) + buffer.eps) ** 0.6
    probabilities /= probabilities.sum()
    counts = np.zeros(20)
    for _ in range(400):
        np.add.at(counts, buffer.sample(50).indices, 1)
    expected = probabilities * counts.sum()
    statistic = ((counts - expected) ** 2 / expected).sum()
    assert statistic < chi2_critical(19)


def test_weights_formula() -> None:
    rng = np.random.default_rng(2)
    buffer = make_buffer(40, n_envs=2, alpha=0.7, beta=0.5)
    fill(buffer, 15, rng)  # 30 stored transitions out of 40 slots
    buffer.update_priorities(np.arange(30), rng.random(30) * 5)
    stored = buffer.priorities.reshape(-1)[:30]
    assert np.allclose(stored, (np.abs(buffer.priorities.reshape(-1)[:30]) ** (1 / 0.7)) ** 0.7)
    probabilities = stored / stored.sum()
    all_weights = (30 * probabilities) ** -0.5
    samples = buffer.sample(64)
    expected = all_weights[samples.indices] / all_weights.max()
    np.testing.assert_allclose(samples.weights.numpy().reshape(-1), expected, rtol=1e-6)
    assert samples.weights.max().item() <= 1.0


def test_alpha_zero_is_uniform() -> None:
    rng = np.random.default_rng(3)
    np.random.seed(3)
    buffer = make_buffer(16, alpha=0.0)
    fill(buffer, 16, rng)
    buffer.update_priorities(np.arange(16), rng.random(16) * 100)
    assert np.all(buffer.priorities == 1.0)
    counts = np.zeros(16)
    for _ in range(200):
        samples = buffer.sample(40)
        assert np.all(samples.weights.numpy() == 1.0)
        np.add.at(counts, samples.indices, 1)
    expected = counts.sum() / 16
    assert ((counts - expected) ** 2 / expected).sum() < chi2_critical(15)


def test_beta_annealing() -> None:
    buffer = make_buffer(8, beta=0.4, final_beta=1.0)
    assert buffer.beta == 0.4
    buffer.update_beta(0.5)
    assert buffer.beta == pytest.approx(0.7)
    buffer.update_beta(0.0)
    assert buffer.beta == pytest.approx(1.0)
    buffer.update_beta(-0.2)  # SB3's progress can overshoot: clipped
    assert buffer.beta == pytest.approx(1.0)
    buffer.update_beta(1.0)
    assert buffer.beta == pytest.approx(0.4)


def test_n_envs_priorities_per_position_and_env() -> None:
    rng = np.random.default_rng(4)
    buffer = make_buffer(20, n_envs=2)
    fill(buffer, 6, rng)
    position, env = 3, 1
    buffer.update_priorities([position * 2 + env], [100.0])
    assert buffer.priorities[position, env] == pytest.approx((100.0 + buffer.eps) ** 0.6)
    assert buffer.priorities[position, 0] == 1.0
    samples = buffer.sample(32)
    observations = samples.observations.numpy()
    # observation = [position, env, 0]: every sample is the transition of its (position, env) index
    assert np.array_equal(observations[:, 0], samples.indices // 2) and np.array_equal(observations[:, 1], samples.indices % 2)
    assert np.mean(samples.indices == position * 2 + env) > 0.3  # the high-priority pair dominates
    with pytest.raises(ValueError, match="not a stored transition"):
        buffer.update_priorities([12], [1.0])  # position 6 is not written yet


@pytest.mark.parametrize("handle_timeout_termination", [True, False])
def test_timeout_handling(handle_timeout_termination: bool) -> None:
    rng = np.random.default_rng(5)
    buffer = make_buffer(10, handle_timeout_termination=handle_timeout_termination)
    fill(buffer, 10, rng, dones=np.ones(10), truncations=[True] * 5 + [False] * 5)
    samples = buffer.sample(64)
    truncated = samples.indices < 5
    dones = samples.dones.numpy().reshape(-1)
    assert np.all(dones[~truncated] == 1.0)
    assert np.all(dones[truncated] == (0.0 if handle_timeout_termination else 1.0))


@pytest.mark.parametrize("full", [False, True])
def test_n_step_matches_sb3(full: bool) -> None:
    rng = np.random.default_rng(6)
    n_transitions = 45 if full else 25
    kwargs = dict(n_steps=3, gamma=0.9)
    ours = make_buffer(30, **kwargs)
    reference = NStepReplayBuffer(30, OBS_SPACE, ACTION_SPACE, device="cpu", **kwargs)
    dones = rng.random(n_transitions) < 0.15
    truncations = (rng.random(n_transitions) < 0.15) & ~dones
    rng_ours, rng_ref = np.random.default_rng(7), np.random.default_rng(7)
    fill(ours, n_transitions, rng_ours, dones=dones, truncations=truncations)
    fill(reference, n_transitions, rng_ref, dones=dones, truncations=truncations)  # type: ignore[arg-type]
    ours.update_priorities(np.arange(ours.size()), rng.random(ours.size()))
    samples = ours.sample(256)
    expected = reference._get_samples(samples.indices)  # n_envs = 1: flat index = position
    assert samples.discounts is not None and expected.discounts is not None
    assert th.equal(samples.discounts, expected.discounts)
    assert th.equal(samples.rewards, expected.rewards)
    assert th.equal(samples.dones, expected.dones)
    assert th.equal(samples.next_observations, expected.next_observations)
    assert th.equal(samples.observations, expected.observations)
    discounts = np.unique(samples.discounts.numpy())
    assert np.allclose(discounts, [0.729, 0.81, 0.9])  # episodes cut after 1, 2 and 3 steps all occur


def test_optimize_memory_usage_refused() -> None:
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        make_buffer(10, optimize_memory_usage=True, handle_timeout_termination=False)
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        DQN(
            "MlpPolicy",
            IdentityEnv(4),
            buffer_size=100,
            optimize_memory_usage=True,
            replay_buffer_class=PrioritizedReplayBuffer,
            replay_buffer_kwargs=dict(handle_timeout_termination=False),
        )


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(alpha=1.5), "alpha"),
        (dict(alpha=-0.1), "alpha"),
        (dict(beta=2.0), "beta"),
        (dict(final_beta=-1.0), "final_beta"),
        (dict(eps=0.0), "eps"),
        (dict(eps=float("inf")), "eps"),
        (dict(n_steps=0), "n_steps"),
        (dict(gamma=1.5), "gamma"),
    ],
)
def test_bad_buffer_kwargs(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        make_buffer(10, **kwargs)


def test_dict_observations_refused() -> None:
    with pytest.raises(ValueError, match="Dict"):
        PrioritizedReplayBuffer(10, spaces.Dict({"a": OBS_SPACE}), ACTION_SPACE)


def test_replay_buffer_parameters_in_sb3s_order() -> None:
    # SB3's ReplayBuffer order after action_space: device, n_envs; the n-step ones by keyword
    buffer = PrioritizedReplayBuffer(10, OBS_SPACE, ACTION_SPACE, "cpu", 2, alpha=0.5, n_steps=3, gamma=0.9)
    assert (buffer.device.type, buffer.n_envs, buffer.alpha, buffer.n_steps, buffer.gamma) == ("cpu", 2, 0.5, 3, 0.9)
    assert not buffer.optimize_memory_usage
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        PrioritizedReplayBuffer(10, OBS_SPACE, ACTION_SPACE, optimize_memory_usage=True)


def test_update_priorities_inputs() -> None:
    rng = np.random.default_rng(8)
    buffer = make_buffer(16)
    fill(buffer, 8, rng)
    expected = (np.array([0.5, 2.0]) + buffer.eps) ** 0.6
    q_values = th.tensor([[1.0], [3.0]], requires_grad=True)
    for td_errors in ([0.5, -2.0], np.array([[0.5], [-2.0]]), q_values - th.tensor([[0.5], [1.0]])):
        buffer.update_priorities(np.array([2, 5]), td_errors)
        np.testing.assert_allclose(buffer.priorities[[2, 5], 0], expected, rtol=1e-6)
    if th.cuda.is_available():  # pragma: no cover - no GPU in CI
        buffer.update_priorities([2, 5], th.tensor([0.5, 2.0], device="cuda"))
    with pytest.raises(ValueError, match="finite"):
        buffer.update_priorities([1], [float("nan")])
    with pytest.raises(ValueError, match="TD errors"):
        buffer.update_priorities([1, 2], [1.0])
    with pytest.raises(ValueError, match="not a stored transition"):
        buffer.update_priorities([-1], [1.0])
    with pytest.raises(ValueError, match="integers"):
        buffer.update_priorities([1.0], [1.0])
    with pytest.raises(ValueError, match="empty"):
        make_buffer(4).sample(2)


def test_reset_clears_priorities() -> None:
    buffer = make_buffer(8)
    fill(buffer, 8, np.random.default_rng(9))
    buffer.update_priorities([0], [50.0])
    buffer.reset()
    assert np.all(buffer.priorities == 0.0) and buffer.max_priority == 1.0
    with pytest.raises(ValueError, match="empty"):
        buffer.sample(2)


@pytest.fixture
def make_model(make_baseline_dqn: Callable[..., BaselineDQN]) -> Callable[..., BaselineDQN]:
    """This file's models: BaselineDQN with prioritized replay on ``IdentityEnv(4)``, learning from step 100."""
    settings = dict(
        learning_rate=1e-3,
        buffer_size=5000,
        learning_starts=100,
        batch_size=32,
        gamma=0.1,
        exploration_fraction=0.3,
        exploration_final_eps=0.02,
        replay_buffer_class=PrioritizedReplayBuffer,
        policy_kwargs=dict(net_arch=[32]),
        device="cpu",
    )

    def make(**kwargs: Any) -> BaselineDQN:
        return make_baseline_dqn(IdentityEnv(4), **{**settings, **kwargs})

    return make


def test_replay_buffer_persistence(make_model: Callable[..., BaselineDQN], tmp_path) -> None:
    model = make_model()
    model.learn(400)
    buffer = model.replay_buffer
    assert isinstance(buffer, PrioritizedReplayBuffer)
    assert len(np.unique(buffer.priorities[: buffer.size()])) > 10  # priorities were updated
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    other = make_model(seed=1)
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    loaded = other.replay_buffer
    assert isinstance(loaded, PrioritizedReplayBuffer)
    assert np.array_equal(loaded.priorities, buffer.priorities)
    assert np.array_equal(loaded.sum_tree._sums, buffer.sum_tree._sums)
    assert loaded.sum_tree.min() == buffer.sum_tree.min()
    assert loaded.max_priority == buffer.max_priority and loaded.beta == buffer.beta
    np.random.seed(0)
    expected = buffer.sample(32)
    np.random.seed(0)
    got = loaded.sample(32)
    assert np.array_equal(got.indices, expected.indices) and th.equal(got.weights, expected.weights)
    # and it keeps training
    other.learn(200, reset_num_timesteps=False)
    assert other.num_timesteps == 200 and other.replay_buffer.size() == 600


@pytest.mark.parametrize("double_q", [False, True])
def test_baseline_dqn_per_learns_identity(make_model: Callable[..., BaselineDQN], double_q: bool) -> None:
    model = make_model(double_q=double_q)
    model.learn(1500)
    mean_reward, _ = evaluate_policy(model, Monitor(IdentityEnv(4)), n_eval_episodes=10)
    assert mean_reward >= 90
    assert 0.4 < model.replay_buffer.beta <= 1.0  # type: ignore[union-attr]


@pytest.mark.parametrize("double_q", [False, True])
@pytest.mark.parametrize("prioritized", [False, True])
def test_train_loss_and_targets(make_model: Callable[..., BaselineDQN], double_q: bool, prioritized: bool) -> None:
    """One gradient step with learning rate 0: the logged loss is the (weighted) Huber loss of the right target."""
    kwargs = {} if prioritized else dict(replay_buffer_class=None)
    model = make_model(double_q=double_q, learning_rate=0.0, gamma=0.9, **kwargs)
    model.set_logger(configure(None, []))
    model.learn(150)
    # Make the online and target networks differ, so that Double DQN and DQN targets differ
    with th.no_grad():
        for param in model.q_net_target.parameters():
            param.add_(th.randn_like(param))
    np.random.seed(42)
    batch = model.replay_buffer.sample(32)  # type: ignore[union-attr]
    with th.no_grad():
        next_target = model.q_net_target(batch.next_observations)
        if double_q:
            next_q = next_target.gather(1, model.q_net(batch.next_observations).argmax(dim=1, keepdim=True))
        else:
            next_q = next_target.max(dim=1, keepdim=True).values
        target = batch.rewards + (1 - batch.dones) * 0.9 * next_q
        current = model.q_net(batch.observations).gather(1, batch.actions.long())
        elementwise = th.nn.functional.smooth_l1_loss(current, target, reduction="none")
        weights = batch.weights if prioritized else th.ones_like(elementwise)  # type: ignore[union-attr]
        expected_loss = (weights * elementwise).mean().item()
    np.random.seed(42)
    model.train(gradient_steps=1, batch_size=32)
    assert model.logger.name_to_value["train/loss"] == pytest.approx(expected_loss, rel=1e-5)
    if prioritized:
        expected_priorities = ((current - target).abs().numpy().reshape(-1) + 1e-6) ** 0.6
        priorities = model.replay_buffer.priorities.reshape(-1)  # type: ignore[union-attr]
        # last write wins for duplicated indices
        last = {index: value for index, value in zip(batch.indices, expected_priorities, strict=True)}  # type: ignore[union-attr]
        np.testing.assert_allclose(priorities[list(last)], list(last.values()), rtol=1e-5)


def test_n_envs_2_model(make_baseline_dqn: Callable[..., BaselineDQN]) -> None:
    env = DummyVecEnv([lambda: IdentityEnv(4)] * 2)
    model = make_baseline_dqn(env, buffer_size=1000, train_freq=4, replay_buffer_class=PrioritizedReplayBuffer)
    model.learn(300)
    buffer = model.replay_buffer
    assert isinstance(buffer, PrioritizedReplayBuffer) and buffer.n_envs == 2
    assert np.all(buffer.priorities[: buffer.size()] > 0)
