"""
The thesis' evaluation protocol as a callback of an RL Zoo train run (``sb3-bdqn train``), named by the run's
hyperparameter file (RL Zoo's ``callback`` entry, see :func:`research.harness.execution.execute`).

:class:`RunRecord` records a row after every iteration of ``C = target_update_interval`` environment steps, after
every ``eval_every`` steps, or after every finished training episode (then it stops training after ``n_episodes``):
the greedy score on evaluation environments of its own (the plain environment, unscaled rewards, seeds from
``seed + eval_seed_offset``: RL Zoo's evaluation environment is the training one, wrapped and seeded like it), times,
episode statistics and, with a value grid, ``max_a Q`` on a grid of Pendulum states. At the end of a whole run it
scores the final model on new evaluation environments and writes, in its folder, the evaluations as RL Zoo's
``evaluations.npz`` (:data:`EVALUATIONS_FILE`), the value grids (:data:`VALUES_FILE`) and the rest as JSON
(:data:`RECORD_FILE`; :func:`read_record` reads all three). The training episodes' lengths and returns are not
recorded here: RL Zoo's monitor files hold them (:func:`monitor_episodes`); the record keeps what those files have no
column for, the reward of each episode's last step as the algorithm received it.
"""

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from stable_baselines3.common.vec_env import VecEnv

from research.harness.evaluation import evaluation_envs, greedy_episodes
from research.harness.whole_run import WholeRunRecord

VALUE_GRID_RANGES = ((-math.pi, math.pi), (-8.0, 8.0))

#: What :class:`RunRecord` writes in its folder at the end of a whole run (:func:`read_record`): the rows, the last
#: rewards of the training episodes and the final evaluations, as JSON
RECORD_FILE = "run.json"
#: The evaluations in RL Zoo's ``evaluations.npz`` (``timesteps``, ``results``, ``ep_lengths``), if any
EVALUATIONS_FILE = "evaluations.npz"
#: The value grids (``values``: ``[n_rows, G, G]``), if any
VALUES_FILE = "values.npz"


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


class RunRecord(WholeRunRecord):
    """
    The rows of one run of the thesis' protocol (:func:`~research.harness.execution.execute_run`), recorded during an
    RL Zoo train run. Its keyword arguments are JSON values, so that the run's ``hyperparams.yml`` names it.

    :param folder: Where :data:`RECORD_FILE` goes
    :param interval: ``C``: a row after every ``interval`` calls (environment steps of the one training environment)
    :param total_steps: The run's environment steps (its end: a run stopped before it, or before ``n_episodes``
        episodes, writes nothing)
    :param eval_env_id: Environment of the evaluations
    :param eval_seed: Seed of the first evaluation environment
    :param n_eval_episodes: Greedy episodes per evaluation (one environment each); 0 evaluates nothing (score NaN)
    :param eval_env_kwargs: Keyword arguments of ``gym.make`` for the evaluation environments
    :param n_episodes: A row after every finished training episode instead, and stop training after this many
    :param value_grid: With ``G > 0``, ``max_a Q`` on a ``G x G`` grid (:func:`value_grid_states`) at every row
    :param eval_every: A row after every this many environment steps (of all training environments together) instead
    :param final_eval_episodes: Greedy evaluations of the final model, one per entry, over that many episodes, each on
        new environments (as many as the first entry)
    :param final_eval_seed: Seed of the first environment of the final evaluations
    """

    def __init__(
        self,
        folder: str,
        interval: int,
        total_steps: int,
        eval_env_id: str,
        eval_seed: int,
        n_eval_episodes: int,
        eval_env_kwargs: dict[str, Any] | None = None,
        n_episodes: int | None = None,
        value_grid: int = 0,
        eval_every: int | None = None,
        final_eval_episodes: list[int] | None = None,
        final_eval_seed: int = 0,
    ) -> None:
        super().__init__()
        self.folder = Path(folder)
        self.interval = int(interval)
        self.total_steps = int(total_steps)
        self.eval_env_id = eval_env_id
        self.eval_seed = int(eval_seed)
        self.n_eval_episodes = int(n_eval_episodes)
        self.eval_env_kwargs = dict(eval_env_kwargs or {})
        self.n_episodes = n_episodes
        self.eval_every = eval_every
        self.final_eval_episodes = list(final_eval_episodes or [])
        self.final_eval_seed = int(final_eval_seed)
        self.value_states = value_grid_states(value_grid)[2] if value_grid else None
        self.eval_env: VecEnv | None = None
        self.records: list[dict[str, Any]] = []
        # Per finished training episode, in the order of the environment steps and, within one, of the environments:
        # the step it ended at and the reward of its last step as the algorithm received it (e.g. Lunar Lander's +100
        # for coming to rest), which RL Zoo's monitor files do not hold
        self.episodes: list[tuple[int, float]] = []
        self.values: list[np.ndarray] = []
        # Per evaluation: the step, the greedy episodes' returns and lengths (RL Zoo's evaluations.npz)
        self.evaluations: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._start = 0.0
        self._eval_time = 0.0
        self._last_train_time = 0.0
        self._episodes = 0

    def _init_callback(self) -> None:
        if self.n_eval_episodes > 0:
            # Stepping the n_eval_episodes episodes together: the same protocol, n_eval_episodes times fewer predicts
            self.eval_env = evaluation_envs(self.eval_env_id, self.n_eval_episodes, self.eval_seed, self.eval_env_kwargs)

    def _on_training_start(self) -> None:
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        infos, rewards = self.locals.get("infos", []), self.locals.get("rewards")
        finished = []
        for index, info in enumerate(infos):
            if "episode" in info:
                finished.append(info["episode"])
                last_reward = float(rewards[index]) if rewards is not None else math.nan
                self.episodes.append((int(self.num_timesteps), last_reward))
        if self.eval_every is not None:
            self._episodes += len(finished)
            if self.num_timesteps // self.eval_every > len(self.records):
                self._record(math.nan, math.nan)
            return True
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
        if self.eval_env is None:
            return dict(score=math.nan, score_std=math.nan, score_min=math.nan, score_max=math.nan)
        episodes = greedy_episodes(self.model, self.eval_env, self.n_eval_episodes)
        rewards = np.asarray(episodes.returns, dtype=float)
        self.evaluations.append((int(self.num_timesteps), rewards, np.asarray(episodes.lengths, dtype=int)))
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

    def _final_evaluations(self) -> dict[int, dict[str, list]] | None:
        if not self.final_eval_episodes:
            return None
        results: dict[int, dict[str, list]] = {}
        for episodes in self.final_eval_episodes:
            # fresh environments for each: a longer evaluation repeats the shorter one's first episodes
            env = evaluation_envs(self.eval_env_id, self.final_eval_episodes[0], self.final_eval_seed, self.eval_env_kwargs)
            final = greedy_episodes(self.model, env, episodes)
            env.close()
            results[episodes] = dict(returns=final.returns, lengths=final.lengths)
        return results

    def _on_training_end(self) -> None:
        if self.eval_env is not None and not self.written:
            self.eval_env.close()
        super()._on_training_end()

    def _whole(self) -> bool:
        finished = self.n_episodes is not None and self._episodes >= self.n_episodes
        return finished or self.model.num_timesteps >= self.total_steps

    def _write(self) -> None:
        final = self._final_evaluations()
        self.folder.mkdir(parents=True, exist_ok=True)
        if self.evaluations:
            timesteps, results, lengths = zip(*self.evaluations, strict=True)
            arrays = dict(timesteps=np.array(timesteps), results=np.stack(results), ep_lengths=np.stack(lengths))
            np.savez(self.folder / EVALUATIONS_FILE, **arrays)  # type: ignore[arg-type]
        if self.values:
            np.savez_compressed(self.folder / VALUES_FILE, values=np.stack(self.values).astype(np.float32))
        record = dict(
            records=self.records,
            episode_ends=[[steps, last_reward] for steps, last_reward in self.episodes],
            final_evaluations=None if final is None else {str(episodes): value for episodes, value in final.items()},
        )
        (self.folder / RECORD_FILE).write_text(json.dumps(record))


