"""
One run of the thesis' evaluation protocol.

:func:`execute_run` trains on the Zoo block's environment (with its ``env_wrapper``, e.g. the training-only reward
scale) and, after every iteration of ``C = target_update_interval`` steps, scores the greedy policy on an unwrapped
evaluation environment (thesis section 4.2: 5 episodes, unscaled rewards summed per episode, averaged over the
episodes). It returns tidy rows, one per iteration. With :attr:`~sb3_bdqn.experiments.runner.RunSpec.n_episodes` it
trains until that many training episodes have finished instead (Mountain Car, Lunar Lander) and returns one row per
finished episode (its length and unscaled return, and the greedy score after it when ``n_eval_episodes > 0``); with
``n_eval_episodes=0`` nothing is evaluated (time per iteration only, thesis Fig. 4.11); with
:attr:`~sb3_bdqn.experiments.runner.RunSpec.value_grid` it also records ``max_a Q(s, a)`` over a grid of Pendulum
states (thesis Fig. 4.9).

The evaluation runs inside training, at the step where the ``k``-th iteration ends: callbacks are called after the
environment step and before BDQN's merge at that step, so BDQN is scored with ``Q~ = Q^T + Q^R``, which is exactly
the ``Q^T`` after the merge ("score after iteration ``k``"); DQN is scored with its online network.
"""

import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_bdqn.zoo_config import env_wrapper
from sb3_bdqn.experiments.runner import ROW_COLUMNS, RunSpec, algo_class, resolve_hyperparams

VALUE_GRID_RANGES = ((-math.pi, math.pi), (-8.0, 8.0))


