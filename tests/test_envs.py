"""Tests for the thesis environments registered by :mod:`sb3_bdqn.envs`."""

import copy
import importlib
import math
import os
import pickle
import subprocess
import sys
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

import sb3_bdqn.envs
from sb3_bdqn.envs import (
    LUNAR_LANDER_EVAL_ID,
    LUNAR_LANDER_ID,
    MOUNTAIN_CAR_ID,
    PENDULUM_SWING_UP_ID,
    THESIS_ENV_IDS,
    MountainCarThesisEnv,
    PendulumSwingUpEnv,
    ScaleReward,
    discrete_torques,
    register_envs,
)

# Box2D's SWIG bindings warn on import (and crash if that warning is turned into an error)
pytestmark = pytest.mark.filterwarnings("ignore:builtin type .* has no __module__ attribute:DeprecationWarning")

N_ACTIONS = {PENDULUM_SWING_UP_ID: 2, MOUNTAIN_CAR_ID: 3, LUNAR_LANDER_ID: 4, LUNAR_LANDER_EVAL_ID: 4}


def _time_limit(env: gym.Env) -> int | None:
    """The ``max_episode_steps`` of the TimeLimit wrapper in ``env``'s chain, or ``None`` without one."""
    while isinstance(env, gym.Wrapper):
        # duck-typed: RL Zoo monkey-patches gymnasium's TimeLimit class when imported
        if "_max_episode_steps" in vars(env):
            return env._max_episode_steps
        env = env.env
    return None


def _rollout(env: gym.Env, actions: list[Any], seed: int) -> tuple[list[np.ndarray], list[float]]:
    """Reset with ``seed`` and play ``actions`` (no episode end expected), returning observations and rewards."""
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(action)
        assert not (terminated or truncated)
        observations.append(obs)
        rewards.append(float(reward))
    return observations, rewards


def test_ids_and_constants() -> None:
    assert PENDULUM_SWING_UP_ID == "sb3_bdqn/PendulumSwingUp-v0"
    assert MOUNTAIN_CAR_ID == "sb3_bdqn/MountainCarThesis-v0"
    assert LUNAR_LANDER_ID == "sb3_bdqn/LunarLanderThesis-v0"
    assert LUNAR_LANDER_EVAL_ID == "sb3_bdqn/LunarLanderThesisEval-v0"
    for name in sb3_bdqn.envs.__all__:
        assert hasattr(sb3_bdqn.envs, name), name
    for env_id in THESIS_ENV_IDS:
        assert env_id in gym.registry
        # lazy entry points: registering does not import the environment modules' dependencies
        assert isinstance(gym.spec(env_id).entry_point, str)


