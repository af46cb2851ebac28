"""
Every check of BDQN's options and spaces: a clear error naming the parameter and the allowed values for anything SB3
would accept silently or fail on later (nothing is clamped), and :class:`NoMergeWarning` for options that keep
``learn`` from any merge. The options it shares with SB3's DQN are checked by :mod:`sb3_bdqn.common.checks`, which the
DQN baseline uses too.
"""

import inspect
import warnings
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, NatureCNN

from sb3_bdqn.common.checks import UnsupportedSpaceError, check_discrete_actions, check_dqn_options, is_int, is_number

#: How a new residual starts (``residual_init``)
RESIDUAL_INITS = ("default", "zero_output", "warm_start")
#: Regression losses of the residual (``loss``)
LOSS_NAMES = ("huber", "mse")

#: What each residual fits (``residual_target``)
RESIDUAL_TARGETS = ("bellman", "target_difference")
#: When a merge is made (``merge_trigger``)
MERGE_TRIGGERS = ("steps", "fit")

#: Kinds of ``residual_schedule``
RESIDUAL_SCHEDULES = ("geometric", "bellman")
#: Criteria of ``boosting_stop``
BOOSTING_STOP_CRITERIA = ("bellman",)

#: A rule of an entry of a dict option: its key, its default, what its value must be, and the allowed values in words
_EntryRule = tuple[str, Any, Callable[[Any], bool], str]

_MIN_RULE: _EntryRule = ("min", 1, lambda value: is_int(value) and value >= 1, "an integer >= 1")
#: The entries of each kind of ``residual_schedule`` besides its ``"type"``, in the order they are checked
_SCHEDULE_RULES: dict[str, tuple[_EntryRule, ...]] = {
    "geometric": (("factor", None, lambda value: is_number(value) and 0.0 < value <= 1.0, "a number in (0, 1]"), _MIN_RULE),
    "bellman": (("power", 1.0, lambda value: is_number(value) and value > 0, "a positive number"), _MIN_RULE),
}
#: The entries of ``boosting_stop`` besides its ``"criterion"``, in the order they are checked
_STOP_RULES: tuple[_EntryRule, ...] = (
    ("patience", 3, lambda value: is_int(value) and value >= 1, "an integer >= 1"),
    ("tol", 0.0, lambda value: is_number(value) and 0.0 <= value < 1.0, "a number in [0, 1)"),
    ("min_members", 1, lambda value: is_int(value) and value >= 0, "an integer >= 0"),
)


def _check_kind(option: str, value: Any, kind_key: str, kinds: tuple[str, ...]) -> None:
    """:raises ValueError: Unless ``value`` is a dict whose ``kind_key`` is one of ``kinds``"""
    if not isinstance(value, Mapping) or value.get(kind_key) not in kinds:
        raise ValueError(f"BDQN: {option} must be None or a dict with {kind_key!r} one of {kinds}, got {value!r}")


def _check_entries(option: str, label: str, value: Mapping[str, Any], kind_key: str, rules: tuple[_EntryRule, ...]) -> None:
    """
    :param option: The option's name (``value[key]`` is named ``option[key]``)
    :param label: What takes the keys, for the message on unknown keys
    :param value: The option's dict
    :param kind_key: Its key that says its kind
    :param rules: Its other entries
    :raises ValueError: For a key that is not among ``kind_key`` and the rules' keys, or the first entry that breaks its
        rule (a missing entry takes its default)
    """
    keys = {kind_key, *(key for key, _, _, _ in rules)}
    unknown = set(value) - keys
    if unknown:
        raise ValueError(f"BDQN: {label} takes the keys {sorted(keys)}, got {sorted(unknown)}")
    for key, default, ok, allowed in rules:
        if not ok(value.get(key, default)):
            raise ValueError(f"BDQN: {option}[{key!r}] must be {allowed}, got {value.get(key)!r}")


