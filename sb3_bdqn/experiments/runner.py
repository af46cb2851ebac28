"""
A small experiment runner for the thesis' evaluation protocol.

- :class:`RunSpec` names one training run: the algorithm's Zoo key (``"bdqn"`` or ``"dqn_baseline"``), the
  environment, hyperparameter overrides of the Zoo block, the seed, the number of boosting iterations and the
  evaluation settings. Its :attr:`RunSpec.run_id` is derived from all of these (not from the ``variant`` label),
  so the same run requested by two parts of a study runs once.
- :func:`execute_run` trains on the Zoo block's environment (with its ``env_wrapper``, e.g. the training-only reward
  scale) and, after every iteration of ``C = target_update_interval`` steps, scores the greedy policy on an
  unwrapped evaluation environment (thesis section 4.2: 5 episodes, unscaled rewards summed per episode, averaged
  over the episodes). It returns tidy rows, one per iteration. With :attr:`RunSpec.n_episodes` it trains until that
  many training episodes have finished instead (Mountain Car, Lunar Lander) and returns one row per finished
  episode (its length and unscaled return, and the greedy score after it when ``n_eval_episodes > 0``); with
  ``n_eval_episodes=0`` nothing is evaluated (time per iteration only, thesis Fig. 4.11); with
  :attr:`RunSpec.value_grid` it also records ``max_a Q(s, a)`` over a grid of Pendulum states (thesis Fig. 4.9).
- :func:`run_specs` executes many specs in local worker processes (one torch thread each) or as Ray tasks
  (``backend="ray"``) with a progress bar, writes one CSV per finished run under ``<out>/runs/`` plus a combined
  CSV, and skips runs already finished there.
- :func:`run_metrics`, :func:`aggregate` and :func:`bootstrap_ci` reduce the rows to per-run metrics and to means
  over seeds with percentile-bootstrap 95% confidence intervals (:func:`scipy.stats.bootstrap`);
  :func:`plot_learning_curves` and :func:`plot_heatmaps` draw them.

The evaluation runs inside training, at the step where the ``k``-th iteration ends: callbacks are called after the
environment step and before BDQN's merge at that step, so BDQN is scored with ``Q~ = Q^T + Q^R``, which is exactly
the ``Q^T`` after the merge ("score after iteration ``k``"); DQN is scored with its online network.
"""

import hashlib
import inspect
import json
import math
import multiprocessing
import platform
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecEnv

from sb3_bdqn.common.io import atomic_write
from sb3_bdqn.envs import PENDULUM_SWING_UP_ID
from sb3_bdqn.zoo_config import env_wrapper, hyperparams_dir, load_hyperparams, model_kwargs, schedules

#: Zoo keys of the algorithms the runner knows
ALGOS = ("bdqn", "dqn_baseline")

#: Columns of the tidy rows, one row per run and iteration
ROW_COLUMNS = (
    "run_id",
    "algo",
    "variant",
    "env_id",
    "hidden",
    "C",
    "gradient_steps",
    "seed",
    "iteration",
    "steps",
    "score",
    "score_std",
    "score_min",
    "score_max",
    "n_members",
    "exploration_rate",
    "wall_time_s",
    "train_time_s",
    "iteration_time_s",
    "episode",
    "episode_length",
    "episode_return",
    "q_max",
    "q_min",
)

#: Backends of :func:`run_specs`
BACKENDS = ("local", "ray")

#: Angle and angular velocity ranges of the value-function grid (Pendulum, thesis Fig. 4.9)
VALUE_GRID_RANGES = ((-math.pi, math.pi), (-8.0, 8.0))

# Keys of a Zoo block that are not constructor arguments but stay meaningful for a derived block
_ZOO_EXPERIMENT_KEYS = ("n_timesteps", "n_envs", "env_wrapper", "env_kwargs", "policy")


