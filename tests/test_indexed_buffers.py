import ast
import dataclasses
import pathlib

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer

import sb3_bdqn.common
from sb3_bdqn.common.indexed_buffers import (
    CachedTargets,
    IndexedDictReplayBuffer,
    IndexedNStepReplayBuffer,
    IndexedReplayBuffer,
)

OBS_SPACE = spaces.Box(-10, 10, (3,), np.float32)
ACTION_SPACE = spaces.Discrete(4)


def _fill(buffers, n_envs: int, n_add: int, seed: int = 0, dict_obs: bool = False) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(n_add):
        obs = rng.normal(size=(n_envs, 3)).astype(np.float32)
        next_obs = rng.normal(size=(n_envs, 3)).astype(np.float32)
        if dict_obs:
            obs, next_obs = {"x": obs}, {"x": next_obs}
        action = rng.integers(0, 4, size=(n_envs, 1))
        reward = rng.normal(size=n_envs).astype(np.float32)
        done = rng.random(n_envs) < 0.15
        infos = [{"TimeLimit.truncated": bool(d and rng.random() < 0.5)} for d in done]
        for buffer in buffers:
            buffer.add(obs, next_obs, action, reward, done, infos)


@pytest.mark.parametrize("n_envs", [1, 3])
@pytest.mark.parametrize("n_add", [20, 70])  # partly filled and wrapped around
@pytest.mark.parametrize("optimize_memory_usage", [False, True])
def test_same_batches_as_sb3_replay_buffer(n_envs, n_add, optimize_memory_usage):
    kwargs = dict(
        n_envs=n_envs,
        optimize_memory_usage=optimize_memory_usage,
        handle_timeout_termination=not optimize_memory_usage,
        device="cpu",
    )
    ours = IndexedReplayBuffer(50 * n_envs, OBS_SPACE, ACTION_SPACE, **kwargs)
    sb3 = ReplayBuffer(50 * n_envs, OBS_SPACE, ACTION_SPACE, **kwargs)
    _fill([ours, sb3], n_envs, n_add)
    np.random.seed(3)
    expected = sb3.sample(64)
    np.random.seed(3)
    got = ours.sample(64)
    for name in ("observations", "actions", "next_observations", "dones", "rewards"):
        assert th.equal(getattr(got, name), getattr(expected, name)), name
    positions, env_indices = np.divmod(got.indices, n_envs)
    assert np.array_equal(ours.observations[positions, env_indices], got.observations.numpy())
    assert np.array_equal(got.indices, got.next_indices)
    assert got.discounts is None and got.weights is None and got.target_q is None


@pytest.mark.parametrize("buffer_class", [IndexedReplayBuffer, IndexedNStepReplayBuffer])
@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("n_add", [30, 90])
def test_same_batches_as_sb3_n_step_buffer(buffer_class, n_envs, n_add):
    ours = buffer_class(40 * n_envs, OBS_SPACE, ACTION_SPACE, "cpu", n_envs, n_steps=3, gamma=0.9)
    sb3 = NStepReplayBuffer(40 * n_envs, OBS_SPACE, ACTION_SPACE, "cpu", n_envs, n_steps=3, gamma=0.9)
    _fill([ours, sb3], n_envs, n_add)
    np.random.seed(5)
    expected = sb3.sample(128)
    np.random.seed(5)
    got = ours.sample(128)
    for name in ("observations", "actions", "next_observations", "dones", "rewards", "discounts"):
        assert th.equal(getattr(got, name), getattr(expected, name)), name
    # next observations come from the transition at next_indices
    positions, env_indices = np.divmod(got.next_indices, n_envs)
    assert np.array_equal(ours.next_observations[positions, env_indices], got.next_observations.numpy())
    assert np.any(got.next_indices != got.indices)


def test_same_batches_as_sb3_dict_buffer():
    space = spaces.Dict({"x": OBS_SPACE})
    ours = IndexedDictReplayBuffer(60, space, ACTION_SPACE, "cpu", 2)
    sb3 = DictReplayBuffer(60, space, ACTION_SPACE, "cpu", 2)
    _fill([ours, sb3], 2, 45, dict_obs=True)
    np.random.seed(1)
    expected = sb3.sample(32)
    np.random.seed(1)
    got = ours.sample(32)
    assert th.equal(got.observations["x"], expected.observations["x"])
    assert th.equal(got.next_observations["x"], expected.next_observations["x"])
    for name in ("actions", "dones", "rewards"):
        assert th.equal(getattr(got, name), getattr(expected, name)), name


@dataclasses.dataclass
class _Targets:
    """Cached target values of the buffer's protocol (:class:`CachedTargets`), without the algorithm's cache."""

    values: np.ndarray
    next_values: np.ndarray
    previous_next_values: np.ndarray | None = None


@pytest.mark.parametrize("previous", [False, True])
@pytest.mark.parametrize("n_steps", [1, 3])
def test_cached_values_follow_the_indices(n_steps, previous):
    buffer = IndexedReplayBuffer(40, OBS_SPACE, ACTION_SPACE, "cpu", 2, n_steps=n_steps)
    _fill([buffer], 2, 30)
    rng = np.random.default_rng(0)
    shape = (buffer.buffer_size, 2, 4)
    values, next_values, previous_values = (rng.normal(size=shape).astype(np.float32) for _ in range(3))
    cache: CachedTargets = _Targets(values, next_values, previous_values if previous else None)
    buffer.target_cache = cache
    data = buffer.sample(50)
    assert np.array_equal(data.target_q.numpy(), values.reshape(-1, 4)[data.indices])
    assert np.array_equal(data.next_target_q.numpy(), next_values.reshape(-1, 4)[data.next_indices])
    if previous:
        assert np.array_equal(data.previous_next_target_q.numpy(), previous_values.reshape(-1, 4)[data.next_indices])
    else:
        assert data.previous_next_target_q is None


def test_common_imports_nothing_of_the_algorithm():
    # common/ defines the protocols it reads (CachedTargets); bdqn/ implements them
    imported = {
        node.module if isinstance(node, ast.ImportFrom) else alias.name
        for path in pathlib.Path(sb3_bdqn.common.__file__).parent.glob("*.py")
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.ImportFrom | ast.Import)
        for alias in node.names
    }
    assert "sb3_bdqn.common.indexed_buffers" in imported
    assert not [name for name in imported if name and name.startswith(("sb3_bdqn.bdqn", "sb3_bdqn.dqn"))]


def test_stored_observations():
    buffer = IndexedReplayBuffer(10, OBS_SPACE, ACTION_SPACE, "cpu", 2)
    _fill([buffer], 2, 3)
    assert buffer.stored_observations(False).shape == (3, 2, 3)
    assert np.array_equal(buffer.stored_observations(True), buffer.next_observations[:3])


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_steps"):
        IndexedReplayBuffer(10, OBS_SPACE, ACTION_SPACE, n_steps=0)
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        IndexedReplayBuffer(10, OBS_SPACE, ACTION_SPACE, optimize_memory_usage=True, n_steps=2)
