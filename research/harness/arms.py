"""
The arms of a comparison of BDQN with DQN (thesis Figs. 4.3-4.7): :func:`comparison_arms` gives, for an environment's
Zoo blocks,

- ``bdqn_alg2``: **Algorithm 2 as written** (:data:`ALGORITHM_2`: a residual with PyTorch's initialisation, a fresh
  Adam at every merge, merges of step 1, no clipping, the Huber loss of section 4.1.1, one gradient step per
  environment step);
- ``bdqn``: **BDQN with the project's defaults** (the ``hyperparams/bdqn.yml`` block as it is);
- ``dqn_gs<n>``: **DQN at the same gradient steps per environment step** as a BDQN arm, where they differ from the
  ``hyperparams/dqn_baseline.yml`` block's (the Pendulum block of ``bdqn.yml`` takes 2, DQN's 1);
- ``dqn``: **DQN as the thesis ran it** (the ``dqn_baseline.yml`` block, Algorithm 1: one gradient step).

:func:`comparisons` pairs each BDQN arm with the DQN arm of the same gradient steps (the compute-matched comparison)
and, where that is not DQN as the thesis ran it, with that one too. Arms read their gradient steps from the Zoo files
when the runs are built, so a changed block changes the arms with it.
"""

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sb3_bdqn.zoo_config import load_hyperparams

#: Algorithm 2 as written (thesis chapter 3) and run (section 4.1.1: Adam, the Huber loss, no clipping): constructor
#: overrides of the BDQN block
ALGORITHM_2: dict[str, Any] = dict(
    policy_kwargs=dict(residual_init="default", reset_optimizer=True, shrinkage=1.0),
    max_grad_norm=None,
    loss="huber",
    gradient_steps=1,
)

#: Display names of the arms' roles (the ``dqn_gs<n>`` arms: :func:`arm_label`)
ARM_LABELS: dict[str, str] = {
    "bdqn_alg2": "BDQN, Algorithm 2 as written",
    "bdqn": "BDQN, project defaults",
    "dqn": "DQN as the thesis ran it",
}


@dataclass(frozen=True)
class Arm:
    """
    One arm of a comparison.

    :param key: Its name: the runs' variant and the ``arm`` column of the data files
    :param algo: Zoo key, ``"bdqn"`` or ``"dqn_baseline"``
    :param overrides: Constructor overrides of the Zoo block (JSON values)
    :param gradient_steps: Gradient steps per environment step (``gradient_steps / train_freq``)
    """

    key: str
    algo: str
    overrides: dict[str, Any] = field(default_factory=dict)
    gradient_steps: float = 1.0

    @property
    def label(self) -> str:
        """Its display name."""
        return arm_label(self.key)


def arm_label(key: str) -> str:
    """The display name of an arm key (``dqn_gs2``: ``"DQN, 2 gradient steps per env step"``)."""
    if key in ARM_LABELS:
        return ARM_LABELS[key]
    if key.startswith("dqn_gs"):
        return f"DQN, {key[len('dqn_gs') :]} gradient steps per env step"
    return key


def _steps_per_env_step(block: dict[str, Any], overrides: dict[str, Any]) -> float:
    settings = {**block, **overrides}
    train_freq, gradient_steps = settings.get("train_freq", 1), settings.get("gradient_steps", 1)
    if not isinstance(train_freq, int) or not isinstance(gradient_steps, int) or gradient_steps <= 0:
        raise ValueError(
            "comparison arms need integer train_freq and positive integer gradient_steps in the Zoo block, got "
            f"train_freq={train_freq!r}, gradient_steps={gradient_steps!r}"
        )
    return gradient_steps / train_freq


def _count(value: float) -> str:
    return f"{value:g}"


#: The arms a comparison states (key -> algorithm and overrides); the DQN arms at BDQN's gradient steps are added
STATED_ARMS: dict[str, tuple[str, dict[str, Any]]] = {
    "bdqn_alg2": ("bdqn", ALGORITHM_2),
    "bdqn": ("bdqn", {}),
    "dqn": ("dqn_baseline", {}),
}


