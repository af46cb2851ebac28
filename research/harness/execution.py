"""
One run of the thesis' evaluation protocol.

:func:`execute_run` trains on the Zoo block's environment (with its ``env_wrapper``, e.g. the training-only reward
scale) and, after every iteration of ``C = target_update_interval`` steps, scores the greedy policy on an unwrapped
evaluation environment (thesis section 4.2: 5 episodes, unscaled rewards summed per episode, averaged over the
episodes). It returns tidy rows, one per iteration. With :attr:`~research.harness.runner.RunSpec.n_episodes` it
trains until that many training episodes have finished instead (Mountain Car, Lunar Lander) and returns one row per
finished episode (its length and unscaled return, and the greedy score after it when ``n_eval_episodes > 0``); with
:attr:`~research.harness.runner.RunSpec.eval_every` it evaluates every that many environment steps instead (one
row per evaluation; several training environments allowed); with ``n_eval_episodes=0`` nothing is evaluated (time
per iteration only, thesis Fig. 4.11); with :attr:`~research.harness.runner.RunSpec.value_grid` it also records
``max_a Q(s, a)`` over a grid of Pendulum states (thesis Fig. 4.9). Every run also keeps its finished training
episodes (:func:`load_episodes`); with :attr:`~research.harness.runner.RunSpec.final_eval_episodes` the final
model is scored on new evaluation environments (:func:`load_final_evaluations`), with
:attr:`~research.harness.runner.RunSpec.save_model` it is saved (:func:`load_model`).

The evaluation runs inside training, at the step where the ``k``-th iteration ends: callbacks are called after the
environment step and before BDQN's merge at that step, so BDQN is scored with ``Q~ = Q^T + Q^R``, which is exactly
the ``Q^T`` after the merge ("score after iteration ``k``"); DQN is scored with its online network.
"""

import io
import json
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_bdqn.zoo_config import env_wrapper
from research.harness.runner import ROW_COLUMNS, RunSpec, algo_class, resolve_hyperparams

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


#: Columns of a run's training episodes (:func:`load_episodes`)
EPISODE_COLUMNS = ("steps", "episode_length", "episode_return", "last_reward")


class _Recorder(BaseCallback):
    """
    Record a row after every iteration of ``interval`` calls, after every ``eval_every`` environment steps when that
    is set, or after every finished training episode when ``n_episodes`` is set (then stop training after
    ``n_episodes``): the greedy score (after the step, before BDQN's merge at that step), times, episode statistics
    and, with a value grid, ``max_a Q`` on the grid. Every finished training episode is kept in :attr:`episodes`.
    """

    def __init__(
        self,
        interval: int,
        eval_env: VecEnv | None,
        n_eval_episodes: int,
        n_episodes: int | None = None,
        value_grid: int = 0,
        eval_every: int | None = None,
    ) -> None:
        super().__init__()
        self.interval = interval
        self.eval_env = eval_env
        self.n_eval_episodes = n_eval_episodes
        self.n_episodes = n_episodes
        self.eval_every = eval_every
        self.value_states = value_grid_states(value_grid)[2] if value_grid else None
        self.records: list[dict[str, Any]] = []
        # Per finished training episode: the step it ended at, its length, its unscaled return (Monitor's) and the
        # reward of its last step as the algorithm received it (e.g. Lunar Lander's +100 for coming to rest)
        self.episodes: list[tuple[int, int, float, float]] = []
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
        infos, rewards = self.locals.get("infos", []), self.locals.get("rewards")
        finished = []
        for index, info in enumerate(infos):
            if "episode" in info:
                finished.append(info["episode"])
                last_reward = float(rewards[index]) if rewards is not None else math.nan
                self.episodes.append(
                    (int(self.num_timesteps), int(info["episode"]["l"]), float(info["episode"]["r"]), last_reward)
                )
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


def _eval_env_kwargs(spec: RunSpec, block: Mapping[str, Any]) -> dict[str, Any] | None:
    return {**(block.get("env_kwargs") or {}), **spec.env_kwargs, **spec.eval_env_kwargs} or None


def make_eval_env(spec: RunSpec, block: Mapping[str, Any], n_envs: int, seed_offset: int) -> VecEnv:
    """
    Evaluation environments of a run: the plain environment (``eval_env_id`` if set; unscaled rewards, no
    ``env_wrapper``), ``n_envs`` copies stepped together, copy ``i`` seeded ``seed + seed_offset + i``.

    :param spec: The run
    :param block: Its Zoo block
    :param n_envs: Number of copies (one per episode of an evaluation)
    :param seed_offset: Offset of the seeds
    :return: The environments
    """
    return make_vec_env(
        spec.eval_env_id or spec.env_id, n_envs=n_envs, seed=spec.seed + seed_offset, env_kwargs=_eval_env_kwargs(spec, block)
    )