def check_residual_schedule(schedule: Mapping[str, Any] | None) -> None:
    """
    :param schedule: ``None``, ``{"type": "geometric", "factor": f, "min": m}`` or ``{"type": "bellman", "min": m}``
        (optional ``"power"``); see :func:`~sb3_bdqn.bdqn.boosting.scheduled_arch`
    :raises ValueError: Naming ``residual_schedule`` and the allowed values
    """
    if schedule is None:
        return
    _check_kind("residual_schedule", schedule, "type", RESIDUAL_SCHEDULES)
    kind = schedule["type"]
    _check_entries("residual_schedule", f"residual_schedule of type {kind!r}", schedule, "type", _SCHEDULE_RULES[kind])


class CheckedTarget(Protocol):
    """What the checks read of a policy's target network (:class:`~sb3_bdqn.bdqn.networks.BoostedTargetNetwork` has it)."""

    @property
    def ensemble(self) -> object: ...


class CheckedPolicy(Protocol):
    """
    What the checks of the options against the policy read (:class:`~sb3_bdqn.BoostedQPolicy` has it; its module
    imports this one).
    """

    @property
    def residual_is_mlp(self) -> bool: ...

    @property
    def residual_init(self) -> str: ...

    @property
    def net_arch(self) -> list[int]: ...

    @property
    def q_net(self) -> object: ...

    @property
    def q_net_target(self) -> CheckedTarget: ...


def check_residual_schedule_policy(schedule: Mapping[str, Any] | None, policy: CheckedPolicy) -> None:
    """
    Check that the policy's residual can take the sizes of a ``residual_schedule``.

    :param schedule: The model's ``residual_schedule`` (see :func:`check_residual_schedule`)
    :param policy: The model's policy (a :class:`~sb3_bdqn.BoostedQPolicy`)
    :raises ValueError: For a residual that is not an MLP, or one that starts from the merged one (``warm_start``)
    """
    if schedule is None:
        return
    if not policy.residual_is_mlp:
        raise ValueError(
            "BDQN: residual_schedule needs MlpPolicy or MultiInputPolicy over vector observations (a residual that "
            f"is an MLP), got {type(policy).__name__} with {type(policy.q_net).__name__}"
        )
    if policy.residual_init == "warm_start":
        raise ValueError(
            "BDQN: residual_schedule cannot be combined with residual_init='warm_start' (a residual of another "
            "size cannot start from the merged one): use 'zero_output' or 'default'"
        )


def _refuse_non_mlp_members(setting: str, instead: str, policy: CheckedPolicy) -> None:
    """
    :param setting: The option as the user set it (e.g. ``"trainable_members=2"``)
    :param instead: The setting that works with any members
    :param policy: The model's policy (a :class:`~sb3_bdqn.BoostedQPolicy`)
    :raises ValueError: If the policy's members are not MLPs on vector features (``CnnPolicy``, image observations)
    """
    if not policy.residual_is_mlp:
        raise ValueError(
            f"BDQN: {setting} needs MlpPolicy or MultiInputPolicy over vector observations (members that are MLPs), got "
            f"{type(policy).__name__} with {type(policy.q_net).__name__}: use {instead}"
        )


def check_consolidation_policy(
    consolidate_every: int | None, consolidation_arch: list[int] | None, policy: CheckedPolicy
) -> None:
    """
    Check that the policy's target can be consolidated (``consolidate_every``) into a network of these sizes.

    :param consolidate_every: The model's ``consolidate_every`` (``None``: nothing to check)
    :param consolidation_arch: The model's ``consolidation_arch`` (``None``: the members' own architecture)
    :param policy: The model's policy (a :class:`~sb3_bdqn.BoostedQPolicy`)
    :raises ValueError: For a shared features extractor, or a ``consolidation_arch`` the ensemble cannot hold
    """
    if consolidate_every is None:
        return
    if not callable(getattr(policy.q_net_target.ensemble, "reset_to", None)):
        # SharedExtractorEnsemble: its members are Q heads on the first member's extractor
        raise ValueError(
            "BDQN: consolidate_every cannot be combined with CnnPolicy(share_features_extractor=True) (the members "
            "share the first member's frozen extractor): use share_features_extractor=False or consolidate_every=None"
        )
    if consolidation_arch is None:
        return
    _refuse_non_mlp_members("consolidation_arch", "consolidation_arch=None (a member's architecture)", policy)
    if len(consolidation_arch) != len(policy.net_arch):
        raise ValueError(
            f"BDQN: consolidation_arch must have as many hidden layers as net_arch ({len(policy.net_arch)}: the fused "
            f"ensemble holds members of one depth), got {consolidation_arch!r}"
        )