def test_import_does_not_need_box2d() -> None:
    repo_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(sb3_bdqn.envs.__file__))))
    code = (
        "import sys; import sb3_bdqn.envs; "
        "assert 'Box2D' not in sys.modules and 'gymnasium.envs.box2d' not in sys.modules; "
        "from sb3_bdqn.envs import LunarLanderThesisEnv; assert 'Box2D' in sys.modules"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([repo_root, os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=repo_root, timeout=120)


@pytest.mark.parametrize("env_id", THESIS_ENV_IDS)
def test_make_and_check_env(env_id: str) -> None:
    env = gym.make(env_id)
    assert isinstance(env.action_space, spaces.Discrete)
    assert env.action_space.n == N_ACTIONS[env_id]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", THESIS_ENV_IDS)
def test_make_vec_env(env_id: str) -> None:
    vec_env = make_vec_env(env_id, n_envs=2, seed=0)
    vec_env.reset()
    for _ in range(3):
        vec_env.step(np.array([vec_env.action_space.sample() for _ in range(vec_env.num_envs)]))
    vec_env.close()


def test_lunar_lander_copy_and_pickle() -> None:
    from sb3_bdqn.envs.lunar_lander import LunarLanderThesisEnv

    env = LunarLanderThesisEnv(gravity=-9.0)
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        assert isinstance(clone, LunarLanderThesisEnv)
        assert clone.gravity == -9.0
        assert not clone.continuous
    env.close()


def test_lunar_lander_matches_gymnasium() -> None:
    env = gym.make(LUNAR_LANDER_ID)
    reference = gym.make("LunarLander-v3")
    actions = [2, 1, 0, 3, 2, 2]
    obs, rewards = _rollout(env, actions, seed=3)
    ref_obs, ref_rewards = _rollout(reference, actions, seed=3)
    np.testing.assert_array_equal(np.array(obs), np.array(ref_obs))
    assert rewards == ref_rewards
    with pytest.raises(TypeError, match="continuous"):
        gym.make(LUNAR_LANDER_ID, continuous=True)


def test_lunar_lander_time_limits() -> None:
    assert gym.spec(LUNAR_LANDER_ID).max_episode_steps == 2000
    assert gym.spec(LUNAR_LANDER_EVAL_ID).max_episode_steps == 500
    assert _time_limit(gym.make(LUNAR_LANDER_ID)) == 2000
    assert _time_limit(gym.make(LUNAR_LANDER_EVAL_ID)) == 500
    # the gym.make keyword also selects the evaluation horizon (e.g. RL Zoo's --eval-env-kwargs)
    assert _time_limit(gym.make(LUNAR_LANDER_ID, max_episode_steps=500)) == 500


@pytest.mark.parametrize(("env_id", "limit"), [(LUNAR_LANDER_ID, 2000), (LUNAR_LANDER_EVAL_ID, 500)])
def test_lunar_lander_truncates(env_id: str, limit: int) -> None:
    env = gym.make(env_id)
    env.reset(seed=0)
    lander = env.unwrapped.lander
    for step in range(1, limit + 1):
        # keep the lander hovering: it neither lands nor crashes, so only the time limit ends the episode
        lander.linearVelocity = (0.0, 0.0)
        lander.angularVelocity = 0.0
        lander.angle = 0.0
        lander.position = (lander.position[0], 10.0)
        _, _, terminated, truncated, _ = env.step(0)
        assert not terminated
        assert truncated == (step == limit)


def test_pendulum_truncates_at_200_and_never_terminates() -> None:
    env = gym.make(PENDULUM_SWING_UP_ID)
    assert gym.spec(PENDULUM_SWING_UP_ID).max_episode_steps == 200
    for episode in range(2):
        env.reset(seed=episode)
        env.action_space.seed(episode)
        for step in range(1, 201):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            assert not terminated
            assert truncated == (step == 200)


@pytest.mark.parametrize(
    ("n_actions", "expected"), [(2, [-2.0, 2.0]), (3, [-2.0, 0.0, 2.0]), (5, [-2.0, -1.0, 0.0, 1.0, 2.0])]
)
def test_pendulum_torque_mapping(n_actions: int, expected: list[float]) -> None:
    env = gym.make(PENDULUM_SWING_UP_ID, n_actions=n_actions)
    assert env.action_space == spaces.Discrete(n_actions)
    np.testing.assert_array_equal(env.unwrapped.torques, np.array(expected, dtype=np.float32))
    np.testing.assert_array_equal(discrete_torques(n_actions), expected)
    assert env.unwrapped.n_actions == n_actions
    # each discrete action behaves exactly like gymnasium's Pendulum with the mapped torque
    reference = gym.make("Pendulum-v1")
    actions = [i % n_actions for i in range(7)] + [n_actions - 1, 0]
    obs, rewards = _rollout(env, actions, seed=42)
    ref_obs, ref_rewards = _rollout(reference, [np.array([expected[a]], dtype=np.float32) for a in actions], seed=42)
    np.testing.assert_array_equal(np.array(obs), np.array(ref_obs))
    assert rewards == ref_rewards


def test_pendulum_observation_and_initial_state() -> None:
    env = gym.make(PENDULUM_SWING_UP_ID)
    reference = gym.make("Pendulum-v1")
    assert env.observation_space == reference.observation_space
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        ref_obs, _ = reference.reset(seed=seed)
        np.testing.assert_array_equal(obs, ref_obs)
        theta, theta_dot = env.unwrapped.state
        np.testing.assert_allclose(obs, [np.cos(theta), np.sin(theta), theta_dot], rtol=1e-6)
    first_obs = {tuple(env.reset(seed=seed)[0]) for seed in range(5)}
    assert len(first_obs) == 5  # random initial states


def test_pendulum_invalid_action() -> None:
    env = PendulumSwingUpEnv(n_actions=3)
    env.reset(seed=0)
    for action in (3, -1, 0.5):
        with pytest.raises(ValueError, match="action"):
            env.step(action)


@pytest.mark.parametrize("scale", [0.1, 0.25, 3.0])
def test_pendulum_reward_scale_is_exact(scale: float) -> None:
    actions = [0, 1, 1, 0, 1, 0, 0, 1] * 3
    _, unscaled = _rollout(gym.make(PENDULUM_SWING_UP_ID), actions, seed=7)
    obs_scaled, scaled = _rollout(gym.make(PENDULUM_SWING_UP_ID, reward_scale=scale), actions, seed=7)
    obs_unscaled, _ = _rollout(gym.make(PENDULUM_SWING_UP_ID), actions, seed=7)
    np.testing.assert_array_equal(np.array(obs_scaled), np.array(obs_unscaled))
    assert scaled == [r * scale for r in unscaled]
    assert all(r < 0 for r in unscaled)


@pytest.mark.parametrize("scale", [0.1, 2.0])
def test_scale_reward_wrapper_is_exact(scale: float) -> None:
    actions = [1, 0, 0, 1, 1, 1, 0] * 3
    _, unscaled = _rollout(gym.make(PENDULUM_SWING_UP_ID), actions, seed=11)
    wrapped = ScaleReward(gym.make(PENDULUM_SWING_UP_ID), scale=scale)
    assert wrapped.scale == scale
    _, scaled = _rollout(wrapped, actions, seed=11)
    assert scaled == [r * scale for r in unscaled]
    # the wrapper and the env keyword agree
    _, keyword = _rollout(gym.make(PENDULUM_SWING_UP_ID, reward_scale=scale), actions, seed=11)
    assert keyword == scaled
    # generic: works on any env
    _, mc_rewards = _rollout(ScaleReward(gym.make(MOUNTAIN_CAR_ID), scale=scale), [0, 1, 2], seed=0)
    assert mc_rewards == [-1.0 * scale] * 3


def test_monitor_under_scale_reward_records_unscaled_returns() -> None:
    scale, seed = 0.1, 5
    vec_env = make_vec_env(
        PENDULUM_SWING_UP_ID, n_envs=1, seed=seed, wrapper_class=ScaleReward, wrapper_kwargs={"scale": scale}
    )
    assert isinstance(vec_env.envs[0], ScaleReward)
    assert isinstance(vec_env.envs[0].env, Monitor)  # Monitor sits below the scaling wrapper
    vec_env.reset()
    vec_env.action_space.seed(seed)
    actions, scaled_return, episode_info = [], 0.0, None
    for _ in range(200):
        action = vec_env.action_space.sample()
        actions.append(action)
        _, rewards, dones, infos = vec_env.step(np.array([action]))
        scaled_return += float(rewards[0])
        if dones[0]:
            episode_info = infos[0]["episode"]
    assert episode_info is not None
    assert episode_info["l"] == 200
    # the same episode in the plain env (make_vec_env seeds env 0 with `seed`)
    reference = gym.make(PENDULUM_SWING_UP_ID)
    reference.reset(seed=seed)
    unscaled_return = sum(float(reference.step(a)[1]) for a in actions)
    assert episode_info["r"] == pytest.approx(unscaled_return, abs=1e-5)  # Monitor rounds to 6 decimals
    assert scaled_return == pytest.approx(scale * unscaled_return, rel=1e-5)  # VecEnv rewards are float32
    assert unscaled_return < scaled_return < 0


class _ConstantPolicy:
    """Minimal ``predict`` implementation for :func:`evaluate_policy`."""

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> Any:
        return np.ones(len(observation), dtype=np.int64), None


def test_evaluate_policy_under_scale_reward_is_unscaled() -> None:
    kwargs: dict[str, Any] = dict(n_envs=1, seed=3)
    plain = make_vec_env(PENDULUM_SWING_UP_ID, **kwargs)
    scaled = make_vec_env(PENDULUM_SWING_UP_ID, wrapper_class=ScaleReward, wrapper_kwargs={"scale": 0.1}, **kwargs)
    plain_returns, _ = evaluate_policy(_ConstantPolicy(), plain, n_eval_episodes=2, return_episode_rewards=True)
    scaled_returns, _ = evaluate_policy(_ConstantPolicy(), scaled, n_eval_episodes=2, return_episode_rewards=True)
    assert scaled_returns == pytest.approx(plain_returns)


def test_mountain_car_has_no_time_limit() -> None:
    assert gym.spec(MOUNTAIN_CAR_ID).max_episode_steps is None
    env = gym.make(MOUNTAIN_CAR_ID)
    assert _time_limit(env) is None
    assert isinstance(env.unwrapped, MountainCarThesisEnv)
    env.reset(seed=0)
    for _ in range(1000):  # far beyond MountainCar-v0's 200 steps; doing nothing never reaches the goal
        _, reward, terminated, truncated, _ = env.step(1)
        assert reward == -1.0
        assert not (terminated or truncated)
    # gymnasium's max_episode_steps keyword still adds a cut-off
    limited = gym.make(MOUNTAIN_CAR_ID, max_episode_steps=50)
    assert _time_limit(limited) == 50


def test_mountain_car_terminates_at_goal() -> None:
    env = gym.make(MOUNTAIN_CAR_ID)
    env.reset(seed=0)
    env.unwrapped.state = np.array([0.49, 0.05])
    obs, reward, terminated, truncated, _ = env.step(2)  # push right
    assert terminated
    assert not truncated
    assert reward == -1.0
    assert obs[0] >= env.unwrapped.goal_position


@pytest.mark.parametrize("n_actions", [1, 0, -3, 2.5, "2", True, None])
def test_bad_n_actions(n_actions: Any) -> None:
    with pytest.raises(ValueError, match="n_actions"):
        gym.make(PENDULUM_SWING_UP_ID, n_actions=n_actions)


@pytest.mark.parametrize("bad", [0.0, -0.1, math.inf, -math.inf, math.nan, "0.1", None, True])
def test_bad_scale(bad: Any) -> None:
    with pytest.raises(ValueError, match="reward_scale"):
        gym.make(PENDULUM_SWING_UP_ID, reward_scale=bad)
    with pytest.raises(ValueError, match="scale"):
        ScaleReward(gym.make(PENDULUM_SWING_UP_ID), scale=bad)


def test_numpy_scalars_accepted() -> None:
    env = gym.make(PENDULUM_SWING_UP_ID, n_actions=np.int64(3), reward_scale=np.float32(0.5))
    assert env.action_space.n == 3
    assert ScaleReward(env, scale=np.float64(0.1)).scale == 0.1


def test_registering_twice_is_harmless() -> None:
    specs = {env_id: gym.spec(env_id) for env_id in THESIS_ENV_IDS}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
        register_envs()
        importlib.reload(sb3_bdqn.envs)
        importlib.import_module("sb3_bdqn.envs")
    for env_id in THESIS_ENV_IDS:
        assert gym.spec(env_id) == specs[env_id]
        gym.make(env_id).close()


def test_register_after_removal() -> None:
    removed = gym.registry.pop(PENDULUM_SWING_UP_ID)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            register_envs()
        assert gym.spec(PENDULUM_SWING_UP_ID).max_episode_steps == 200
    finally:
        gym.registry[PENDULUM_SWING_UP_ID] = removed