def make_envs(spec: RunSpec, block: Mapping[str, Any] | None = None) -> tuple[VecEnv, VecEnv | None]:
    """
    The training and evaluation environments of a run.

    :param spec: The run
    :param block: Its Zoo block (read when ``None``)
    :return: The training environment (``n_envs`` copies: the spec's, else the block's; the block's ``env_wrapper`` outside
        ``Monitor``, seeded ``seed``) and the evaluation environment (``None`` when ``n_eval_episodes == 0``):
        :func:`make_eval_env` with one copy per evaluation episode and the seed offset ``eval_seed_offset``, with
        ``eval_env_kwargs`` on top of ``env_kwargs``
    """
    if block is None:
        block = resolve_hyperparams(spec)[0]
    n_envs = spec.n_envs if spec.n_envs is not None else int(block.get("n_envs", 1))
    if n_envs != 1 and spec.eval_every is None:
        raise ValueError(
            f"the runner evaluates once per iteration or per episode on n_envs=1 only, the run has n_envs={n_envs} "
            "(set eval_every to evaluate every so many environment steps)"
        )
    if spec.eval_every is not None and spec.eval_every % n_envs:
        raise ValueError(f"eval_every must be a multiple of the run's n_envs={n_envs}, got {spec.eval_every}")
    env_kwargs = {**(block.get("env_kwargs") or {}), **spec.env_kwargs} or None
    train_env = make_vec_env(
        spec.env_id, n_envs=n_envs, seed=spec.seed, wrapper_class=env_wrapper(dict(block)), env_kwargs=env_kwargs
    )
    if spec.n_eval_episodes == 0:
        return train_env, None
    # Stepping the n_eval_episodes episodes together: the same protocol, n_eval_episodes times fewer predict calls
    return train_env, make_eval_env(spec, block, spec.n_eval_episodes, spec.eval_seed_offset)


class RunResult(NamedTuple):
    """What :func:`execute` returns for one run (``None`` where the spec asks for nothing of the kind)."""

    #: One row per iteration, evaluation or training episode (:func:`execute_run`)
    rows: pd.DataFrame
    #: ``[n_rows, G, G]``: the value grids (:func:`load_values`)
    values: np.ndarray | None
    #: The evaluations in the keys and shapes of RL Zoo's ``evaluations.npz``
    evaluations: dict[str, np.ndarray] | None
    #: The finished training episodes (columns :data:`EPISODE_COLUMNS`)
    episodes: pd.DataFrame
    #: Per final evaluation (its number of episodes): the episodes' unscaled ``returns`` and ``lengths``
    final_evaluations: dict[int, dict[str, list]] | None
    #: The final model as SB3's zip file
    model: bytes | None


def _final_evaluations(model: BaseAlgorithm, spec: RunSpec, block: Mapping[str, Any]) -> dict[int, dict[str, list]] | None:
    if not spec.final_eval_episodes:
        return None
    results: dict[int, dict[str, list]] = {}
    for episodes in spec.final_eval_episodes:
        # fresh environments for each: a longer evaluation repeats the shorter one's first episodes
        env = make_eval_env(spec, block, spec.final_eval_episodes[0], spec.final_eval_seed_offset)
        returns, lengths = evaluate_policy(
            model,  # type: ignore[arg-type]
            env,
            n_eval_episodes=episodes,
            deterministic=True,
            return_episode_rewards=True,
            warn=False,
        )
        env.close()
        results[episodes] = dict(returns=[float(r) for r in returns], lengths=[int(n) for n in lengths])  # type: ignore[union-attr]
    return results


def execute(spec: RunSpec) -> RunResult:
    """
    :func:`execute_run`, with everything else a run records (:class:`RunResult`): the value grids
    (:func:`load_values`), the evaluations in the keys and shapes of RL Zoo's ``evaluations.npz`` (``timesteps
    [n_evals]``, ``results`` and ``ep_lengths [n_evals, n_eval_episodes]``: the greedy episodes' unscaled returns and
    lengths; ``None`` with ``n_eval_episodes=0``), the training episodes, the final evaluations and the final model.
    """
    block, kwargs, _ = resolve_hyperparams(spec)
    interval = int(kwargs["target_update_interval"])
    train_env, eval_env = make_envs(spec, block)
    model = algo_class(spec.algo)(env=train_env, seed=spec.seed, verbose=0, **kwargs)
    callback = _Recorder(
        interval,
        eval_env,
        spec.n_eval_episodes,
        n_episodes=spec.n_episodes,
        value_grid=spec.value_grid,
        eval_every=spec.eval_every,
    )
    if spec.n_episodes is None and spec.eval_every is None:
        total_steps = spec.n_iterations * interval
    else:
        total_steps = int(spec.max_steps if spec.max_steps is not None else float(block["n_timesteps"]))
    model.learn(total_steps, callback=callback)
    train_env.close()
    if eval_env is not None:
        eval_env.close()
    final_evaluations = _final_evaluations(model, spec, block)
    model_bytes = None
    if spec.save_model:
        buffer = io.BytesIO()
        model.save(buffer)
        model_bytes = buffer.getvalue()

    net_arch = kwargs["policy_kwargs"].get("net_arch", [])
    rows = pd.DataFrame(callback.records, columns=[c for c in ROW_COLUMNS if c not in (*_META_COLUMNS, "iteration")])
    if spec.n_episodes is None and spec.eval_every is None:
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
    episodes = pd.DataFrame(callback.episodes, columns=list(EPISODE_COLUMNS))
    return RunResult(rows[list(ROW_COLUMNS)], values, evaluations, episodes, final_evaluations, model_bytes)