def check_residual_target_policy(residual_target: str, policy: CheckedPolicy) -> None:
    """
    Check that the policy's ensemble can give the previous target ``Q^T_{k-1}`` that target differences need.

    :param residual_target: The model's ``residual_target``
    :param policy: The model's policy (a :class:`~sb3_bdqn.BoostedQPolicy`)
    :raises ValueError: For ``"target_difference"`` with members that are not MLPs (``CnnPolicy``, image observations)
    """
    if residual_target == "target_difference":
        _refuse_non_mlp_members("residual_target='target_difference'", "residual_target='bellman'", policy)


def check_trainable_members_policy(trainable_members: int, policy: CheckedPolicy) -> None:
    """
    Check that the policy's members can stay trainable after their merge (``trainable_members > 1``).

    :param trainable_members: The model's ``trainable_members``
    :param policy: The model's policy (a :class:`~sb3_bdqn.BoostedQPolicy`)
    :raises ValueError: For a residual that is not an MLP on vector features (``CnnPolicy``, image ``Dict``
        observations), naming ``trainable_members``
    """
    if trainable_members > 1:
        _refuse_non_mlp_members(f"trainable_members={trainable_members}", "trainable_members=1", policy)


def check_boosting_stop(stop: Mapping[str, Any] | None) -> None:
    """
    :param stop: ``None`` or ``{"criterion": "bellman", "patience": p, "tol": t, "min_members": n}`` (see
        :class:`~sb3_bdqn.bdqn.boosting.BoostingStop`)
    :raises ValueError: Naming ``boosting_stop`` and the allowed values
    """
    if stop is None:
        return
    _check_kind("boosting_stop", stop, "criterion", BOOSTING_STOP_CRITERIA)
    _check_entries("boosting_stop", "boosting_stop", stop, "criterion", _STOP_RULES)


def _is_bool(value: Any) -> bool:
    return isinstance(value, (bool, np.bool_))


#: A rule of an option: the model's name, what its value must be, and the allowed values in words
_Rule = tuple[str, Callable[[Any], bool], str]

