"""Read the package's RL Zoo hyperparameter files, for scripts that use the Python API instead of the Zoo command."""

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch as th
import yaml
from rl_zoo3.utils import get_wrapper_class, linear_schedule

# Keys of a Zoo block that configure the experiment, not the model constructor
_ZOO_ONLY_KEYS = (
    "n_timesteps",
    "n_envs",
    "env_wrapper",
    "vec_env_wrapper",
    "env_kwargs",
    "normalize",
    "frame_stack",
    "callback",
)


def hyperparams_dir() -> Path:
    """
    The directory holding the package's RL Zoo hyperparameter files (``bdqn.yml``, ...),
    in a source checkout (``hyperparams/``) or in an installed wheel (``sb3_bdqn/hyperparams/``).
    """
    package_dir = Path(__file__).resolve().parent
    for candidate in (package_dir / "hyperparams", package_dir.parent / "hyperparams"):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"No hyperparams directory next to {package_dir}")


def load_hyperparams(algo: str, env_id: str) -> dict[str, Any]:
    """
    The Zoo block for ``env_id`` in ``hyperparams/{algo}.yml``, as written (strings not evaluated).

    :param algo: Zoo algorithm key, e.g. ``"bdqn"``
    :param env_id: Environment id, e.g. ``"sb3_bdqn/PendulumSwingUp-v0"``
    :return: The hyperparameters
    """
    path = hyperparams_dir() / f"{algo}.yml"
    with open(path) as file:
        blocks = yaml.safe_load(file)
    if env_id not in blocks:
        raise KeyError(f"No hyperparameters for {env_id!r} in {path}; available: {sorted(blocks)}")
    return dict(blocks[env_id])


def model_kwargs(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """
    Constructor keyword arguments from a Zoo block, with ``policy_kwargs`` evaluated as the Zoo does.

    :param hyperparams: A block from :func:`load_hyperparams`
    :return: Keyword arguments for the algorithm's constructor (``policy`` included)
    """
    kwargs = {key: value for key, value in hyperparams.items() if key not in _ZOO_ONLY_KEYS}
    for key in ("policy_kwargs", "replay_buffer_kwargs"):
        if isinstance(kwargs.get(key), str):
            kwargs[key] = eval(kwargs[key], {"dict": dict, "nn": th.nn, "th": th})
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    return schedules(kwargs)


def schedules(kwargs: dict[str, Any]) -> dict[str, Any]:
    """
    RL Zoo's schedule strings evaluated as the Zoo does: ``learning_rate: lin_6.3e-4`` is a learning rate decayed
    linearly from 6.3e-4 to 0 over training (``rl_zoo3.utils.linear_schedule``).

    :param kwargs: Constructor keyword arguments (changed in place)
    :return: ``kwargs``
    """
    value = kwargs.get("learning_rate")
    if isinstance(value, str):
        if not value.startswith("lin_"):
            raise ValueError(f"learning_rate must be a number or RL Zoo's 'lin_<initial value>', got {value!r}")
        kwargs["learning_rate"] = linear_schedule(float(value[len("lin_") :]))
    return kwargs


def env_wrapper(hyperparams: dict[str, Any]) -> Callable[[gym.Env], gym.Env] | None:
    """
    The ``env_wrapper`` of a Zoo block as one callable (RL Zoo's own parser).

    :param hyperparams: A block from :func:`load_hyperparams`
    :return: A function wrapping an environment, or ``None``
    """
    return get_wrapper_class(hyperparams)