_META_COLUMNS = ("run_id", "algo", "variant", "env_id", "hidden", "C", "gradient_steps", "seed")


def execute_run(spec: RunSpec) -> pd.DataFrame:
    """
    Train one run and score the greedy policy after every iteration (thesis section 4.2), after every finished
    training episode with :attr:`~research.harness.runner.RunSpec.n_episodes`, or every so many environment
    steps with :attr:`~research.harness.runner.RunSpec.eval_every`.

    The training environment is the Zoo block's (``env_wrapper`` applied outside ``Monitor``, so the training-only
    reward scale never reaches the scores or ``episode_return``), the evaluation environments are the plain
    environment (unscaled rewards), one per evaluation episode, each running its first episode (e.g. 200 steps for
    the Pendulum).

    :param spec: The run
    :return: One row per iteration, evaluation or finished training episode (columns
        :data:`~research.harness.runner.ROW_COLUMNS`); ``iteration`` is the number of finished iterations;
        ``n_members`` is the number of members of BDQN's ``Q^T`` before the merge at that step (NaN for DQN);
        ``wall_time_s`` the time since training started, ``train_time_s`` the same without the evaluations,
        ``iteration_time_s`` the training time since the previous row (the time between target updates, thesis
        Fig. 4.11); ``episode`` the number of finished training episodes, ``episode_length`` and ``episode_return`` that
        episode's (NaN per iteration); ``q_max`` and ``q_min`` the extremes of ``max_a Q`` on the value grid (NaN
        without one)
    """
    return execute(spec).rows


def load_values(out: str | Path, spec: RunSpec) -> np.ndarray:
    """
    The value grids of a finished run with :attr:`~research.harness.runner.RunSpec.value_grid`
    (:func:`value_grid_states` gives the axes).

    :param out: The ``out`` directory of :func:`~research.harness.backends.run_specs`
    :param spec: The run
    :return: ``[n_rows, G, G]``: ``max_a Q`` after each recorded row (iteration), velocity along axis 1, angle
        along axis 2
    """
    with np.load(Path(out) / "runs" / f"{spec.run_id}.npz") as data:
        return data["values"]


def load_episodes(out: str | Path, spec: RunSpec) -> pd.DataFrame:
    """
    The finished training episodes of a finished run.

    :param out: The ``out`` directory of :func:`~research.harness.backends.run_specs`
    :param spec: The run
    :return: One row per episode (columns :data:`EPISODE_COLUMNS`): the step it ended at (of all training
        environments together), its length, its unscaled return and the reward of its last step as the algorithm
        received it (scaled by the block's ``env_wrapper``, if any)
    """
    with np.load(Path(out) / "runs" / f"{spec.run_id}.episodes.npz") as data:
        return pd.DataFrame({column: data[column] for column in EPISODE_COLUMNS})


def load_final_evaluations(out: str | Path, spec: RunSpec) -> dict[int, dict[str, np.ndarray]]:
    """
    The final evaluations of a finished run with :attr:`~research.harness.runner.RunSpec.final_eval_episodes`.

    :param out: The ``out`` directory of :func:`~research.harness.backends.run_specs`
    :param spec: The run
    :return: Per evaluation (its number of episodes): ``returns`` and ``lengths`` of its episodes ``[episodes]``
    """
    data = json.loads((Path(out) / "runs" / f"{spec.run_id}.final.json").read_text())
    return {int(episodes): {key: np.asarray(value) for key, value in result.items()} for episodes, result in data.items()}


def load_model(out: str | Path, spec: RunSpec, device: str = "cpu") -> BaseAlgorithm:
    """
    The final model of a finished run with :attr:`~research.harness.runner.RunSpec.save_model`.

    :param out: The ``out`` directory of :func:`~research.harness.backends.run_specs`
    :param spec: The run
    :param device: Device to load it on
    :return: The model (:class:`~sb3_bdqn.BDQN` or :class:`~sb3_bdqn.BaselineDQN`)
    """
    return algo_class(spec.algo).load(Path(out) / "runs" / f"{spec.run_id}.zip", device=device)