def comparison_arms(env_id: str, stated: Mapping[str, tuple[str, dict[str, Any]]] | None = None) -> tuple[Arm, ...]:
    """
    The arms of a BDQN-against-DQN figure on ``env_id``, in the order of the tables: Algorithm 2, the project's BDQN,
    a DQN at each BDQN arm's gradient steps per environment step where the DQN block's differ, any further DQN arm the
    study states, DQN as the thesis ran it.

    :param env_id: Environment id (its blocks in ``hyperparams/bdqn.yml`` and ``hyperparams/dqn_baseline.yml``)
    :param stated: The BDQN arms and the DQN arms as the experiment's study file states them (key -> algorithm and
        overrides of its block): the first DQN arm is DQN as the thesis ran it, a further one a DQN variant, kept as
        stated; ``None``: :data:`STATED_ARMS`
    :return: The arms
    """
    stated = STATED_ARMS if stated is None else stated
    bdqn_block, dqn_block = load_hyperparams("bdqn", env_id), load_hyperparams("dqn_baseline", env_id)
    bdqn_arms = tuple(
        Arm(key, algo, dict(overrides), _steps_per_env_step(bdqn_block, dict(overrides)))
        for key, (algo, overrides) in stated.items()
        if algo == "bdqn"
    )
    dqn_arms = [(key, dict(overrides)) for key, (algo, overrides) in stated.items() if algo == "dqn_baseline"]
    if not dqn_arms or not bdqn_arms:
        raise ValueError(f"a comparison states BDQN arms and at least one DQN arm, got {dict(stated)}")
    thesis_dqn = Arm(dqn_arms[0][0], "dqn_baseline", dqn_arms[0][1], _steps_per_env_step(dqn_block, dqn_arms[0][1]))
    matched: list[Arm] = []
    for arm in bdqn_arms:
        if arm.gradient_steps == thesis_dqn.gradient_steps or any(m.gradient_steps == arm.gradient_steps for m in matched):
            continue
        settings = {**bdqn_block, **arm.overrides}
        overrides = {"gradient_steps": settings.get("gradient_steps", 1)}
        if settings.get("train_freq", 1) != dqn_block.get("train_freq", 1):
            overrides["train_freq"] = settings.get("train_freq", 1)
        matched.append(Arm(f"dqn_gs{_count(arm.gradient_steps)}", "dqn_baseline", overrides, arm.gradient_steps))
    variants = [
        Arm(key, "dqn_baseline", overrides, _steps_per_env_step(dqn_block, overrides)) for key, overrides in dqn_arms[1:]
    ]
    return (*bdqn_arms, *matched, *variants, thesis_dqn)


def comparisons(arms: tuple[Arm, ...] | list[Arm]) -> list[tuple[str, str, bool]]:
    """
    The comparisons a figure's verdicts are stated for: each BDQN arm against the DQN arm of the same gradient steps
    per environment step, then each BDQN arm against DQN as the thesis ran it where that has other gradient steps.

    :param arms: :func:`comparison_arms` (or arms of the same keys and gradient steps read back from a data file)
    :return: ``(BDQN arm, DQN arm, same gradient steps)`` triples
    """
    bdqn = [arm for arm in arms if arm.algo == "bdqn"]
    dqn = [arm for arm in arms if arm.algo == "dqn_baseline"]
    pairs = []
    for arm in bdqn:
        same = [other for other in dqn if other.gradient_steps == arm.gradient_steps]
        if same:
            pairs.append((arm.key, same[0].key, True))
    for arm in bdqn:
        for other in dqn:
            if other.key == "dqn" and other.gradient_steps != arm.gradient_steps:
                pairs.append((arm.key, other.key, False))
    return pairs


__all__ = ["ALGORITHM_2", "ARM_LABELS", "STATED_ARMS", "Arm", "arm_label", "comparison_arms", "comparisons"]
