"""
The non-finite checks of ``check_finite``: :class:`NonFiniteError` and the checks of each stored transition, of the
observations given to ``predict``, of the values of each gradient step and of the residual before its merge.
"""

import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer

from sb3_bdqn.bdqn.observation_guard import discrete_bounds, outside_space


class NonFiniteError(ValueError):
    """A NaN or inf in an observation, a reward, the loss or the residual's outputs or parameters (``check_finite``)."""


def check_stored_transition(
    replay_buffer: ReplayBuffer, position: int, action_space: spaces.Discrete, step: int, n_members: int
) -> None:
    """
    Check the transition just stored (``n_envs`` rows): finite observations, next observations and rewards, and
    actions in ``[0, n_actions)``; observations of a ``Discrete``, ``MultiDiscrete`` or ``MultiBinary`` space inside
    it. The fast path is one sum per array.

    :param replay_buffer: The buffer
    :param position: Its position that was written
    :param action_space: The model's action space
    :param step: The environment step (for the messages)
    :param n_members: The number of merged members (for the messages)
    """
    stored: Any = replay_buffer.observations  # an array, or a dict of arrays (a DictReplayBuffer's)
    if replay_buffer.optimize_memory_usage:
        # no next_observations: the next observation is stored at the next position
        next_stored, next_position = stored, (position + 1) % replay_buffer.buffer_size
    else:
        next_stored, next_position = replay_buffer.next_observations, position
    arrays = [("reward", replay_buffer.rewards[position])]
    if isinstance(stored, dict):
        arrays += [(f"observation[{key!r}]", stored[key][position]) for key in stored]
        arrays += [(f"next observation[{key!r}]", next_stored[key][next_position]) for key in next_stored]
    else:
        arrays += [("observation", stored[position]), ("next observation", next_stored[next_position])]
    total = 0.0
    for _, array in arrays:
        if array.dtype.kind == "f":
            total += float(np.add.reduce(array, axis=None))
    if not math.isfinite(total):
        # Rare path (or an overflow of the sum): find the culprit
        for name, array in arrays:
            finite = np.isfinite(array) if array.dtype.kind == "f" else True
            if not np.all(finite):
                envs = np.flatnonzero(~np.reshape(finite, (replay_buffer.n_envs, -1)).all(axis=1)).tolist()
                raise NonFiniteError(
                    f"BDQN: non-finite {name} (NaN or inf) from the environment at step {step} "
                    f"(env index {envs}), with {n_members} members merged: training stopped before it reached "
                    "a gradient step. Check the environment (check_finite=False turns this check off)"
                )
    space = replay_buffer.observation_space
    subspaces = space.spaces.items() if isinstance(space, spaces.Dict) else [(None, space)]
    for key, subspace in subspaces:
        if discrete_bounds(subspace) is None:
            continue
        for name, values, row in (("observation", stored, position), ("next observation", next_stored, next_position)):
            value = values[row] if key is None else values[key][row]
            if outside_space(subspace, value):
                label = name if key is None else f"{name}[{key!r}]"
                raise ValueError(
                    f"BDQN: the environment's {label} {value.reshape(-1).tolist()} at step {step} is outside its "
                    f"space {subspace}"
                )
    actions = replay_buffer.actions[position]
    n_actions = int(action_space.n)
    if np.minimum.reduce(actions, axis=None) < 0 or np.maximum.reduce(actions, axis=None) >= n_actions:
        raise ValueError(
            f"BDQN: action {actions.reshape(-1).tolist()} stored at step {step} is outside the action "
            f"space {action_space} (valid: 0 to {n_actions - 1}); did a wrapper or a custom predict change it?"
        )


def check_finite_observation(observation: np.ndarray | dict[str, np.ndarray]) -> None:
    """
    :param observation: An observation given to ``predict`` (an array, or a dict of arrays)
    :raises NonFiniteError: If a float entry is NaN or inf (one ``np.isfinite`` pass per array)
    """
    items = observation.items() if isinstance(observation, dict) else [(None, observation)]
    for key, value in items:
        array = np.asarray(value)
        if array.dtype.kind != "f":
            continue
        finite = np.isfinite(array)
        if not finite.all():
            name = "observation" if key is None else f"observation[{key!r}]"
            positions = np.argwhere(~finite)[:5].tolist()
            raise NonFiniteError(
                f"BDQN: predict got a non-finite {name} (NaN or inf, at index {positions}): its Q-values are not "
                "numbers and the greedy action would be arbitrary. Check the observation (check_finite=False turns "
                "this check off)"
            )