@dataclass(frozen=True)
class RunSpec:
    """
    One training run.

    :param algo: Zoo key of the algorithm: ``"bdqn"`` (:class:`~sb3_bdqn.BDQN`, ``hyperparams/bdqn.yml``) or
        ``"dqn_baseline"`` (:class:`~sb3_bdqn.BaselineDQN`, ``hyperparams/dqn_baseline.yml``)
    :param seed: Seed of the model and the training environment; the evaluation environment gets
        ``seed + eval_seed_offset``
    :param hidden: Number of neurons of the one hidden layer (``net_arch=[hidden]``); ``None`` keeps the block's
    :param overrides: Constructor arguments that replace the Zoo block's (JSON values only, so that the run id is
        stable); ``policy_kwargs`` is merged into the block's ``policy_kwargs``
    :param variant: A label for tables and plots; not part of :attr:`run_id`
    :param env_id: Environment id (its Zoo block is read)
    :param n_iterations: Number of iterations of ``C = target_update_interval`` environment steps
    :param n_eval_episodes: Greedy episodes per evaluation (thesis: 5); 0 evaluates nothing (score NaN)
    :param eval_seed_offset: Offset of the evaluation environment's seed
    :param n_episodes: Train until this many training episodes have finished (at most ``max_steps`` steps) and
        record one row per finished episode, instead of ``n_iterations`` iterations with one row per iteration
    :param max_steps: Step budget with ``n_episodes``; ``None``: the Zoo block's ``n_timesteps``
    :param env_kwargs: Keyword arguments of ``gym.make`` for the training and evaluation environments, on top of the
        block's ``env_kwargs`` (e.g. ``max_episode_steps`` for a short smoke run)
    :param eval_env_id: Environment of the evaluation (e.g. Lunar Lander's 500-step variant); ``None``: ``env_id``
    :param value_grid: With ``G > 0`` (Pendulum only), ``max_a Q(s, a)`` of the network that acts greedily (BDQN's
        ``Q~``, DQN's online network) on a ``G x G`` grid of angle and angular velocity (:data:`VALUE_GRID_RANGES`)
        at every evaluation point, saved in ``runs/<run_id>.npz`` (:func:`load_values`)
    """

    algo: str
    seed: int = 0
    hidden: int | None = None
    overrides: Mapping[str, Any] = field(default_factory=dict)
    variant: str = ""
    env_id: str = PENDULUM_SWING_UP_ID
    n_iterations: int = 30
    n_eval_episodes: int = 5
    eval_seed_offset: int = 10_000
    n_episodes: int | None = None
    max_steps: int | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    eval_env_id: str | None = None
    value_grid: int = 0

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.hidden is not None and (not isinstance(self.hidden, int) or self.hidden <= 0):
            raise ValueError(f"hidden must be a positive integer or None, got {self.hidden!r}")
        if not isinstance(self.n_iterations, int) or self.n_iterations <= 0:
            raise ValueError(f"n_iterations must be a positive integer, got {self.n_iterations!r}")
        if not isinstance(self.n_eval_episodes, int) or self.n_eval_episodes < 0:
            raise ValueError(f"n_eval_episodes must be a non-negative integer, got {self.n_eval_episodes!r}")
        for name in ("n_episodes", "max_steps"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value <= 0):
                raise ValueError(f"{name} must be a positive integer or None, got {value!r}")
        if self.max_steps is not None and self.n_episodes is None:
            raise ValueError("max_steps bounds a run of n_episodes episodes; set n_episodes too")
        if not isinstance(self.value_grid, int) or self.value_grid < 0:
            raise ValueError(f"value_grid must be a non-negative integer, got {self.value_grid!r}")
        if self.value_grid and self.env_id != PENDULUM_SWING_UP_ID:
            raise ValueError(f"value_grid is defined for {PENDULUM_SWING_UP_ID} only, not {self.env_id!r}")
        try:
            json.dumps(dict(self.overrides), sort_keys=True)
            json.dumps(dict(self.env_kwargs), sort_keys=True)
        except TypeError as error:
            raise ValueError(
                f"overrides and env_kwargs must hold JSON values only (numbers, strings, None, lists, dicts): {error}"
            ) from None

    def identity(self) -> dict[str, Any]:
        """
        The fields that define the run (all but ``variant``), as JSON values. Fields added after the first release of
        the runner appear only where they differ from their defaults, so that earlier run ids stay valid.
        """
        data = asdict(self)
        data.pop("variant")
        data["overrides"] = dict(self.overrides)
        data["env_kwargs"] = dict(self.env_kwargs)
        for name, default in _LATER_FIELDS.items():
            if data[name] == default:
                data.pop(name)
        return data

    @property
    def run_id(self) -> str:
        """A stable, readable id: algorithm, hidden size, seed and a digest of :meth:`identity`."""
        digest = hashlib.blake2b(json.dumps(self.identity(), sort_keys=True).encode(), digest_size=5).hexdigest()
        hidden = f"h{self.hidden}" if self.hidden is not None else "hblock"
        return f"{self.algo}-{hidden}-s{self.seed}-{digest}"

    def __hash__(self) -> int:
        return hash(self.run_id)


