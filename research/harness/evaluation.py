"""
The harness' one greedy evaluation, used by both of its records (the thesis' protocol,
:class:`~research.harness.run_record.RunRecord`, and the classic suite's,
``research.harness.suite_record.SuiteRecord``): SB3's ``evaluate_policy`` of the deterministic policy on
evaluation environments of the run's own (:func:`evaluation_envs`: the plain environment, no ``env_wrapper``, so the
rewards are unscaled), which also gives each episode's discounted return and the acting network's value of its first
state (the value-accuracy diagnostic of the classic suite).
"""

import math
from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv


def evaluation_envs(env_id: str, n_envs: int, seed: int, env_kwargs: dict[str, Any] | None = None) -> VecEnv:
    """
    Evaluation environments: the plain environment (no ``env_wrapper``: unscaled rewards), ``n_envs`` copies stepped
    together, copy ``i`` seeded ``seed + i``.
    """
    return make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs or None)


class GreedyEpisodes(NamedTuple):
    """The episodes of one greedy evaluation, in the order they ended (SB3's ``evaluate_policy``'s)."""

    #: Each episode's return (unscaled)
    returns: list[float]
    #: Each episode's length
    lengths: list[int]
    #: Each episode's discounted return, ``sum_t gamma^t r_t`` with the model's ``gamma``
    discounted: list[float]
    #: ``max_a Q(s_0, a)`` of the acting network (``model.q_net``) on each episode's first state
    predicted: list[float]


def greedy_episodes(model: BaseAlgorithm, env: VecEnv, n_episodes: int) -> GreedyEpisodes:
    """
    ``n_episodes`` greedy episodes of ``model`` on ``env`` (SB3's ``evaluate_policy``, ``deterministic=True``: the
    episodes are divided among the copies as evenly as possible, each copy going on from where it stands).

    :param model: A model with a ``q_net`` (BDQN, DQN)
    :param env: The evaluation environments (:func:`evaluation_envs`)
    :param n_episodes: The number of episodes
    :return: The episodes (:class:`GreedyEpisodes`)
    """
    gamma = float(model.gamma)  # type: ignore[attr-defined]
    discounted_so_far = np.zeros(env.num_envs)
    first_values = np.full(env.num_envs, math.nan)
    discounted: list[float] = []
    predicted: list[float] = []

    def on_step(local: dict[str, Any], _: dict[str, Any]) -> None:
        # called by evaluate_policy for copy i after each step, before it counts an ended episode
        i, length = local["i"], int(local["current_lengths"][local["i"]])
        if length == 1:  # the step from the episode's first state, local["observations"][i]
            with th.no_grad():
                obs = model.policy.obs_to_tensor(local["observations"][i])[0]
                first_values[i] = float(model.q_net(obs).max())  # type: ignore[attr-defined]
            discounted_so_far[i] = 0.0
        discounted_so_far[i] += gamma ** (length - 1) * float(local["reward"])
        if local["done"] and (not local["is_monitor_wrapped"] or "episode" in local["info"]):
            discounted.append(float(discounted_so_far[i]))
            predicted.append(float(first_values[i]))

    returns, lengths = evaluate_policy(
        model,  # type: ignore[arg-type]
        env,
        n_eval_episodes=n_episodes,
        deterministic=True,
        return_episode_rewards=True,
        warn=False,
        callback=on_step,
    )
    returns_list = [float(value) for value in returns]  # type: ignore[union-attr]
    lengths_list = [int(value) for value in lengths]  # type: ignore[union-attr]
    return GreedyEpisodes(returns_list, lengths_list, discounted, predicted)
