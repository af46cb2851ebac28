"""
The classic suite's protocol as a callback of an RL Zoo train run (``sb3-bdqn train``), named by the run's
hyperparameter file (RL Zoo's ``callback`` entry, see :func:`research.harness.classic_suite.run`):

- the learning curve: the greedy policy every ``n_timesteps / curve_points`` steps over ``curve_episodes`` episodes of
  a separate environment (seeds from ``seed + curve_seed_offset``), with the last merge's fit at each point (BDQN);
- the compute of ``learn`` without those evaluations: wall time, the process's CPU time, gradient steps;
- at the end of training: the final greedy score over ``final_episodes`` episodes (seeds from
  ``seed + final_seed_offset``) and the value at the first state of each against its discounted return.

It writes the curve as RL Zoo's ``evaluations.npz`` (``timesteps``, ``results``, ``ep_lengths``) and the record as
``run.json`` in its folder; the model is RL Zoo's, in the run's log folder.
"""

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from research.harness.evaluation import GreedyEpisodes, evaluation_envs, greedy_episodes
from research.harness.whole_run import WholeRunRecord


class SuiteRecord(WholeRunRecord):
    """
    The classic suite's curve, compute and final score of one RL Zoo train run.

    :param folder: Where ``evaluations.npz`` and ``run.json`` go
    :param env_id: The environment of the evaluations
    :param seed: The run's seed
    :param n_timesteps: The run's environment steps
    :param curve_points: Evaluations over the run
    :param curve_episodes: Episodes of each evaluation
    :param curve_seed_offset: The first evaluation episode's seed, less ``seed``
    :param final_episodes: Episodes of the final score
    :param final_seed_offset: The first final episode's seed, less ``seed``
    :param record: What the record says first (arm, algorithm, env id, seed, hyperparameters)
    :param commit: The commit of the code that runs
    """

    def __init__(
        self,
        folder: str,
        env_id: str,
        seed: int,
        n_timesteps: int,
        curve_points: int,
        curve_episodes: int,
        curve_seed_offset: int,
        final_episodes: int,
        final_seed_offset: int,
        record: dict[str, Any],
        commit: str,
    ) -> None:
        super().__init__()
        self.folder = Path(folder)
        self.env_id = env_id
        self.seed = int(seed)
        self.n_timesteps = int(n_timesteps)
        self.every = self.n_timesteps // int(curve_points)
        self.curve_episodes = int(curve_episodes)
        self.curve_seed = self.seed + int(curve_seed_offset)
        self.final_episodes = int(final_episodes)
        self.final_seed = self.seed + int(final_seed_offset)
        self.record = dict(record)
        self.commit = commit
        self.curve: dict[str, list[Any]] = dict(timesteps=[], results=[], ep_lengths=[])
        self.fits: list[list[float] | None] = []  # at each curve point, the last merge's fit (relative error, RMS)
        self.eval_time = [0.0, 0.0]  # wall, CPU
        self.start = (0.0, 0.0)

    def _on_training_start(self) -> None:
        self.start = (time.perf_counter(), time.process_time())

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every < self.training_env.num_envs and self.num_timesteps >= self.every:
            start, start_cpu = time.perf_counter(), time.process_time()
            returns, lengths, _, _ = self._greedy(self.curve_episodes, self.curve_seed)
            self.curve["timesteps"].append(self.num_timesteps)
            self.curve["results"].append(returns)
            self.curve["ep_lengths"].append(lengths)
            fit = getattr(self.model, "last_fit", None)
            self.fits.append(None if fit is None else [round(float(value), 5) for value in fit])
            self.eval_time[0] += time.perf_counter() - start
            self.eval_time[1] += time.process_time() - start_cpu
        return True

    def _greedy(self, n_episodes: int, seed: int) -> GreedyEpisodes:
        """``n_episodes`` greedy episodes on as many new environments, seeded from ``seed`` (one episode each)."""
        env = evaluation_envs(self.env_id, n_episodes, seed)
        try:
            return greedy_episodes(self.model, env, n_episodes)
        finally:
            env.close()

    def _whole(self) -> bool:
        return self.model.num_timesteps >= self.n_timesteps

    def _write(self) -> None:
        wall = time.perf_counter() - self.start[0] - self.eval_time[0]
        cpu = time.process_time() - self.start[1] - self.eval_time[1]
        model = self.model
        returns, lengths, discounted, predicted = self._greedy(self.final_episodes, self.final_seed)
        self.folder.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {key: np.asarray(value) for key, value in self.curve.items()}
        np.savez(self.folder / "evaluations.npz", **arrays)
        record = dict(
            self.record,
            env_steps=int(model.num_timesteps),
            gradient_steps=int(model._n_updates),  # type: ignore[attr-defined]
            train_wall_s=round(wall, 2),
            train_cpu_s=round(cpu, 2),
            n_members=int(getattr(model, "n_members", 0)),
            final_mean=float(np.mean(returns)),
            final_std=float(np.std(returns)),
            final_returns=[round(value, 2) for value in returns],
            final_lengths=lengths,
            # BDQN: the last merge's fit at each curve point (``model.last_fit``), None before the first merge and for DQN
            curve_fit=self.fits,
            # value accuracy on the first state of each final episode: max_a Q(s_0, a) and the discounted return
            start_value_predicted=float(np.mean(predicted)),
            start_value_returned=float(np.mean(discounted)),
            commit=self.commit,
            date=time.strftime("%Y-%m-%d"),
        )
        (self.folder / "run.json").write_text(json.dumps(record, indent=1))