# Fields of RunSpec left out of its identity at these values (run ids from before they existed stay the same)
_LATER_FIELDS: dict[str, Any] = dict(n_episodes=None, max_steps=None, env_kwargs={}, eval_env_id=None, value_grid=0)


def _algo_class(algo: str) -> type[BaseAlgorithm]:
    from sb3_bdqn import BDQN, BaselineDQN

    classes: dict[str, type[BaseAlgorithm]] = {"bdqn": BDQN, "dqn_baseline": BaselineDQN}
    return classes[algo]


def _derived_dqn_block(env_id: str) -> dict[str, Any]:
    """A BaselineDQN block made of the BDQN block's settings that BaselineDQN shares (thesis Table 4.1)."""
    from sb3_bdqn import BaselineDQN
    from stable_baselines3.dqn.policies import DQNPolicy

    block = load_hyperparams("bdqn", env_id)
    accepted = set(inspect.signature(BaselineDQN.__init__).parameters) | set(_ZOO_EXPERIMENT_KEYS)
    derived = {key: value for key, value in block.items() if key in accepted}
    policy_kwargs = model_kwargs(block).get("policy_kwargs")
    if policy_kwargs:
        policy_accepted = set(inspect.signature(DQNPolicy.__init__).parameters)
        derived["policy_kwargs"] = {key: value for key, value in policy_kwargs.items() if key in policy_accepted}
    return derived


def load_block(algo: str, env_id: str) -> tuple[dict[str, Any], str]:
    """
    The Zoo block of an algorithm and environment.

    For ``"dqn_baseline"`` without a block for ``env_id`` in ``hyperparams/dqn_baseline.yml`` (or without that file),
    the block is derived from ``hyperparams/bdqn.yml``: the settings BaselineDQN shares with BDQN (thesis Table 4.1).

    :param algo: Zoo key, one of :data:`ALGOS`
    :param env_id: Environment id
    :return: The block (as written, strings not evaluated) and where it came from
    """
    try:
        return load_hyperparams(algo, env_id), f"{algo}.yml"
    except (FileNotFoundError, KeyError):
        if algo != "dqn_baseline":
            raise
    return _derived_dqn_block(env_id), "bdqn.yml (settings shared with BaselineDQN)"


def _import_object(path: str) -> Any:
    """``"package.module.Name"`` -> the object (a JSON-able way to name a class in :attr:`RunSpec.overrides`)."""
    import importlib

    module_name, _, name = path.rpartition(".")
    if not module_name:
        raise ValueError(f"expected a dotted path like 'sb3_bdqn.PrioritizedReplayBuffer', got {path!r}")
    return getattr(importlib.import_module(module_name), name)


def resolve_hyperparams(spec: RunSpec) -> tuple[dict[str, Any], dict[str, Any], str]:
    """
    The settings of a run: its Zoo block with the spec's overrides applied.

    ``replay_buffer_class``, and ``activation_fn`` in ``policy_kwargs``, may be given as a dotted import path, e.g.
    ``"sb3_bdqn.PrioritizedReplayBuffer"`` or ``"torch.nn.Tanh"``; ``learning_rate`` as RL Zoo's ``"lin_<value>"``.

    :param spec: The run
    :return: The block, the constructor keyword arguments (``policy`` included, ``policy_kwargs`` evaluated) and
        the source of the block
    """
    block, source = load_block(spec.algo, spec.env_id)
    kwargs = model_kwargs(block)
    policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
    for key, value in spec.overrides.items():
        if key == "policy_kwargs":
            policy_kwargs.update(value)
        elif key in ("n_timesteps", "env_wrapper", "n_envs", "env_kwargs"):
            raise ValueError(f"override {key!r} is set by the runner or the Zoo block, not by a RunSpec")
        elif key == "replay_buffer_class" and isinstance(value, str):
            kwargs[key] = _import_object(value)
        else:
            kwargs[key] = tuple(value) if key == "train_freq" and isinstance(value, list) else value
    if spec.hidden is not None:
        policy_kwargs["net_arch"] = [spec.hidden]
    if isinstance(policy_kwargs.get("activation_fn"), str):
        policy_kwargs["activation_fn"] = _import_object(policy_kwargs["activation_fn"])
    kwargs["policy_kwargs"] = policy_kwargs
    return block, schedules(kwargs), source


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
        episode_rewards, _ = evaluate_policy(
            self.model,  # type: ignore[arg-type]
            self.eval_env,
            n_eval_episodes=self.n_eval_episodes,
            deterministic=True,
            return_episode_rewards=True,
            warn=False,
        )
        rewards = np.asarray(episode_rewards, dtype=float)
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


