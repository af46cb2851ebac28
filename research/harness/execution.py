"""
One run of the thesis' evaluation protocol, as RL Zoo's train run: the same ``sb3-bdqn train`` a user types.

:func:`execute` writes the run's settings (:func:`zoo_settings`: the Zoo block with the spec's overrides, as the
constructor receives them, its ``env_wrapper``, ``n_envs``, ``env_kwargs`` and steps) as ``hyperparams.yml`` in a
temporary folder, with a ``callback`` entry naming :class:`~research.harness.run_record.RunRecord` (the protocol, its
keyword arguments JSON values), and runs ``sb3-bdqn train --algo ALGO --env ENV_ID --seed S --conf-file ... -f ...
--eval-freq -1 --verbose 0`` in this process (:func:`train_command`). RL Zoo makes the training environment, builds
the model and trains it; the callback scores the greedy policy on evaluation environments of its own (RL Zoo's
evaluation environment carries the training ``env_wrapper`` and the training seed, the thesis' is the plain
environment seeded ``seed + eval_seed_offset``), stops a run of ``n_episodes`` episodes, records the value grid and,
at the end, the final evaluations on new environments, and writes the evaluations as RL Zoo's ``evaluations.npz``;
the training episodes are those of the monitor files RL Zoo writes in the run's log folder, and the final model is
the one RL Zoo saves. The rows, files and models are those of the model built and trained directly from the same
settings (a test compares the two).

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

import contextlib
import json
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pandas as pd
import yaml
from rl_zoo3.utils import SimpleLinearSchedule
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecEnv

from sb3_bdqn.zoo_config import env_wrapper
from research.harness.evaluation import evaluation_envs
from research.harness.run_record import VALUE_GRID_RANGES, RunRecord, monitor_episodes, read_record, value_grid_states
from research.harness.runner import ROW_COLUMNS, RunSpec, algo_class, resolve_hyperparams

__all__ = [
    "EPISODE_COLUMNS",
    "VALUE_GRID_RANGES",
    "RunResult",
    "execute",
    "execute_run",
    "load_episodes",
    "load_final_evaluations",
    "load_model",
    "load_values",
    "make_envs",
    "make_eval_env",
    "run_n_envs",
    "train_command",
    "value_grid_states",
    "zoo_settings",
]

#: Columns of a run's training episodes (:func:`load_episodes`)
EPISODE_COLUMNS = ("steps", "episode_length", "episode_return", "last_reward")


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
    return evaluation_envs(spec.eval_env_id or spec.env_id, n_envs, spec.seed + seed_offset, _eval_env_kwargs(spec, block))


def run_n_envs(spec: RunSpec, block: Mapping[str, Any]) -> int:
    """
    The number of training environments of a run: the spec's ``n_envs``, else the block's (default 1).

    :raises ValueError: If it is not 1 without ``eval_every``, or ``eval_every`` is not a multiple of it
    """
    n_envs = spec.n_envs if spec.n_envs is not None else int(block.get("n_envs", 1))
    if n_envs != 1 and spec.eval_every is None:
        raise ValueError(
            f"the runner evaluates once per iteration or per episode on n_envs=1 only, the run has n_envs={n_envs} "
            "(set eval_every to evaluate every so many environment steps)"
        )
    if spec.eval_every is not None and spec.eval_every % n_envs:
        raise ValueError(f"eval_every must be a multiple of the run's n_envs={n_envs}, got {spec.eval_every}")
    return n_envs


def _env_kwargs(spec: RunSpec, block: Mapping[str, Any]) -> dict[str, Any] | None:
    return {**(block.get("env_kwargs") or {}), **spec.env_kwargs} or None


def make_envs(spec: RunSpec, block: Mapping[str, Any] | None = None) -> tuple[VecEnv, VecEnv | None]:
    """
    The training and evaluation environments of a run, equal to those of its RL Zoo train run (:func:`execute`).

    :param spec: The run
    :param block: Its Zoo block (read when ``None``)
    :return: The training environment (:func:`run_n_envs` copies, the block's ``env_wrapper`` outside ``Monitor``,
        seeded ``seed``) and the evaluation environment (``None`` when ``n_eval_episodes == 0``): :func:`make_eval_env`
        with one copy per evaluation episode and the seed offset ``eval_seed_offset``, with ``eval_env_kwargs`` on top
        of ``env_kwargs``
    """
    if block is None:
        block = resolve_hyperparams(spec)[0]
    n_envs = run_n_envs(spec, block)
    train_env = make_vec_env(
        spec.env_id, n_envs=n_envs, seed=spec.seed, wrapper_class=env_wrapper(dict(block)), env_kwargs=_env_kwargs(spec, block)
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


def _python_expression(value: Any) -> str:
    """``value`` as a Python expression that RL Zoo's ``eval`` of ``policy_kwargs`` or ``replay_buffer_class`` rebuilds."""
    if isinstance(value, type):
        module, name = value.__module__, value.__qualname__
        return f"__import__({module!r}, fromlist=[{name!r}]).{name}"
    if isinstance(value, Mapping):
        return "dict(" + ", ".join(f"{key}={_python_expression(item)}" for key, item in value.items()) + ")"
    if isinstance(value, (list, tuple)):
        items = ", ".join(_python_expression(item) for item in value)
        return f"[{items}]" if isinstance(value, list) else f"({items},)" if len(value) == 1 else f"({items})"
    if value is None or isinstance(value, (bool, int, float, str)):
        return repr(value)
    raise ValueError(f"cannot write {value!r} in a hyperparameter file")