#: The rules of BDQN's own options, in the order :func:`check_bdqn_options` checks them (with the options that depend
#: on others between them)
_SEED_RULES: tuple[_Rule, ...] = (
    ("seed", lambda value: value is None or (is_int(value) and 0 <= value < 2**32), "None or an integer in [0, 2**32)"),
)
_TRAINING_RULES: tuple[_Rule, ...] = (
    (
        "max_grad_norm",
        lambda value: value is None or (is_number(value) and value > 0),
        "a positive number, or None for no clipping",
    ),
    (
        "cache_targets",
        lambda value: _is_bool(value) or (isinstance(value, str) and value == "auto"),
        "True, False or 'auto'",
    ),
    ("loss", lambda value: value in LOSS_NAMES, f"one of {LOSS_NAMES}"),
    ("check_finite", _is_bool, "a bool"),
    ("numpy_update", _is_bool, "a bool"),
    ("residual_target", lambda value: isinstance(value, str) and value in RESIDUAL_TARGETS, f"one of {RESIDUAL_TARGETS}"),
    ("merge_trigger", lambda value: isinstance(value, str) and value in MERGE_TRIGGERS, f"one of {MERGE_TRIGGERS}"),
    (
        "merge_fit_threshold",
        lambda value: is_number(value) and value >= 0,
        "a number >= 0 (merge_trigger='fit' merges once the relative fit error is below it)",
    ),
    (
        "merge_max_periods",
        lambda value: is_int(value) and value >= 1,
        "an integer >= 1 (merge_trigger='fit' merges at the latest after this many boosting intervals)",
    ),
)
_MEMBER_RULES: tuple[_Rule, ...] = (
    ("max_members", lambda value: value is None or (is_int(value) and value >= 0), "an integer >= 0, or None for no limit"),
    (
        "trainable_members",
        lambda value: is_int(value) and value >= 1,
        "an integer >= 1 (1: a member freezes at its merge, Algorithm 2)",
    ),
)
_CONSOLIDATION_RULES: tuple[_Rule, ...] = (
    (
        "consolidate_every",
        lambda value: value is None or (is_int(value) and value >= 1),
        "an integer >= 1 (merges between two consolidations), or None for no consolidation",
    ),
    (
        "consolidation_steps",
        lambda value: is_int(value) and value >= 1,
        "an integer >= 1 (gradient steps of each distillation)",
    ),
    (
        "consolidation_arch",
        lambda value: (
            value is None or (isinstance(value, (list, tuple)) and all(is_int(size) and size >= 1 for size in value))
        ),
        "a list of positive hidden sizes (as many as net_arch), or None for a member's architecture",
    ),
)
_BUDGET_RULES: tuple[_Rule, ...] = (
    (
        "ensemble_memory_budget",
        lambda value: value is None or (is_number(value) and value > 0),
        "a positive number of bytes, or None for half of the device's memory",
    ),
)


def check_bdqn_options(model: Any) -> None:
    """
    Check the options of a BDQN model (its attributes, also after ``load``); the policy class and the spaces are
    checked by the model and :func:`check_spaces`.

    :param model: The model
    :raises ValueError: Naming the first bad option and its allowed values
    """

    def check(rules: tuple[_Rule, ...]) -> None:
        for name, ok, allowed in rules:
            if not ok(getattr(model, name)):
                raise ValueError(f"BDQN: {name} must be {allowed}, got {getattr(model, name)!r}")

    def refuse_with_window(conflict: bool, setting: str, reason: str) -> None:
        """The corrective window (``trainable_members > 1``) cannot be combined with ``setting``."""
        if conflict:
            raise ValueError(f"BDQN: {setting} cannot be combined with trainable_members={model.trainable_members}: {reason}")

    check_dqn_options(model, "BDQN", interval="the boosting interval C, in environment steps")
    check(_SEED_RULES)
    if getattr(model, "n_envs", None) is not None:  # (set from the environment, or restored by load)
        check((("n_envs", lambda value: is_int(value) and value >= 1, "an integer >= 1"),))
    check_tau(
        model.tau,
        (model.policy_kwargs or {}).get("shrinkage", 1.0),
        model.residual_schedule,
        getattr(model, "trainable_members", 1),
        getattr(model, "residual_target", "bellman"),
    )
    check(_TRAINING_RULES)
    check_residual_schedule(model.residual_schedule)
    check_boosting_stop(model.boosting_stop)
    check(_MEMBER_RULES)
    window = model.trainable_members > 1
    refuse_with_window(
        window and model.residual_target != "bellman",
        f"residual_target={model.residual_target!r}",
        "each member of the window fits the Bellman residual of the members before it (the chain), while target "
        "differences need frozen members; use residual_target='bellman' or trainable_members=1",
    )
    check(_CONSOLIDATION_RULES)
    refuse_with_window(
        window and model.consolidate_every is not None,
        f"consolidate_every={model.consolidate_every!r}",
        "a consolidation distils frozen members, and the window's members still train; use consolidate_every=None or "
        "trainable_members=1",
    )
    check(_BUDGET_RULES)