def _execute(spec: RunSpec) -> tuple[pd.DataFrame, np.ndarray | None]:
    block, kwargs, _ = resolve_hyperparams(spec)
    interval = int(kwargs["target_update_interval"])
    train_env, eval_env = make_envs(spec, block)
    model = _algo_class(spec.algo)(env=train_env, seed=spec.seed, verbose=0, **kwargs)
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
    return rows[list(ROW_COLUMNS)], values


_META_COLUMNS = ("run_id", "algo", "variant", "env_id", "hidden", "C", "gradient_steps", "seed")


def execute_run(spec: RunSpec) -> pd.DataFrame:
    """
    Train one run and score the greedy policy after every iteration (thesis section 4.2), or after every finished
    training episode with :attr:`RunSpec.n_episodes`.

    The training environment is the Zoo block's (``env_wrapper`` applied outside ``Monitor``, so the training-only
    reward scale never reaches the scores or ``episode_return``), the evaluation environments are the plain
    environment (unscaled rewards), one per evaluation episode, each running its first episode (e.g. 200 steps for
    the Pendulum).

    :param spec: The run
    :return: One row per iteration, or per finished training episode (columns :data:`ROW_COLUMNS`); ``iteration``
        is the number of finished iterations; ``n_members`` is the number of members of BDQN's ``Q^T`` before the
        merge at that step (NaN for DQN); ``wall_time_s`` the time since training started, ``train_time_s`` the
        same without the evaluations, ``iteration_time_s`` the training time since the previous row (the time
        between target updates, thesis Fig. 4.11); ``episode`` the number of finished training episodes,
        ``episode_length`` and ``episode_return`` that episode's (NaN per iteration); ``q_max`` and ``q_min`` the
        extremes of ``max_a Q`` on the value grid (NaN without one)
    """
    return _execute(spec)[0]


def load_values(out: str | Path, spec: RunSpec) -> np.ndarray:
    """
    The value grids of a finished run with :attr:`RunSpec.value_grid` (:func:`value_grid_states` gives the axes).

    :param out: The ``out`` directory of :func:`run_specs`
    :param spec: The run
    :return: ``[n_rows, G, G]``: ``max_a Q`` after each recorded row (iteration), velocity along axis 1, angle
        along axis 2
    """
    with np.load(Path(out) / "runs" / f"{spec.run_id}.npz") as data:
        return data["values"]