def check_residual_parameters(residual: th.nn.Module, step: int, n_members: int) -> None:
    """:raises NonFiniteError: If a parameter of the residual is NaN or inf (one pass over the residual)."""
    parameters = list(residual.parameters())
    if not bool(th.isfinite(th.cat([param.detach().reshape(-1) for param in parameters])).all()):
        names = [name for name, param in residual.named_parameters() if not th.isfinite(param).all()]
        raise NonFiniteError(
            f"BDQN: the residual has non-finite parameters ({', '.join(names)}) at step {step}, with "
            f"{n_members} members merged: it is not merged (a merged member would corrupt Q^T for good). "
            "Resume from the last checkpoint, e.g. with a lower learning_rate or max_grad_norm"
        )


def non_finite_training_error(what: str, update: int, step: int, n_members: int, hint: str = "") -> NonFiniteError:
    """
    :param what: The value that is not finite
    :param update: Number of gradient steps before the one that failed (counted over the whole run)
    :param step: The environment step
    :param n_members: The number of merged members
    :param hint: What else is known of the cause (see :func:`huge_reward_hint`)
    """
    return NonFiniteError(
        f"BDQN: non-finite {what} (NaN or inf) at step {step}, gradient step {update + 1}, with "
        f"{n_members} members merged{hint}: training stopped before the residual was merged. Resume from the last "
        "checkpoint, e.g. with a lower learning_rate or max_grad_norm (check_finite=False turns the training checks off)"
    )


#: Reward magnitude from which the loss' float32 arithmetic can overflow (a square above float32's largest value, about 3.4e38)
HUGE_REWARD = 1e15


def huge_reward_hint(replay_buffer: ReplayBuffer | None, step: int, n_envs: int) -> str:
    """
    The part of a non-finite training error that names a huge (finite) reward in the replay buffer, its likely cause.

    :param replay_buffer: The model's buffer
    :param step: The environment step (the last stored transition's)
    :param n_envs: The number of environments
    :return: ``""`` if the buffer holds no reward of magnitude above :data:`HUGE_REWARD`
    """
    size = replay_buffer.size() if replay_buffer is not None else 0
    if not size:
        return ""
    buffer = cast(ReplayBuffer, replay_buffer)  # it holds transitions
    rewards = buffer.rewards[:size]
    position, env = np.unravel_index(int(np.argmax(np.abs(rewards))), rewards.shape)
    value = float(rewards[position, env])
    if not abs(value) > HUGE_REWARD:
        return ""
    stored_at = step - ((buffer.pos - 1 - int(position)) % buffer.buffer_size) * n_envs
    return (
        f"; the replay buffer holds a reward of {value:.3g} (env index {int(env)}, stored at about step {stored_at}): "
        "rewards of this magnitude overflow float32 arithmetic in the loss, scale them (e.g. gymnasium's TransformReward)"
    )


def check_training_values(
    stats: list[tuple[float, float, float]],
    residual_sums: list[th.Tensor | float],
    stats_sum: float,
    first_update: int,
    step: int,
    n_members: int,
    hint: Callable[[], str] | None = None,
) -> None:
    """
    :param stats: ``(loss, mean |Bellman residual|, mean Q~(s, a))`` of each gradient step of this ``train`` call
    :param residual_sums: Sum of the residual's outputs on each batch
    :param stats_sum: Sum of the means of ``stats`` (already computed for the logs)
    :param first_update: Number of gradient steps before the first of ``stats`` (counted over the whole run)
    :param step: The environment step
    :param n_members: The number of merged members
    :param hint: ``() -> str``, what else is known of the cause (called only for the error)
    :raises NonFiniteError: Naming the first gradient step with a non-finite value
    """
    sums = [float(value) for value in residual_sums]
    if math.isfinite(stats_sum) and math.isfinite(math.fsum(sums)):
        return
    names = ("loss", "Bellman residual (reward or target values)", "Q-value", "residual output")
    for index, (values, residual_sum) in enumerate(zip(stats, sums, strict=True)):
        for name, value in zip(names, [*(float(v) for v in values), residual_sum], strict=True):
            if not math.isfinite(value):
                raise non_finite_training_error(name, first_update + index, step, n_members, hint() if hint else "")