def check_tau(
    tau: Any, shrinkage: Any, residual_schedule: Any = None, trainable_members: Any = 1, residual_target: Any = "bellman"
) -> None:
    """
    ``tau``, the fraction of the residual that a merge moves into the target (``Q^T <- Q^T + tau * Q^R``, the
    residual keeping ``(1 - tau) * Q^R``): SB3's soft update in function space.

    :param tau: The model's ``tau``, in ``[0, 1]``
    :param shrinkage: The policy's ``shrinkage`` (only one of the two may differ from 1)
    :param residual_schedule: The model's ``residual_schedule`` (``None`` with ``tau < 1``: a schedule replaces the
        residual that a soft merge keeps)
    :param trainable_members: The model's ``trainable_members`` (1 with ``tau < 1``: the window's members are merged
        whole)
    :param residual_target: The model's ``residual_target`` (``"bellman"`` with ``tau < 1``: a target difference
        needs each member merged whole)
    :raises ValueError: Naming the option and the allowed values
    """
    if not (is_number(tau) and 0.0 <= tau <= 1.0):
        raise ValueError(
            "BDQN: tau must be a number in [0, 1] (the fraction of the residual that a merge moves into the target: "
            f"Q^T <- Q^T + tau * Q^R; 1, the default, is the thesis' merge; 0 keeps the target), got {tau!r}"
        )
    if tau != 1.0 and shrinkage != 1.0:
        raise ValueError(
            f"BDQN: tau={tau!r} and shrinkage={shrinkage!r} cannot both differ from 1: shrinkage discards (1 - nu) * Q^R at "
            "each merge and starts a new residual, tau < 1 keeps (1 - tau) * Q^R in the residual; set one of them"
        )
    if tau != 1.0 and residual_schedule is not None:
        raise ValueError(
            f"BDQN: tau={tau!r} needs residual_schedule=None: a merge with tau < 1 keeps the residual, which a "
            "residual_schedule would replace"
        )
    if tau != 1.0 and trainable_members != 1:
        raise ValueError(
            f"BDQN: tau={tau!r} needs trainable_members=1 (got {trainable_members!r}): the corrective window takes each "
            "merged residual whole"
        )
    if tau != 1.0 and residual_target != "bellman":
        raise ValueError(
            f"BDQN: tau={tau!r} needs residual_target='bellman' (got {residual_target!r}): a target difference "
            "needs the previous target, which a residual kept in part after its merge does not give"
        )


def check_residual_options(residual_init: str, shrinkage: float) -> None:
    """
    :param residual_init: How a new residual starts, one of :data:`RESIDUAL_INITS`
    :param shrinkage: The step size of a merge, in ``(0, 1]``
    :raises ValueError: Naming the option and the allowed values
    """
    if residual_init not in RESIDUAL_INITS:
        raise ValueError(f"residual_init must be one of {RESIDUAL_INITS}, got {residual_init!r}")
    if not (is_number(shrinkage) and 0.0 < shrinkage <= 1.0):
        raise ValueError(f"shrinkage must be a number in (0, 1], got {shrinkage!r}")


def check_net_arch(net_arch: list[int]) -> None:
    """
    :param net_arch: The hidden layer sizes of the residual and of every member
    :raises ValueError: Unless every size is a positive integer
    """
    if any(not isinstance(size, int) or size <= 0 for size in net_arch):
        raise ValueError(f"net_arch must be a list of positive layer sizes, got {net_arch!r}")


def check_layer_norm(layer_norm: Any, net_arch: list[int]) -> None:
    """
    :param layer_norm: Whether the members have a ``LayerNorm`` after each hidden layer, a bool
    :param net_arch: The members' hidden layer sizes (``layer_norm=True`` needs at least one)
    :raises ValueError: Naming ``layer_norm`` and the allowed values
    """
    if not isinstance(layer_norm, (bool, np.bool_)):
        raise ValueError(f"layer_norm must be a bool (True: a LayerNorm after each hidden layer), got {layer_norm!r}")
    if layer_norm and not net_arch:
        raise ValueError("layer_norm=True needs at least one hidden layer (net_arch=[] has none to normalise)")