def _canonical(value: Any) -> Any:
    """A JSON-able, order-independent form of settings (dict keys sorted, other objects by ``repr``)."""
    if isinstance(value, Mapping):
        return {str(key): _canonical(value[key]) for key in sorted(value, key=str)}
    if isinstance(value, (list, tuple)):
        return [_canonical(item) for item in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


def settings_digest(spec: RunSpec) -> str:
    """
    A digest of the settings a run resolves to (Zoo block with overrides, environment wrapper): a finished run is
    only reused while its settings are unchanged, e.g. not after the Zoo file changed.

    :param spec: The run
    :return: Hex digest
    """
    block, kwargs, _ = resolve_hyperparams(spec)
    settings = dict(kwargs=kwargs, env_wrapper=block.get("env_wrapper"), env_kwargs=block.get("env_kwargs"))
    return hashlib.blake2b(json.dumps(_canonical(settings), sort_keys=True).encode(), digest_size=8).hexdigest()


def _is_finished(spec: RunSpec, runs_dir: Path) -> bool:
    """Whether ``runs_dir`` holds this run, finished with the current settings."""
    csv_path, json_path = runs_dir / f"{spec.run_id}.csv", runs_dir / f"{spec.run_id}.json"
    if not (csv_path.exists() and json_path.exists()):
        return False
    stored = json.loads(json_path.read_text()).get("settings_digest")
    if stored != settings_digest(spec):
        warnings.warn(f"run {spec.run_id}: its settings changed since it ran (Zoo file edited?), running it again")
        return False
    return True


def _init_worker() -> None:
    import torch as th

    th.set_num_threads(1)


def _run_worker(spec: RunSpec) -> tuple[pd.DataFrame, dict[str, Any], np.ndarray | None]:
    """Worker (a local process or a Ray task): execute a run; the caller writes its files."""
    _init_worker()
    start = time.perf_counter()
    rows, values = _execute(spec)
    _, kwargs, source = resolve_hyperparams(spec)
    meta = dict(
        spec=spec.identity(),
        variant=spec.variant,
        run_id=spec.run_id,
        hyperparams_source=source,
        settings_digest=settings_digest(spec),
        hyperparams_dir=str(hyperparams_dir()),
        constructor_kwargs={key: repr(value) for key, value in kwargs.items()},
        total_wall_time_s=time.perf_counter() - start,
        host=platform.node(),
    )
    return rows, meta, values


def _save_run(spec: RunSpec, runs_dir: Path, result: tuple[pd.DataFrame, dict[str, Any], np.ndarray | None]) -> None:
    """Write a run's value grids and metadata, then (last, marking it finished) its CSV."""
    rows, meta, values = result
    if values is not None:
        atomic_write(runs_dir / f"{spec.run_id}.npz", "npz", lambda file: np.savez_compressed(file, values=values))
    atomic_write(runs_dir / f"{spec.run_id}.json", "json", lambda file: file.write(json.dumps(meta, indent=2).encode()))
    atomic_write(runs_dir / f"{spec.run_id}.csv", "csv", lambda file: file.write(rows.to_csv(index=False).encode()))


_Outcome = tuple[RunSpec, tuple[pd.DataFrame, dict[str, Any], np.ndarray | None] | None, BaseException | None]


def _local_results(todo: Sequence[RunSpec], jobs: int) -> Iterator[_Outcome]:
    """
    Execute runs in ``jobs`` spawned local processes, yielding each as it finishes; with ``jobs=1``, one after the
    other in this process (no start-up cost; this process's torch then uses one thread).
    """
    if jobs <= 1:
        for spec in todo:
            try:
                yield spec, _run_worker(spec), None
            except Exception as error:
                yield spec, None, error
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=context, initializer=_init_worker) as executor:
        futures: dict[Future, RunSpec] = {executor.submit(_run_worker, spec): spec for spec in todo}
        for future in as_completed(futures):
            failure = future.exception()
            yield futures[future], None if failure is not None else future.result(), failure