def value_grid_states(size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Pendulum observations on a grid of angle and angular velocity (thesis Fig. 4.9).

    :param size: Points per axis
    :return: The angles ``[size]``, the angular velocities ``[size]`` and the observations
        ``[size * size, 3]`` (``cos, sin, velocity``), velocity-major: row ``i * size + j`` has velocity ``i``
        and angle ``j``
    """
    (theta_low, theta_high), (velocity_low, velocity_high) = VALUE_GRID_RANGES
    theta = np.linspace(theta_low, theta_high, size)
    velocity = np.linspace(velocity_low, velocity_high, size)
    velocity_grid, theta_grid = np.meshgrid(velocity, theta, indexing="ij")
    observations = np.stack([np.cos(theta_grid), np.sin(theta_grid), velocity_grid], axis=-1).reshape(-1, 3)
    return theta, velocity, observations.astype(np.float32)


class _Recorder(BaseCallback):
    """
    Record a row after every iteration of ``interval`` calls, or after every finished training episode when
    ``n_episodes`` is set (then stop training after ``n_episodes``): the greedy score (after the step, before BDQN's
    merge at that step), times, episode statistics and, with a value grid, ``max_a Q`` on the grid.
    """

    def __init__(
        self,
        interval: int,
        eval_env: VecEnv | None,
        n_eval_episodes: int,
        n_episodes: int | None = None,
        value_grid: int = 0,
    ) -> None:
        super().__init__()
        self.interval = interval
        self.eval_env = eval_env
        self.n_eval_episodes = n_eval_episodes
        self.n_episodes = n_episodes
        self.value_states = value_grid_states(value_grid)[2] if value_grid else None
        self.records: list[dict[str, Any]] = []
        self.values: list[np.ndarray] = []
        # Per evaluation: the step, the greedy episodes' returns and lengths (RL Zoo's evaluations.npz)
        self.evaluations: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._start = 0.0
        self._eval_time = 0.0
        self._last_train_time = 0.0
        self._episodes = 0

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        finished = [info["episode"] for info in self.locals.get("infos", []) if "episode" in info]
        if self.n_episodes is None:
            self._episodes += len(finished)
            if self.n_calls % self.interval == 0:
                self._record(math.nan, math.nan)
            return True
        for episode in finished:
            self._episodes += 1
            self._record(float(episode["l"]), float(episode["r"]))
            if self._episodes >= self.n_episodes:
                return False
        return True

    def _evaluate(self) -> dict[str, float]:
        if self.eval_env is None or self.n_eval_episodes == 0:
            return dict(score=math.nan, score_std=math.nan, score_min=math.nan, score_max=math.nan)
        episode_rewards, episode_lengths = evaluate_policy(
            self.model,  # type: ignore[arg-type]
            self.eval_env,
            n_eval_episodes=self.n_eval_episodes,
            deterministic=True,
            return_episode_rewards=True,
            warn=False,
        )
        rewards = np.asarray(episode_rewards, dtype=float)
        self.evaluations.append((int(self.num_timesteps), rewards, np.asarray(episode_lengths, dtype=int)))
        return dict(score=rewards.mean(), score_std=rewards.std(), score_min=rewards.min(), score_max=rewards.max())

    def _greedy_values(self) -> tuple[float, float]:
        if self.value_states is None:
            return math.nan, math.nan
        import torch as th

        with th.no_grad():
            observations = th.as_tensor(self.value_states, device=self.model.device)
            values = self.model.q_net(observations).max(dim=1).values.cpu().numpy()  # type: ignore[attr-defined]
        size = round(math.sqrt(len(values)))
        self.values.append(values.reshape(size, size))
        return float(values.max()), float(values.min())

    def _record(self, episode_length: float, episode_return: float) -> None:
        eval_start = time.perf_counter()
        train_time = eval_start - self._start - self._eval_time
        scores = self._evaluate()
        q_max, q_min = self._greedy_values()
        now = time.perf_counter()
        self._eval_time += now - eval_start
        self.records.append(
            dict(
                steps=int(self.num_timesteps),
                **{key: float(value) for key, value in scores.items()},
                n_members=getattr(self.model, "n_members", math.nan),
                exploration_rate=float(self.model.exploration_rate),  # type: ignore[attr-defined]
                wall_time_s=now - self._start,
                train_time_s=train_time,
                iteration_time_s=train_time - self._last_train_time,
                episode=self._episodes,
                episode_length=episode_length,
                episode_return=episode_return,
                q_max=q_max,
                q_min=q_min,
            )
        )
        self._last_train_time = train_time


def make_envs(spec: RunSpec, block: Mapping[str, Any] | None = None) -> tuple[VecEnv, VecEnv | None]:
    """
    The training and evaluation environments of a run.

    :param spec: The run
    :param block: Its Zoo block (read when ``None``)
    :return: The training environment (the block's ``env_wrapper`` outside ``Monitor``, seeded ``seed``) and the
        evaluation environment (``None`` when ``n_eval_episodes == 0``): the plain environment (``eval_env_id`` if
        set; unscaled rewards), one copy per evaluation episode stepped together, copy ``i`` seeded
        ``seed + eval_seed_offset + i``
    """
    if block is None:
        block = resolve_hyperparams(spec)[0]
    n_envs = int(block.get("n_envs", 1))
    if n_envs != 1:
        raise ValueError(f"the runner evaluates once per iteration on n_envs=1 only, the block has n_envs={n_envs}")
    env_kwargs = {**(block.get("env_kwargs") or {}), **spec.env_kwargs} or None
    train_env = make_vec_env(
        spec.env_id, n_envs=1, seed=spec.seed, wrapper_class=env_wrapper(dict(block)), env_kwargs=env_kwargs
    )
    if spec.n_eval_episodes == 0:
        return train_env, None
    # Stepping the n_eval_episodes episodes together: the same protocol, n_eval_episodes times fewer predict calls
    eval_env = make_vec_env(
        spec.eval_env_id or spec.env_id,
        n_envs=spec.n_eval_episodes,
        seed=spec.seed + spec.eval_seed_offset,
        env_kwargs=env_kwargs,
    )
    return train_env, eval_env


def execute(spec: RunSpec) -> tuple[pd.DataFrame, np.ndarray | None, dict[str, np.ndarray] | None]:
    """
    :func:`execute_run`, with the value grids (:func:`load_values`) and the evaluations in the keys and shapes of
    RL Zoo's ``evaluations.npz``: ``timesteps [n_evals]``, ``results`` and ``ep_lengths [n_evals, n_eval_episodes]``
    (the greedy episodes' unscaled returns and lengths; ``None`` with ``n_eval_episodes=0``).
    """
    block, kwargs, _ = resolve_hyperparams(spec)
    interval = int(kwargs["target_update_interval"])
    train_env, eval_env = make_envs(spec, block)
    model = algo_class(spec.algo)(env=train_env, seed=spec.seed, verbose=0, **kwargs)
    callback = _Recorder(interval, eval_env, spec.n_eval_episodes, n_episodes=spec.n_episodes, value_grid=spec.value_grid)
    if spec.n_episodes is None:
        total_steps = spec.n_iterations * interval
    else:
        total_steps = int(spec.max_steps if spec.max_steps is not None else float(block["n_timesteps"]))
    model.learn(total_steps, callback=callback)
    train_env.close()
    if eval_env is not None:
        eval_env.close()

    net_arch = kwargs["policy_kwargs"].get("net_arch", [])
    rows = pd.DataFrame(callback.records, columns=[c for c in ROW_COLUMNS if c not in (*_META_COLUMNS, "iteration")])
    if spec.n_episodes is None:
        rows.insert(0, "iteration", np.arange(1, len(rows) + 1))
    else:
        rows.insert(0, "iteration", rows["steps"].to_numpy(dtype=int) // interval)
    meta = dict(
        run_id=spec.run_id,
        algo=spec.algo,
        variant=spec.variant,
        env_id=spec.env_id,
        hidden=int(net_arch[0]) if net_arch else 0,
        C=interval,
        gradient_steps=int(kwargs.get("gradient_steps", 1)),
        seed=spec.seed,
    )
    for position, (key, value) in enumerate(meta.items()):
        rows.insert(position, key, value)
    values = np.stack(callback.values).astype(np.float32) if callback.values else None
    evaluations = None
    if callback.evaluations:
        timesteps, results, lengths = zip(*callback.evaluations, strict=True)
        evaluations = dict(timesteps=np.array(timesteps), results=np.stack(results), ep_lengths=np.stack(lengths))
    return rows[list(ROW_COLUMNS)], values, evaluations


_META_COLUMNS = ("run_id", "algo", "variant", "env_id", "hidden", "C", "gradient_steps", "seed")


def execute_run(spec: RunSpec) -> pd.DataFrame:
    """
    Train one run and score the greedy policy after every iteration (thesis section 4.2), or after every finished
    training episode with :attr:`~sb3_bdqn.experiments.runner.RunSpec.n_episodes`.

    The training environment is the Zoo block's (``env_wrapper`` applied outside ``Monitor``, so the training-only
    reward scale never reaches the scores or ``episode_return``), the evaluation environments are the plain
    environment (unscaled rewards), one per evaluation episode, each running its first episode (e.g. 200 steps for
    the Pendulum).

    :param spec: The run
    :return: One row per iteration, or per finished training episode (columns
        :data:`~sb3_bdqn.experiments.runner.ROW_COLUMNS`); ``iteration`` is the number of finished iterations;
        ``n_members`` is the number of members of BDQN's ``Q^T`` before the merge at that step (NaN for DQN);
        ``wall_time_s`` the time since training started, ``train_time_s`` the same without the evaluations,
        ``iteration_time_s`` the training time since the previous row (the time between target updates, thesis
        Fig. 4.11); ``episode`` the number of finished training episodes, ``episode_length`` and ``episode_return`` that
        episode's (NaN per iteration); ``q_max`` and ``q_min`` the extremes of ``max_a Q`` on the value grid (NaN
        without one)
    """
    return execute(spec)[0]


def load_values(out: str | Path, spec: RunSpec) -> np.ndarray:
    """
    The value grids of a finished run with :attr:`~sb3_bdqn.experiments.runner.RunSpec.value_grid`
    (:func:`value_grid_states` gives the axes).

    :param out: The ``out`` directory of :func:`~sb3_bdqn.experiments.backends.run_specs`
    :param spec: The run
    :return: ``[n_rows, G, G]``: ``max_a Q`` after each recorded row (iteration), velocity along axis 1, angle
        along axis 2
    """
    with np.load(Path(out) / "runs" / f"{spec.run_id}.npz") as data:
        return data["values"]