def read_record(folder: str | Path) -> dict[str, Any]:
    """
    What :class:`RunRecord` wrote in ``folder``.

    :return: ``records`` (one dict per row), ``episode_ends`` (per finished training episode: the step it ended at and
        its last reward), ``values`` (the value grids ``[n_rows, G, G]``, ``None`` without a grid), ``evaluations``
        (RL Zoo's ``evaluations.npz`` as a dict of arrays, ``None`` without evaluations) and ``final_evaluations``
        (per evaluation, its number of episodes: the episodes' ``returns`` and ``lengths``; ``None`` without any)
    :raises FileNotFoundError: If there is none (the run stopped before its end)
    """
    folder = Path(folder)
    path = folder / RECORD_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path}: the run stopped before its end (interrupted?), no record")
    record: dict[str, Any] = json.loads(path.read_text())
    final = record["final_evaluations"]
    record["final_evaluations"] = None if final is None else {int(episodes): value for episodes, value in final.items()}
    record["evaluations"] = None
    if (folder / EVALUATIONS_FILE).exists():
        with np.load(folder / EVALUATIONS_FILE) as data:
            record["evaluations"] = {key: data[key] for key in ("timesteps", "results", "ep_lengths")}
    record["values"] = None
    if (folder / VALUES_FILE).exists():
        with np.load(folder / VALUES_FILE) as data:
            record["values"] = data["values"]
    return record


def monitor_episodes(log_folder: str | Path, n_envs: int) -> pd.DataFrame:
    """
    The finished training episodes of a run from its monitor files (``RANK.monitor.csv``, SB3's ``Monitor``, which
    RL Zoo writes in the run's log folder, one per training environment).

    :param log_folder: The run's log folder (RL Zoo's ``LOG_FOLDER/ALGO/ENV_N``)
    :param n_envs: The number of training environments (stepped together, so an episode of environment ``i`` that
        ends at its ``k``-th step ends at the run's step ``k * n_envs``)
    :return: One row per episode, ordered as the run finished them (by step, then environment): ``steps`` (the
        step it ended at, of all training environments together), ``episode_length`` and ``episode_return`` (its
        unscaled return: ``Monitor`` wraps the environment inside the block's ``env_wrapper``)
    :raises FileNotFoundError: If an environment's monitor file is missing
    """
    frames = []
    for rank in range(n_envs):
        path = Path(log_folder) / f"{rank}.monitor.csv"
        if not path.exists():
            raise FileNotFoundError(f"{path}: no monitor file of training environment {rank}")
        monitor = pd.read_csv(path, skiprows=1)  # the first line is Monitor's JSON header
        lengths = monitor["l"].to_numpy(dtype=int)
        returns = monitor["r"].to_numpy(dtype=float)
        frames.append(
            pd.DataFrame(dict(steps=np.cumsum(lengths) * n_envs, rank=rank, episode_length=lengths, episode_return=returns))
        )
    episodes = pd.concat(frames, ignore_index=True).sort_values(["steps", "rank"], kind="stable")
    return episodes.drop(columns="rank").reset_index(drop=True)