def _ray_results(todo: Sequence[RunSpec], address: str | None) -> Iterator[_Outcome]:
    """
    Execute runs as Ray tasks (one CPU each), yielding each as it finishes. Connects to ``address`` unless Ray is
    initialised already; without an address, a local Ray instance is started (``ray.init()``).
    """
    try:
        import ray
    except ImportError as error:
        raise ImportError("backend='ray' needs Ray: pip install 'sb3-bdqn[ray]'") from error
    if not ray.is_initialized():
        if address is None:
            ray.init(include_dashboard=False)
        else:
            ray.init(address=address)
    task = ray.remote(num_cpus=1, max_retries=0)(_run_worker)
    pending = {task.remote(spec): spec for spec in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            spec = pending.pop(ref)
            try:
                yield spec, ray.get(ref), None
            except Exception as error:
                yield spec, None, error


def run_specs(
    specs: Iterable[RunSpec],
    out: str | Path,
    jobs: int = 2,
    progress: bool = True,
    combined_csv: str | None = "results.csv",
    backend: str = "local",
    address: str | None = None,
    runs_dir: str | Path | None = None,
) -> pd.DataFrame:
    """
    Execute runs in parallel (local processes or Ray tasks); runs already finished in ``runs_dir`` are read, not
    rerun.

    :param specs: The runs; specs with equal :attr:`RunSpec.run_id` run once (each keeps its own ``variant`` label
        in the returned rows)
    :param out: Output directory of the combined CSV (and, by default, of ``runs/``)
    :param jobs: Number of local worker processes (each uses one torch thread; 1: runs one after the other in this
        process); Ray schedules by its own resources
    :param progress: Show a tqdm progress bar over the runs
    :param combined_csv: File name under ``out`` for the rows of all ``specs``, ``None`` for none
    :param backend: ``"local"`` (a process pool) or ``"ray"`` (Ray tasks, :func:`ray.remote`; needs the ``ray``
        extra). Either way the caller's process writes the files, so Ray workers need no shared file system
    :param address: Ray cluster address for ``backend="ray"`` (``None``: an initialised Ray, else a local one)
    :param runs_dir: Where the per-run files live (default ``<out>/runs``): ``<run_id>.csv`` (rows),
        ``<run_id>.json`` (settings, wall time), ``<run_id>.npz`` (value grids, if any) per finished run,
        ``<run_id>.error`` for a failed one. A run found there is reused while its settings are those the spec
        resolves to now (:func:`settings_digest`), else it runs again
    :return: The rows of all ``specs`` (columns :data:`ROW_COLUMNS`)
    :raises RuntimeError: If a run failed (after all others finished; its traceback is in its ``.error`` file)
    """
    from tqdm.auto import tqdm

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    specs = list(specs)
    out = Path(out)
    runs_dir = Path(runs_dir) if runs_dir is not None else out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    unique: dict[str, RunSpec] = {}
    for spec in specs:
        unique.setdefault(spec.run_id, spec)
    todo = [spec for spec in unique.values() if not _is_finished(spec, runs_dir)]
    failures: dict[str, str] = {}
    if todo:
        results = _local_results(todo, jobs) if backend == "local" else _ray_results(todo, address)
        done_before = len(unique) - len(todo)
        with tqdm(total=len(todo), desc=f"runs ({done_before} done before)", disable=not progress, unit="run") as bar:
            for spec, result, error in results:
                if error is not None or result is None:
                    message = "".join(traceback.format_exception(error)) if error is not None else "no result"
                    (runs_dir / f"{spec.run_id}.error").write_text(message)
                    failures[spec.run_id] = repr(error)
                else:
                    _save_run(spec, runs_dir, result)
                bar.update()
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed (tracebacks in {runs_dir}/<run_id>.error): {failures}")

    cache: dict[str, pd.DataFrame] = {}
    frames = []
    for spec in specs:
        if spec.run_id not in cache:
            cache[spec.run_id] = pd.read_csv(runs_dir / f"{spec.run_id}.csv").reindex(columns=list(ROW_COLUMNS))
        frames.append(cache[spec.run_id].assign(variant=spec.variant))
    rows = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=list(ROW_COLUMNS))
    rows = rows.drop_duplicates(subset=["run_id", "variant", "iteration", "episode"], ignore_index=True)
    if combined_csv is not None:
        atomic_write(out / combined_csv, "csv", lambda file: file.write(rows.to_csv(index=False).encode()))
    return rows