def check_spaces(observation_space: spaces.Space[Any], action_space: spaces.Space[Any], images: bool = False) -> None:
    """
    Clear errors for spaces BDQN cannot handle (SB3 would fail later or silently).

    :param observation_space: Observation space
    :param action_space: Action space
    :param images: Whether the policy takes image observations (``CnnPolicy``, ``MultiInputPolicy``); an ``MlpPolicy``
        (``FlattenExtractor``) does not

    Each refusal is an ``UnsupportedSpaceError`` (a ``ValueError`` that is also an ``AssertionError``).
    """
    check_discrete_actions(action_space, "BDQN")
    obs_spaces = observation_space.spaces.values() if isinstance(observation_space, spaces.Dict) else [observation_space]
    for space in obs_spaces:
        if not images and is_image_space(space, check_channels=False):
            raise UnsupportedSpaceError(
                f"BDQN's MlpPolicy does not take image observations (got {space}): use policy='CnnPolicy' "
                "(a fused ensemble of per-member CNNs), or flatten the observation with a wrapper."
            )


def check_cnn_policy(
    observation_space: spaces.Space[Any],
    features_extractor_class: type[BaseFeaturesExtractor],
    features_extractor_kwargs: dict[str, Any] | None,
    normalize_images: bool,
    share_features_extractor: Any,
) -> None:
    """
    Check the options of ``CnnPolicy`` (:class:`~sb3_bdqn.bdqn.policies.CnnBoostedQPolicy`).

    :param observation_space: Observation space
    :param features_extractor_class: The members' features extractor (a ``NatureCNN`` needs image observations)
    :param features_extractor_kwargs: Its keyword arguments (``normalized_image``)
    :param normalize_images: The policy's ``normalize_images`` (``False``: the images are already normalized)
    :param share_features_extractor: A bool
    :raises ValueError: For a ``share_features_extractor`` that is not a bool; an ``UnsupportedSpaceError`` for a
        ``NatureCNN`` on observations that are not images
    """
    if not isinstance(share_features_extractor, (bool, np.bool_)):
        raise ValueError(f"share_features_extractor must be a bool, got {share_features_extractor!r}")
    # As SB3's policies: normalize_images=False means the images are already normalized (any dtype and bounds)
    normalized_image = bool((features_extractor_kwargs or {}).get("normalized_image")) or not normalize_images
    if issubclass(features_extractor_class, NatureCNN) and not is_image_space(
        observation_space, check_channels=False, normalized_image=normalized_image
    ):
        raise UnsupportedSpaceError(
            f"BDQN's CnnPolicy with features_extractor_class={features_extractor_class.__name__} needs image observations "
            f"(uint8 in [0, 255], shape [channels, height, width] or [height, width, channels]), got {observation_space}; "
            "for images that are already normalized (e.g. float) pass policy_kwargs=dict(normalize_images=False); "
            "use MlpPolicy for vectors or MultiInputPolicy for Dict observations"
        )


def check_trainable_extractor(features_extractor: BaseFeaturesExtractor) -> None:
    """
    :param features_extractor: The features extractor of ``CnnPolicy``'s residual
    :raises ValueError: If it has no trainable parameters (it is part of every member)
    """
    if not any(param.requires_grad for param in features_extractor.parameters()):
        raise ValueError(
            f"BDQN's CnnPolicy needs a features extractor with trainable parameters, got "
            f"{type(features_extractor).__name__}; use MlpPolicy"
        )


def takes_images(policy_class: type, policy_kwargs: dict[str, Any]) -> bool:
    """Whether a policy class with these keyword arguments takes image observations (its extractor is not a flatten)."""
    parameter = inspect.signature(policy_class).parameters.get("features_extractor_class")
    default = FlattenExtractor if parameter is None else parameter.default
    return policy_kwargs.get("features_extractor_class", default) is not FlattenExtractor


class NoMergeWarning(UserWarning):
    """``learn`` cannot merge any residual within its steps (:func:`warn_no_merge`)."""