def _plain(value: Any) -> bool:
    """Whether ``value`` is YAML as RL Zoo reads it back unchanged (numbers, strings, None, lists and dicts of them)."""
    if isinstance(value, Mapping):
        return all(isinstance(key, str) and _plain(item) for key, item in value.items())
    if isinstance(value, list):
        return all(_plain(item) for item in value)
    return value is None or isinstance(value, (bool, int, float, str))


def _zoo_entry(key: str, value: Any) -> Any:
    """A constructor argument as RL Zoo's hyperparameter file writes it (RL Zoo turns it back into ``value``)."""
    if key == "learning_rate" and isinstance(value, SimpleLinearSchedule):
        return f"lin_{value.initial_value!r}"
    if key == "train_freq" and isinstance(value, tuple):
        return list(value)
    if key in ("policy_kwargs", "replay_buffer_class", "replay_buffer_kwargs") and not _plain(value):
        return _python_expression(value)  # RL Zoo evaluates a string here
    if not _plain(value):
        raise ValueError(f"{key}={value!r} cannot be written in RL Zoo's hyperparameter file")
    return value


def zoo_settings(spec: RunSpec, folder: str | Path) -> tuple[dict[str, Any], str | None]:
    """
    The hyperparameter block of a run's RL Zoo train run: the constructor arguments the run resolves to
    (:func:`~research.harness.runner.resolve_hyperparams`: the Zoo block with the spec's overrides), the block's
    ``env_wrapper``, the run's ``n_envs`` and ``env_kwargs``, its steps as ``n_timesteps`` and the protocol as the
    ``callback`` (:class:`~research.harness.run_record.RunRecord`, writing into ``folder``; it replaces the block's
    callbacks, e.g. Mountain Car's ``StopTrainingOnMaxEpisodes``: the spec says when a run ends).

    :param spec: The run
    :param folder: Where the callback writes its record
    :return: The block and the ``device`` override (RL Zoo's ``--device``; ``None``: RL Zoo's default, ``auto``)
    """
    block, kwargs, _ = resolve_hyperparams(spec)
    kwargs = dict(kwargs)
    device = kwargs.pop("device", None)
    interval = int(kwargs["target_update_interval"])
    n_envs = run_n_envs(spec, block)
    if spec.n_episodes is None and spec.eval_every is None:
        total_steps = spec.n_iterations * interval
    else:
        total_steps = int(spec.max_steps if spec.max_steps is not None else float(block["n_timesteps"]))
    eval_env_kwargs = _eval_env_kwargs(spec, block)
    record = dict(
        folder=str(folder),
        interval=interval,
        total_steps=total_steps,
        eval_env_id=spec.eval_env_id or spec.env_id,
        eval_seed=spec.seed + spec.eval_seed_offset,
        n_eval_episodes=spec.n_eval_episodes,
        eval_env_kwargs=eval_env_kwargs,
        n_episodes=spec.n_episodes,
        value_grid=spec.value_grid,
        eval_every=spec.eval_every,
        final_eval_episodes=list(spec.final_eval_episodes),
        final_eval_seed=spec.seed + spec.final_eval_seed_offset,
    )
    settings: dict[str, Any] = dict(n_timesteps=total_steps, n_envs=n_envs)
    if block.get("env_wrapper") is not None:
        settings["env_wrapper"] = block["env_wrapper"]
    env_kwargs = _env_kwargs(spec, block)
    if env_kwargs:
        settings["env_kwargs"] = env_kwargs
    settings.update({key: _zoo_entry(key, value) for key, value in kwargs.items()})
    settings["callback"] = [{f"{RunRecord.__module__}.{RunRecord.__name__}": record}]
    return settings, None if device is None else str(device)