def _percentile_interval(
    samples: Sequence[np.ndarray],
    statistic: Callable[..., Any],
    confidence_level: float,
    n_resamples: int,
    seed: int,
) -> tuple[float, float]:
    result = stats.bootstrap(
        tuple(samples),
        statistic,
        n_resamples=n_resamples,
        vectorized=True,
        paired=False,
        axis=-1,
        confidence_level=confidence_level,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def _mean(sample: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(sample, axis=axis)


def _mean_difference(a: np.ndarray, b: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    confidence_level: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """
    The mean of ``values`` and a percentile-bootstrap confidence interval for it (:func:`scipy.stats.bootstrap`;
    a fixed ``seed`` makes tables reproducible, and the result does not depend on the order of ``values``).

    :param values: Samples, e.g. one score per seed (NaNs are dropped)
    :param confidence_level: Coverage of the interval
    :param n_resamples: Number of bootstrap resamples
    :param seed: Seed of the resampling
    :return: ``(mean, low, high)``; the bounds are NaN with fewer than two values
    """
    data = np.asarray(values, dtype=float)
    # sorted: the interval does not depend on the order of the values
    data = np.sort(data[~np.isnan(data)])
    if data.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(data.mean())
    if data.size < 2:
        return mean, math.nan, math.nan
    if np.all(data == data[0]):
        return mean, mean, mean
    low, high = _percentile_interval((data,), _mean, confidence_level, n_resamples, seed)
    return mean, low, high


def bootstrap_difference_ci(
    values_a: Sequence[float] | np.ndarray,
    values_b: Sequence[float] | np.ndarray,
    confidence_level: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float, float]:
    """
    ``mean(a) - mean(b)`` for independent samples (e.g. two algorithms' scores over their seeds) and a
    percentile-bootstrap confidence interval for it (each sample resampled on its own, :func:`scipy.stats.bootstrap`
    with ``paired=False``).

    :param values_a: First sample (NaNs are dropped)
    :param values_b: Second sample (NaNs are dropped)
    :param confidence_level: Coverage of the interval
    :param n_resamples: Number of bootstrap resamples
    :param seed: Seed of the resampling
    :return: ``(difference, low, high)``; the bounds are NaN unless both samples have two values or more
    """
    a = np.sort(np.asarray(values_a, dtype=float))
    b = np.sort(np.asarray(values_b, dtype=float))
    a, b = a[~np.isnan(a)], b[~np.isnan(b)]
    if a.size == 0 or b.size == 0:
        return math.nan, math.nan, math.nan
    difference = float(a.mean() - b.mean())
    if a.size < 2 or b.size < 2:
        return difference, math.nan, math.nan
    if np.all(a == a[0]) and np.all(b == b[0]):
        return difference, difference, difference
    low, high = _percentile_interval((a, b), _mean_difference, confidence_level, n_resamples, seed)
    return difference, low, high


def run_metrics(rows: pd.DataFrame, late: tuple[int, int] = (20, 30)) -> pd.DataFrame:
    """
    One row per run (and variant label): the score after the last iteration (``final``), the mean over iterations
    ``late[0]..late[1]`` inclusive (``late_mean``), the best score and the run's wall time.

    :param rows: Tidy rows from :func:`run_specs` or :func:`execute_run`
    :param late: First and last iteration of the late window
    :return: Per-run metrics
    """
    keys = ["run_id", "algo", "variant", "env_id", "hidden", "C", "gradient_steps", "seed"]
    records = []
    for key, group in rows.groupby(keys, sort=False):
        group = group.sort_values("iteration")
        window = group[(group["iteration"] >= late[0]) & (group["iteration"] <= late[1])]
        records.append(
            dict(
                zip(keys, key, strict=True),
                n_iterations=int(group["iteration"].max()),
                final=float(group["score"].iloc[-1]),
                late_mean=float(window["score"].mean()) if len(window) else math.nan,
                best=float(group["score"].max()),
                wall_time_s=float(group["wall_time_s"].iloc[-1]),
            )
        )
    return pd.DataFrame(records)


def aggregate(
    table: pd.DataFrame,
    by: Sequence[str],
    metrics: Sequence[str],
    confidence_level: float = 0.95,
    n_resamples: int = 10_000,
    seed: int = 0,
) -> pd.DataFrame:
    """
    Means over seeds with bootstrap confidence intervals (:func:`bootstrap_ci`).

    :param table: e.g. :func:`run_metrics` (one row per run) or the tidy rows (one per run and iteration)
    :param by: Columns to group by (e.g. ``["variant", "hidden"]``)
    :param metrics: Columns to aggregate; each gives ``<metric>_mean``, ``<metric>_low`` and ``<metric>_high``
    :param confidence_level: Coverage of the intervals
    :param n_resamples: Bootstrap resamples
    :param seed: Seed of the resampling
    :return: One row per group, with ``n`` (the number of rows in the group)
    """
    records = []
    for key, group in table.groupby(list(by), sort=True):
        key = key if isinstance(key, tuple) else (key,)
        record: dict[str, Any] = dict(zip(by, key, strict=True), n=len(group))
        for metric in metrics:
            mean, low, high = bootstrap_ci(group[metric].to_numpy(), confidence_level, n_resamples, seed)
            record.update({f"{metric}_mean": mean, f"{metric}_low": low, f"{metric}_high": high})
        records.append(record)
    return pd.DataFrame(records)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_learning_curves(
    rows: pd.DataFrame,
    path: str | Path,
    labels: Sequence[str],
    hidden_sizes: Sequence[int],
    title: str = "",
    reference: float | None = None,
) -> None:
    """
    Mean score over seeds after each iteration, with a bootstrap 95% band, one panel per hidden size.

    :param rows: Tidy rows (with a ``variant`` label per run)
    :param path: PNG file to write
    :param labels: Variant labels to draw, in this order
    :param hidden_sizes: One panel per hidden size
    :param title: Figure title
    :param reference: A score to mark with a dashed line (e.g. the thesis' peak)
    """
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(hidden_sizes), figsize=(6.0 * len(hidden_sizes), 4.4), dpi=110, squeeze=False)
    colors = plt.get_cmap("tab10")
    for ax, hidden in zip(axes[0], hidden_sizes, strict=True):
        for index, label in enumerate(labels):
            subset = rows[(rows["variant"] == label) & (rows["hidden"] == hidden)]
            if subset.empty:
                continue
            curve = aggregate(subset, ["iteration"], ["score"], n_resamples=2000)
            style = "--" if "dqn" in label.lower() else "-"
            color = colors(index % 10)
            ax.plot(curve["iteration"], curve["score_mean"], style, color=color, label=label, linewidth=1.4)
            ax.fill_between(curve["iteration"], curve["score_low"], curve["score_high"], color=color, alpha=0.12)
        if reference is not None:
            ax.axhline(reference, color="grey", linestyle=":", linewidth=1)
        ax.set_title(f"hidden {hidden}")
        ax.set_xlabel("iteration (C steps each)")
        ax.set_ylabel("greedy score (mean over seeds, 95% CI)")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def heatmap_matrix(rows: pd.DataFrame, hidden_sizes: Sequence[int], n_iterations: int, row: str = "hidden") -> np.ndarray:
    """
    Mean score over seeds per hidden size (rows) and iteration (columns); NaN where no run exists.

    :param rows: Tidy rows of one algorithm or variant
    :param hidden_sizes: Row order (values of the ``row`` column)
    :param n_iterations: Number of columns (iterations ``1..n_iterations``)
    :param row: Column of the rows, e.g. ``"C"`` for thesis Fig. 4.4
    :return: ``[len(hidden_sizes), n_iterations]``
    """
    means = rows.groupby([row, "iteration"])["score"].mean()
    matrix = np.full((len(hidden_sizes), n_iterations), math.nan)
    for i, hidden in enumerate(hidden_sizes):
        for k in range(1, n_iterations + 1):
            if (hidden, k) in means.index:
                matrix[i, k - 1] = means.loc[(hidden, k)]
    return matrix


def plot_heatmaps(
    rows_a: pd.DataFrame,
    rows_b: pd.DataFrame,
    path: str | Path,
    names: tuple[str, str],
    hidden_sizes: Sequence[int],
    n_iterations: int,
    title: str = "",
    row: str = "hidden",
    row_label: str = "hidden neurons",
) -> np.ndarray:
    """
    The thesis' Fig. 4.3 layout: mean score over seeds per hidden size and iteration for ``a``, for ``b`` and their
    difference ``a - b`` (Fig. 4.4 with ``row="C"``).

    :param rows_a: Tidy rows of the first algorithm
    :param rows_b: Tidy rows of the second algorithm
    :param path: PNG file to write
    :param names: Display names of ``a`` and ``b``
    :param hidden_sizes: Hidden sizes (rows)
    :param n_iterations: Iterations (columns)
    :param title: Figure title
    :param row: Column of the rows (``hidden_sizes`` are its values)
    :param row_label: Label of the vertical axis
    :return: The difference matrix
    """
    plt = _pyplot()
    matrix_a = heatmap_matrix(rows_a, hidden_sizes, n_iterations, row)
    matrix_b = heatmap_matrix(rows_b, hidden_sizes, n_iterations, row)
    difference = matrix_a - matrix_b
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.4), dpi=110)
    low = float(np.nanmin([np.nanmin(matrix_a), np.nanmin(matrix_b)]))
    limit = float(np.nanmax(np.abs(difference))) if np.isfinite(difference).any() else 1.0
    panels = (
        (matrix_a, names[0], dict(cmap="viridis", vmin=low, vmax=0.0)),
        (matrix_b, names[1], dict(cmap="viridis", vmin=low, vmax=0.0)),
        (difference, f"{names[0]} - {names[1]}", dict(cmap="RdBu", vmin=-limit, vmax=limit)),
    )
    extent = (0.5, n_iterations + 0.5, -0.5, len(hidden_sizes) - 0.5)
    for ax, (matrix, name, style) in zip(axes, panels, strict=True):
        image = ax.imshow(matrix, aspect="auto", origin="lower", extent=extent, interpolation="nearest", **style)
        ax.set_yticks(range(len(hidden_sizes)), [str(h) for h in hidden_sizes])
        ax.set_xlabel("iteration")
        ax.set_ylabel(row_label)
        ax.set_title(name)
        fig.colorbar(image, ax=ax, label="score" if ax is not axes[2] else "score difference")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return difference