def _no_merge_reason(model: Any, steps: int, start: int) -> str | None:
    """What keeps ``learn`` (``steps`` environment steps from step ``start``) from any merge; ``None`` if one can happen."""
    n_envs, interval_steps = int(model.n_envs), int(model.target_update_interval)
    boosting = model._boosting
    if model.gradient_steps == 0 and boosting.updates == 0:
        return (
            "gradient_steps=0 collects transitions only: the residual gets no gradient step, and an untrained residual "
            "is not merged. Set gradient_steps >= 1 (or -1: as many as environment steps)"
        )
    frequency, unit = model.train_freq.frequency, model.train_freq.unit.value
    if unit != "step":
        return None  # rollouts of whole episodes: their lengths are not known in advance
    # env.step calls of this learn: whole rollouts of train_freq calls until the steps are done
    step_calls = -(-steps // n_envs)
    calls = -(-step_calls // frequency) * frequency
    interval = max(interval_steps // n_envs, 1)
    first = interval - model._n_calls % interval  # calls until the next scheduled merge
    if first > calls:
        return (
            f"target_update_interval={interval_steps} schedules the next merge at step {start + first * n_envs}, beyond "
            f"the {calls * n_envs} steps of this learn (to step {start + calls * n_envs}). Set target_update_interval <= "
            f"{steps}, or learn for more steps"
        )
    if boosting.updates > 0:
        return None  # the residual already trained merges at the next scheduled merge
    last = first + (calls - first) // interval * interval  # the call of the last scheduled merge
    # the first gradient step follows the first rollout that ends after step learning_starts (and after step 0)
    rollouts = max(1, (int(model.learning_starts) - start) // (frequency * n_envs) + 1)
    if rollouts * frequency < last:
        return None
    trained_by = (last - 1) // frequency * frequency  # the last rollout end before the last merge
    fix = (
        f"Set learning_starts < {start + trained_by * n_envs}"
        if trained_by > 0
        else f"Set train_freq < {last} (a gradient step before the merge)"
    )
    cause = f"learning_starts={model.learning_starts}" if rollouts > 1 else f"train_freq={frequency}"
    return (
        f"{cause} puts the first gradient step after step "
        f"{start + rollouts * frequency * n_envs}, not before the last merge this learn schedules (at step "
        f"{start + last * n_envs}), and an untrained residual is not merged. {fix}, a smaller target_update_interval, "
        "or learn for more steps"
    )


def warn_no_merge(model: Any, total_timesteps: int, reset_num_timesteps: bool) -> None:
    """
    Warn (:class:`NoMergeWarning`, at the caller of ``learn``) when ``learn(total_timesteps)`` cannot merge any residual,
    and say what to change: ``gradient_steps=0`` (nothing trains), a ``target_update_interval`` beyond the steps of
    ``learn`` (no merge is scheduled, e.g. DQN's default of 10,000 on a 3,000-step run), or a ``learning_starts`` that
    puts the first gradient step after the last scheduled merge (an untrained residual is not merged). No warning where
    merging has ended by design (``max_members`` reached, ``boosting_stop``), nor for ``learn(0)``; with
    ``train_freq`` in episodes only ``gradient_steps=0`` is known in advance.

    :param model: The BDQN model (its options, ``num_timesteps``, the merge counter ``_n_calls``, ``_boosting``)
    :param total_timesteps: ``learn``'s steps
    :param reset_num_timesteps: ``learn``'s ``reset_num_timesteps`` (whether the steps start from 0)
    """
    steps = int(total_timesteps)
    if steps <= 0 or model._boosting.stopped_at is not None:
        return
    if model.max_members is not None and model.n_members >= model.max_members:
        return
    start = 0 if reset_num_timesteps else int(model.num_timesteps)
    reason = _no_merge_reason(model, steps, start)
    if reason is not None:
        warnings.warn(
            f"BDQN: learn({total_timesteps}) cannot merge any residual, so no member is added: {reason}",
            NoMergeWarning,
            stacklevel=3,
        )
