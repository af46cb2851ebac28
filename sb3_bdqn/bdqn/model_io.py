"""
Saving and loading a BDQN model and its replay buffer: what SB3's ``save``, ``load``, ``save_replay_buffer`` and
``load_replay_buffer`` get around them (atomic writes, the state of the last completed step, the clear errors for a
file that holds no complete checkpoint or buffer of this model, :doc:`/reliability`), and what is not saved.
"""

import io
import pathlib
from collections.abc import Callable
from typing import Any, TypeVar, cast

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from sb3_bdqn.common.io import atomic_write

from sb3_bdqn.bdqn.checkpoint import readable_checkpoint
from sb3_bdqn.bdqn.loaded_buffer import check_loaded_replay_buffer, readable_replay_buffer
from sb3_bdqn.bdqn.loaded_state import check_loaded_state

#: The model that :func:`checked_load` loads (its class: ``BDQN.load`` gives a BDQN)
Model = TypeVar("Model", bound=BaseAlgorithm)

#: Attributes of a model that ``save`` leaves out besides SB3's: the aliases of the policy's networks, what
#: ``_setup_model`` builds again (the schedule, the gradient steps, whether targets are cached) and the step counter of
#: the last completed step
EXCLUDED_SAVE_PARAMS = (
    "q_net",
    "q_net_target",
    "exploration_schedule",
    "_completed_timesteps",
    "_residual_step",
    "_chain_step",
    "_use_target_cache",
)


def save_at_completed_step(
    model: BaseAlgorithm,
    completed_timesteps: int,
    save: Callable[[Any], None],
    path: str | pathlib.Path | io.BufferedIOBase,
) -> None:
    """
    Save the model by ``save`` (SB3's ``save`` to a file object), atomically where ``path`` is a path; saved during an
    environment step (between SB3's ``num_timesteps += n_envs`` and the end of ``_on_step``, e.g. by a
    ``CheckpointCallback``), as it was after the previous step.

    :param model: The model
    :param completed_timesteps: ``num_timesteps`` at the end of the last completed environment step
    :param save: Writes the model to a file object
    :param path: A path, or a writable file object
    """
    num_timesteps = model.num_timesteps
    if num_timesteps == completed_timesteps + model.n_envs:
        # Between the step's num_timesteps += n_envs and the end of its _on_step: the state of the previous step
        model.num_timesteps = completed_timesteps
    try:
        atomic_write(path, "zip", save)
    finally:
        model.num_timesteps = num_timesteps


def checked_load(path: str | pathlib.Path | io.BufferedIOBase, load: Callable[[], Model]) -> Model:
    """
    A model loaded by ``load`` (SB3's ``load`` of ``path``), with the clear error of
    :func:`~sb3_bdqn.bdqn.checkpoint.readable_checkpoint` for a file that is no complete checkpoint and the checks of what
    it restores (:func:`~sb3_bdqn.bdqn.loaded_state.check_loaded_state`).
    """
    with readable_checkpoint(path):
        model = load()
    check_loaded_state(model, path)
    return model


def load_checked_replay_buffer(
    model: OffPolicyAlgorithm, path: str | pathlib.Path | io.BufferedIOBase, load: Callable[[], None]
) -> None:
    """
    Load a replay buffer into ``model`` by ``load`` (SB3's ``load_replay_buffer`` of ``path``), with the clear error of
    :func:`~sb3_bdqn.bdqn.loaded_buffer.readable_replay_buffer` for a file that holds none, and check it against the model
    (:func:`~sb3_bdqn.bdqn.loaded_buffer.check_loaded_replay_buffer`). The caller restores its buffer on an error.
    """
    with readable_replay_buffer(path):
        load()
    check_loaded_replay_buffer(cast(ReplayBuffer, model.replay_buffer), path, model)  # the one load() set
