"""
The ensemble's memory budget (``ensemble_memory_budget``): :class:`EnsembleMemoryWarning` when ``learn`` will grow the
ensemble beyond it.
"""

import os
import warnings

import torch as th


class EnsembleMemoryWarning(UserWarning):
    """``learn`` will grow the ensemble beyond ``ensemble_memory_budget``."""


def default_memory_budget(device: th.device) -> int | None:
    """Half of the device's memory: the GPU's for CUDA, the physical memory otherwise (``None`` if unknown)."""
    if device.type == "cuda":
        return th.cuda.get_device_properties(device).total_memory // 2
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (AttributeError, ValueError, OSError):
        return None


def warn_memory_budget(
    total_timesteps: int,
    n_members: int,
    member_bytes: int,
    target_update_interval: int,
    max_members: int | None,
    budget: int | float | None,
    max_held: int | None = None,
) -> None:
    """
    Warn (:class:`EnsembleMemoryWarning`, at the caller of ``learn``) when the ensemble that ``learn(total_timesteps)``
    grows would exceed ``budget`` bytes.

    :param total_timesteps: ``learn``'s steps
    :param n_members: Members merged so far
    :param member_bytes: Bytes of one member's parameters
    :param target_update_interval: The boosting interval
    :param max_members: Largest number of members (``None``: no limit)
    :param budget: ``ensemble_memory_budget``, or the default one (``None``: unknown, no warning)
    :param max_held: Most members held at once (``consolidate_every + 1``; ``None``: no bound but ``max_members``)
    """
    projected = n_members + max(int(total_timesteps), 0) // target_update_interval
    if max_members is not None:
        projected = min(projected, max(max_members, n_members))
    if max_held is not None:
        projected = min(projected, max(max_held, n_members))
    if budget is not None and projected * member_bytes > budget:
        mib = 2**20
        warnings.warn(
            f"BDQN: learn({total_timesteps}) will grow the ensemble to about {projected} members "
            f"({projected * member_bytes / mib:.0f} MiB of parameters, {member_bytes} bytes each), more than "
            f"ensemble_memory_budget ({budget / mib:.0f} MiB); acting and merging cost grow with it. "
            "Set max_members, a larger target_update_interval or a smaller net_arch (or raise ensemble_memory_budget)",
            EnsembleMemoryWarning,
            stacklevel=3,
        )