def train_command(spec: RunSpec, conf_file: str | Path, log_folder: str | Path, device: str | None = None) -> list[str]:
    """
    The ``sb3-bdqn`` arguments of a run's RL Zoo train run: ``train --algo ALGO --env ENV_ID --seed S --conf-file
    CONF_FILE -f LOG_FOLDER --eval-freq -1 --verbose 0`` (``--device DEVICE`` with a ``device`` override). RL Zoo's own
    evaluation is off (the callback scores the run); torch's thread count is left as the caller set it.
    """
    command = ["train", "--algo", spec.algo, "--env", spec.env_id, "--seed", str(spec.seed), "--conf-file", str(conf_file)]
    command += ["-f", str(log_folder), "--eval-freq", "-1", "--verbose", "0"]
    return command + (["--device", device] if device is not None else [])


def execute(spec: RunSpec) -> RunResult:
    """
    One run as RL Zoo's train run (``sb3-bdqn train``, in this process): its settings (:func:`zoo_settings`) are
    written as ``hyperparams.yml`` in a temporary folder (removed afterwards), whose ``callback`` entry
    (:class:`~research.harness.run_record.RunRecord`) records the rows, the evaluations (as RL Zoo's
    ``evaluations.npz``), the value grids and the final evaluations; the training episodes are read from the monitor
    files RL Zoo writes in the run's log folder (:func:`~research.harness.run_record.monitor_episodes`), with their
    last rewards from the record; the final model is RL Zoo's.

    :return: :func:`execute_run`'s rows with everything else a run records (:class:`RunResult`): the value grids
        (:func:`load_values`), the evaluations in the keys and shapes of RL Zoo's ``evaluations.npz`` (``timesteps
        [n_evals]``, ``results`` and ``ep_lengths [n_evals, n_eval_episodes]``: the greedy episodes' unscaled returns
        and lengths; ``None`` with ``n_eval_episodes=0``), the training episodes, the final evaluations and the final
        model
    :raises RuntimeError: If the train run ended before the run's end (e.g. interrupted), left no monitor files or
        RL Zoo saved no model
    :raises ValueError: If the monitor files' training episodes are not those the record saw end
    """
    from sb3_bdqn.cli import main as sb3_bdqn_command

    _, kwargs, _ = resolve_hyperparams(spec)
    with tempfile.TemporaryDirectory(prefix="sb3-bdqn-run-") as temporary:
        folder = Path(temporary)
        settings, device = zoo_settings(spec, folder)
        (folder / "hyperparams.yml").write_text(yaml.safe_dump({spec.env_id: settings}, sort_keys=False))
        command = train_command(spec, folder / "hyperparams.yml", folder / "logs", device)
        with open(folder / "train.log", "w") as log, contextlib.redirect_stdout(log):
            status = sb3_bdqn_command(command)
        try:
            record = read_record(folder)
            log_folders = [path for path in (folder / "logs").glob("*/*") if path.is_dir()]
            if len(log_folders) != 1:
                raise FileNotFoundError(f"{folder / 'logs'}: {len(log_folders)} run log folders of RL Zoo's, not one")
            log_folder = log_folders[0]
            monitor = monitor_episodes(log_folder, int(settings["n_envs"]))
        except FileNotFoundError as error:
            raise RuntimeError(f"sb3-bdqn {' '.join(command)}: exit status {status}, {error}") from None
        model_bytes = None
        if spec.save_model:
            saved = sorted(log_folder.glob("*.zip"))
            if not saved:
                raise RuntimeError(f"sb3-bdqn {' '.join(command)}: no model saved")
            model_bytes = saved[0].read_bytes()

    interval = int(kwargs["target_update_interval"])
    net_arch = kwargs["policy_kwargs"].get("net_arch", [])
    rows = pd.DataFrame(record["records"], columns=[c for c in ROW_COLUMNS if c not in (*_META_COLUMNS, "iteration")])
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
    episodes = _with_last_rewards(monitor, record["episode_ends"])
    final = record["final_evaluations"]
    return RunResult(rows[list(ROW_COLUMNS)], record["values"], record["evaluations"], episodes, final, model_bytes)


def _with_last_rewards(monitor: pd.DataFrame, episode_ends: list[list[float]]) -> pd.DataFrame:
    """
    The training episodes of RL Zoo's monitor files (:func:`~research.harness.run_record.monitor_episodes`) with the
    last reward of each, which the run's record holds in the same order.

    :raises ValueError: If the record's episodes do not end at the monitor files' steps
    """
    ends = np.asarray(episode_ends, dtype=float).reshape(-1, 2)
    if len(ends) != len(monitor) or not np.array_equal(ends[:, 0], monitor["steps"].to_numpy(dtype=float)):
        raise ValueError(f"the monitor files' {len(monitor)} training episodes are not the {len(ends)} the run recorded")
    return monitor.assign(last_reward=ends[:, 1])[list(EPISODE_COLUMNS)]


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
