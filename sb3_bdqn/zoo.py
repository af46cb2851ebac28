"""
RL Zoo integration: this package's algorithms, their Optuna search space and hyperparameter files, registered with
``rl_zoo3`` through its public tables (``rl_zoo3.ALGOS``, ``rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER`` and
``HYPERPARAMS_CONVERTER``).

The ``sb3-bdqn`` command (:mod:`sb3_bdqn.cli`) calls :func:`register_zoo` and then runs RL Zoo's own command line.
From Python, the same works with Zoo's scripts::

    from sb3_bdqn.zoo import register_zoo

    register_zoo()  # now "bdqn" is an RL Zoo algorithm key

Importing this module imports ``rl_zoo3`` (slow, and it patches Gymnasium's ``TimeLimit``); ``import sb3_bdqn`` does
not.
"""

import importlib
import re
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NamedTuple, cast

import optuna
import rl_zoo3  # noqa: F401  (Zoo's Gymnasium patches, as for Zoo's own commands)
import yaml
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
from rl_zoo3.utils import ALGOS
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.utils import ConstantSchedule

from sb3_bdqn.envs import LUNAR_LANDER_EVAL_MAX_EPISODE_STEPS, LUNAR_LANDER_ID, MOUNTAIN_CAR_ID
from sb3_bdqn.zoo_config import hyperparams_dir

__all__ = [
    "BDQN_SEARCH_SPACE",
    "BOOSTING_CHOICES",
    "EVAL_ENV_KWARGS",
    "MOUNTAIN_CAR_EVAL_MAX_EPISODE_STEPS",
    "ZOO_ALGORITHMS",
    "ReplayFreeLoader",
    "ZooAlgorithm",
    "checkpoint_replay_buffer",
    "convert_bdqn_params",
    "default_config",
    "last_checkpoint",
    "register_zoo",
    "replay_free_loading",
    "resolve_trained_agent",
    "resumable_checkpoints",
    "sample_bdqn_params",
    "sample_dqn_baseline_params",
]

#: ``(trial, n_actions, n_envs, additional_args) -> hyperparameters``, the signature of RL Zoo's samplers.
Sampler = Callable[[optuna.Trial, int, int, dict[str, Any]], dict[str, Any]]
#: ``trial.params -> hyperparameters``, the signature of RL Zoo's converters (used by ``--trial-id``).
Converter = Callable[[dict[str, Any]], dict[str, Any]]

#: Search space shared by :func:`sample_dqn_baseline_params` and :func:`sample_bdqn_params`: ``name: (low, high)``,
#: sampled log-uniformly (``batch_size_pow`` uniformly). Thesis values for reference: hidden 2-200, C 50-10,000,
#: learning rate 0.001-0.003, batch 16-400, 1 - gamma 0.001-0.05, decay 0.00002-0.0005 (Table 4.1, section 4.2).
BDQN_SEARCH_SPACE: dict[str, tuple[float, float]] = {
    "n_hidden": (2, 256),
    "target_update_interval": (50, 20_000),
    "learning_rate": (1e-4, 1e-2),
    "batch_size_pow": (4, 9),  # 16 to 512 (uniform over the exponent)
    "one_minus_gamma": (5e-4, 0.1),
    "exploration_decay": (1e-6, 1e-2),
}

#: The choices of :func:`sample_bdqn_params`'s boosting dimensions (categorical): how each residual is made, fitted
#: and merged. ``gradient_ratio`` is the number of gradient steps per environment step (``gradient_steps =
#: max(1, round(train_freq * gradient_ratio))``); ``max_members`` ``None`` is no limit; ``consolidate_every`` ``None`` is
#: no consolidation.
BOOSTING_CHOICES: dict[str, list[Any]] = {
    "n_layers": [1, 2],
    "train_freq": [1, 4, 16, 64, 256],
    "gradient_ratio": [0.25, 0.5, 1.0, 2.0, 4.0],
    "residual_init": ["zero_output", "default", "warm_start"],
    "reset_optimizer": [True, False],
    "shrinkage": [0.25, 0.5, 1.0],
    "max_members": [None, 50, 100, 200, 400],
    "residual_target": ["bellman", "target_difference"],
    "merge_trigger": ["steps", "fit"],
    "merge_fit_threshold": [0.25, 0.5, 0.75],
    "merge_max_periods": [2, 4, 8],
    "layer_norm": [False, True],
    "trainable_members": [1, 2, 3],
    "consolidate_every": [None, 10, 25],
}
#: The dimensions of :data:`BOOSTING_CHOICES` sampled only where the others allow them: ``trainable_members`` with
#: ``residual_target="bellman"`` and no consolidation (otherwise the model's default, 1)
CONDITIONAL_CHOICES = frozenset({"trainable_members"})

#: Sampled parameters that become keyword arguments of the policy (``policy_kwargs``)
_POLICY_PARAMS = ("residual_init", "reset_optimizer", "shrinkage", "layer_norm")


def convert_bdqn_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """
    Turn the parameters of a trial of :func:`sample_bdqn_params` or :func:`sample_dqn_baseline_params` into
    constructor keyword arguments (RL Zoo's ``HYPERPARAMS_CONVERTER``, also used to train with
    ``--storage ... --study-name ... --trial-id N``).

    ``n_hidden`` (and ``n_layers``, default 1) becomes ``policy_kwargs=dict(net_arch=[n_hidden] * n_layers)``
    (one hidden layer is the thesis' model, section 4.1.1), and ``residual_init``, ``reset_optimizer``,
    ``shrinkage`` and ``layer_norm`` join it: the sampled ``policy_kwargs`` replace the file's. ``batch_size_pow`` becomes
    ``batch_size`` and ``learning_starts`` (learning starts once one batch is collected, section 4.2);
    ``one_minus_gamma`` becomes ``gamma``; a sampled ``exploration_decay`` selects the exponential schedule;
    ``gradient_ratio`` becomes ``gradient_steps = max(1, round(train_freq * gradient_ratio))`` (``train_freq``
    sampled too).

    :param sampled_params: ``trial.params``
    :return: Keyword arguments for the algorithm's constructor
    """
    hyperparams = dict(sampled_params)
    if "one_minus_gamma" in hyperparams:
        hyperparams["gamma"] = 1.0 - hyperparams.pop("one_minus_gamma")
    if "batch_size_pow" in hyperparams:
        hyperparams["batch_size"] = 2 ** int(hyperparams.pop("batch_size_pow"))
        hyperparams["learning_starts"] = hyperparams["batch_size"]
    policy_kwargs: dict[str, Any] = {}
    n_layers = int(hyperparams.pop("n_layers", 1))
    if "n_hidden" in hyperparams:
        policy_kwargs["net_arch"] = [int(hyperparams.pop("n_hidden"))] * n_layers
    for name in _POLICY_PARAMS:
        if name in hyperparams:
            policy_kwargs[name] = hyperparams.pop(name)
    if policy_kwargs:
        hyperparams["policy_kwargs"] = policy_kwargs
    if "exploration_decay" in hyperparams:
        hyperparams["exploration_schedule_type"] = "exponential"
    if "gradient_ratio" in hyperparams:
        ratio = float(hyperparams.pop("gradient_ratio"))
        if "train_freq" not in hyperparams:
            raise ValueError("convert_bdqn_params: gradient_ratio needs train_freq among the sampled parameters")
        hyperparams["gradient_steps"] = max(1, round(int(hyperparams["train_freq"]) * ratio))
    return hyperparams


def _sample_shared(trial: optuna.Trial) -> dict[str, Any]:
    """The parameters of :data:`BDQN_SEARCH_SPACE` and ``double_q``, as ``trial.params`` holds them."""
    space = BDQN_SEARCH_SPACE
    return {
        "n_hidden": trial.suggest_int("n_hidden", *map(int, space["n_hidden"]), log=True),
        "target_update_interval": trial.suggest_int(
            "target_update_interval", *map(int, space["target_update_interval"]), log=True
        ),
        "learning_rate": trial.suggest_float("learning_rate", *space["learning_rate"], log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", *map(int, space["batch_size_pow"])),
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", *space["one_minus_gamma"], log=True),
        "exploration_decay": trial.suggest_float("exploration_decay", *space["exploration_decay"], log=True),
        "double_q": trial.suggest_categorical("double_q", [False, True]),
    }


def _converted(trial: optuna.Trial, sampled: dict[str, Any]) -> dict[str, Any]:
    hyperparams = convert_bdqn_params(sampled)
    # Shown in the study's report, as RL Zoo does for its own samplers
    trial.set_user_attr("gamma", hyperparams["gamma"])
    trial.set_user_attr("batch_size", hyperparams["batch_size"])
    if "gradient_steps" in hyperparams:
        trial.set_user_attr("gradient_steps", hyperparams["gradient_steps"])
    return hyperparams


def sample_dqn_baseline_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """
    Optuna sampler for ``dqn_baseline`` (RL Zoo's ``HYPERPARAMS_SAMPLER`` for ``--algo dqn_baseline -optimize``): the
    hidden size of the one hidden layer, the target update interval, the learning rate, the batch size, gamma, the
    decay of the thesis' exponential exploration schedule and ``double_q``; see :data:`BDQN_SEARCH_SPACE` for the
    ranges. The other hyperparameters come from the file's block.

    :param trial: The Optuna trial
    :param n_actions: Size of a continuous action space (unused: the actions are discrete)
    :param n_envs: Number of training environments (unused)
    :param additional_args: RL Zoo's extra arguments (unused)
    :return: Keyword arguments for the constructor (see :func:`convert_bdqn_params`)
    """
    return _converted(trial, _sample_shared(trial))


def sample_bdqn_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]) -> dict[str, Any]:
    """
    Optuna sampler for BDQN (RL Zoo's ``HYPERPARAMS_SAMPLER`` for ``--algo bdqn -optimize``): what
    :func:`sample_dqn_baseline_params` samples (with ``target_update_interval`` the boosting interval C), plus the
    dimensions of boosting in :data:`BOOSTING_CHOICES`: the residual's depth (``n_layers`` hidden layers of
    ``n_hidden``), how often it trains and how many gradient steps it takes per environment step (``train_freq``,
    ``gradient_ratio``), how each residual starts (``residual_init``, including ``warm_start``), whether the optimizer
    state starts afresh with each residual (``reset_optimizer``), the merge's step size (``shrinkage``), a cap on
    the number of merges (``max_members``), what each residual fits (``residual_target``), when it is merged
    (``merge_trigger``, with ``merge_fit_threshold`` and ``merge_max_periods``), a LayerNorm in each member's hidden
    layers (``layer_norm``), the corrective window (``trainable_members``, sampled only with ``"bellman"`` residuals
    and no consolidation: ``CONDITIONAL_CHOICES``) and consolidation (``consolidate_every``). The other
    hyperparameters come from the file's block.

    :param trial: The Optuna trial
    :param n_actions: Size of a continuous action space (unused: BDQN's actions are discrete)
    :param n_envs: Number of training environments (unused)
    :param additional_args: RL Zoo's extra arguments (unused)
    :return: Keyword arguments for the constructor (see :func:`convert_bdqn_params`)
    """
    sampled = _sample_shared(trial)
    for name, choices in BOOSTING_CHOICES.items():
        if name not in CONDITIONAL_CHOICES:
            sampled[name] = trial.suggest_categorical(name, choices)
    if sampled["residual_target"] == "bellman" and sampled["consolidate_every"] is None:
        # the window's chain needs Bellman residuals and members that no consolidation replaces (the options' checks)
        sampled["trainable_members"] = trial.suggest_categorical("trainable_members", BOOSTING_CHOICES["trainable_members"])
    return _converted(trial, sampled)


class ZooAlgorithm(NamedTuple):
    """
    One algorithm of this package as RL Zoo sees it.

    :param algo_class: ``"module:Class"`` of the algorithm
    :param sampler: Its Optuna sampler (``-optimize``)
    :param converter: Turns a trial's parameters into hyperparameters (``--trial-id``)
    :param off_policy: Whether ``enjoy`` should load it without a full-size replay buffer
    """

    algo_class: str
    sampler: Sampler = sample_bdqn_params
    converter: Converter = convert_bdqn_params
    off_policy: bool = True

    def load_class(self) -> type[BaseAlgorithm]:
        """:return: The algorithm class named by ``algo_class``"""
        module_name, _, class_name = self.algo_class.partition(":")
        return cast(type[BaseAlgorithm], getattr(importlib.import_module(module_name), class_name))


#: This package's algorithms under their RL Zoo keys (``--algo KEY``), each with ``hyperparams/KEY.yml`` as its
#: default configuration. SB3's and sb3-contrib's keys keep their meaning (``dqn`` is SB3's DQN). Both algorithms
#: speak DQN's vocabulary plus ``double_q`` and the exponential schedule, so they share that part of the search; BDQN's
#: sampler adds the dimensions of boosting. Registering another algorithm is one line here (plus its
#: ``hyperparams/KEY.yml``).
ZOO_ALGORITHMS: dict[str, ZooAlgorithm] = {
    "bdqn": ZooAlgorithm("sb3_bdqn.bdqn:BDQN"),
    "dqn_baseline": ZooAlgorithm("sb3_bdqn.dqn:BaselineDQN", sampler=sample_dqn_baseline_params),
}

#: Greedy evaluation episodes on Mountain Car (no time limit while training) are cut after this many steps,
#: so that ``train``'s evaluation cannot loop forever on a policy that never reaches the goal.
MOUNTAIN_CAR_EVAL_MAX_EPISODE_STEPS = 1000

#: ``--eval-env-kwargs`` that ``sb3-bdqn train`` adds for these env ids when none are given: Lunar Lander is
#: evaluated for at most 500 steps (thesis section 4.2.4), Mountain Car for at most
#: :data:`MOUNTAIN_CAR_EVAL_MAX_EPISODE_STEPS` (the thesis did not evaluate there).
EVAL_ENV_KWARGS: dict[str, dict[str, Any]] = {
    LUNAR_LANDER_ID: {"max_episode_steps": LUNAR_LANDER_EVAL_MAX_EPISODE_STEPS},
    MOUNTAIN_CAR_ID: {"max_episode_steps": MOUNTAIN_CAR_EVAL_MAX_EPISODE_STEPS},
}


def register_zoo() -> None:
    """
    Register :data:`ZOO_ALGORITHMS` with RL Zoo: the classes in ``rl_zoo3.ALGOS`` (the table behind ``--algo``),
    their samplers and converters in ``rl_zoo3.hyperparams_opt``. Calling it again changes nothing.

    :raises ValueError: If a key is already taken by another algorithm
    """
    # RL Zoo's tables, typed by their signatures (mypy infers them from their first entries)
    samplers = cast(dict[str, Sampler], HYPERPARAMS_SAMPLER)
    converters = cast(dict[str, Converter], HYPERPARAMS_CONVERTER)
    for key, entry in ZOO_ALGORITHMS.items():
        algo_class = entry.load_class()
        if ALGOS.get(key, algo_class) is not algo_class:
            raise ValueError(f"RL Zoo algorithm key {key!r} is already taken by {ALGOS[key]}")
        ALGOS[key] = algo_class
        samplers[key] = entry.sampler
        converters[key] = entry.converter


def _env_ids_in(path: Path) -> frozenset[str]:
    with open(path) as file:
        return frozenset(yaml.safe_load(file) or {})


def default_config(algo: str, env_id: str | None = None) -> Path | None:
    """
    The hyperparameter file that ``sb3-bdqn train`` gives RL Zoo when no ``-conf`` is passed.

    For this package's keys it is ``hyperparams/{algo}.yml``. For a key of RL Zoo that also has a file here
    (``dqn``: SB3's DQN with thesis values), this package's file is used for the env ids it has a block for and
    RL Zoo's own file for every other id.

    :param algo: RL Zoo algorithm key
    :param env_id: Environment id
    :return: The file, or ``None`` for RL Zoo's default
    """
    path = hyperparams_dir() / f"{algo}.yml"
    if not path.is_file():
        return None
    if algo in ZOO_ALGORITHMS or (env_id is not None and env_id in _env_ids_in(path)):
        return path
    return None


class ReplayFreeLoader:
    """
    Stands in for an off-policy algorithm class in ``rl_zoo3.ALGOS`` while ``enjoy`` runs: ``load`` passes
    ``buffer_size=1`` and ``optimize_memory_usage=False``, as RL Zoo's ``enjoy`` does for its own off-policy
    algorithms, so that no full-size replay buffer is allocated to watch an agent. It returns an instance of the
    real class.

    :param algo_class: The algorithm class
    """

    def __init__(self, algo_class: type[BaseAlgorithm]) -> None:
        self.algo_class = algo_class

    def load(self, path: str | Path, **kwargs: Any) -> BaseAlgorithm:
        """
        :param path: The saved model (``.zip``)
        :param kwargs: Passed on to ``algo_class.load``
        :return: The model, with a replay buffer of one transition
        """
        kwargs.setdefault("buffer_size", 1)
        kwargs.setdefault("optimize_memory_usage", False)
        custom_objects = dict(kwargs.get("custom_objects") or {})
        if custom_objects.get("learning_rate") == 0:
            # RL Zoo's enjoy replaces the learning rate by 0.0, which BDQN's checks reject as a number;
            # the same rate as a schedule passes (nothing is trained here)
            custom_objects["learning_rate"] = ConstantSchedule(0.0)
            kwargs["custom_objects"] = custom_objects
        return self.algo_class.load(path, **kwargs)


@contextmanager
def replay_free_loading() -> Iterator[None]:
    """
    Within this context, ``rl_zoo3.ALGOS`` holds a :class:`ReplayFreeLoader` for each off-policy algorithm of this
    package (what ``sb3-bdqn enjoy`` uses); the classes are restored on exit. Call :func:`register_zoo` first.
    """
    saved = {key: ALGOS[key] for key, entry in ZOO_ALGORITHMS.items() if entry.off_policy and key in ALGOS}
    try:
        for key, algo_class in saved.items():
            ALGOS[key] = cast(type[BaseAlgorithm], ReplayFreeLoader(algo_class))
        yield
    finally:
        ALGOS.update(saved)


#: SB3's ``CheckpointCallback`` names: ``{prefix}_{n}_steps.zip`` and ``{prefix}_replay_buffer_{n}_steps.pkl``.
_CHECKPOINT = re.compile(r"^(?P<prefix>.+)_(?P<steps>\d+)_steps\.zip$")


def checkpoint_replay_buffer(model_path: str | Path) -> Path | None:
    """
    The replay buffer that SB3's ``CheckpointCallback`` saved with a checkpoint.

    :param model_path: A checkpoint ``{prefix}_{n}_steps.zip``
    :return: ``{prefix}_replay_buffer_{n}_steps.pkl`` next to it, or ``None`` if there is none (or the name is not a
        checkpoint's)
    """
    path = Path(model_path)
    match = _CHECKPOINT.match(path.name)
    if match is None:
        return None
    buffer_path = path.with_name(f"{match['prefix']}_replay_buffer_{match['steps']}_steps.pkl")
    return buffer_path if buffer_path.is_file() else None


def last_checkpoint(folder: str | Path, prefix: str = "rl_model", with_replay_buffer: bool = True) -> Path | None:
    """
    The newest complete checkpoint of a run folder, to resume from with ``sb3-bdqn train -i``: the
    ``{prefix}_{n}_steps.zip`` of largest ``n`` (with its replay buffer, when ``with_replay_buffer``). A checkpoint
    is written model first, replay buffer second, each atomically, so a run killed between the two has a newest model
    without a buffer: it is skipped.

    :param folder: The run folder (RL Zoo's ``logs/{algo}/{env}_{n}``)
    :param prefix: The checkpoints' ``name_prefix`` (RL Zoo's is ``rl_model``)
    :param with_replay_buffer: Only checkpoints whose replay buffer was saved too
    :return: The model file, or ``None`` if there is none
    """
    candidates = []
    for path in Path(folder).glob(f"{prefix}_*_steps.zip"):
        match = _CHECKPOINT.match(path.name)
        if match is None or match["prefix"] != prefix:
            continue
        if with_replay_buffer and checkpoint_replay_buffer(path) is None:
            continue
        candidates.append((int(match["steps"]), path))
    return max(candidates)[1] if candidates else None


def _missing_replay_buffer(model_path: Path) -> Path | None:
    """The replay buffer file that a checkpoint ``{prefix}_{n}_steps.zip`` lacks (``None``: not a checkpoint, or complete)."""
    match = _CHECKPOINT.match(model_path.name)
    if match is None or checkpoint_replay_buffer(model_path) is not None:
        return None
    return model_path.with_name(f"{match['prefix']}_replay_buffer_{match['steps']}_steps.pkl")


def resolve_trained_agent(path: str | Path) -> Path:
    """
    The model that ``sb3-bdqn train -i PATH`` resumes from. A run folder gives its newest checkpoint saved with its
    replay buffer (:func:`last_checkpoint`). A checkpoint ``{prefix}_{n}_steps.zip`` whose replay buffer file is
    missing (a run killed between the two writes) gives, with a warning naming the missing file, the newest checkpoint
    of its folder that has both, or itself with a warning that training resumes with an EMPTY replay buffer. Any other
    path is returned as it is.

    :param path: What the user passed to ``-i``
    :return: The model file to resume from
    :raises SystemExit: For a folder without any complete checkpoint
    """
    path = Path(path)
    if path.is_dir():
        found = last_checkpoint(path)
        if found is None:
            raise SystemExit(
                f"{path}: no rl_model_N_steps.zip saved with its replay buffer (rl_model_replay_buffer_N_steps.pkl)"
            )
        return found
    missing = _missing_replay_buffer(path)
    if missing is None:
        return path
    match = _CHECKPOINT.match(path.name)
    assert match is not None
    complete = last_checkpoint(path.parent, match["prefix"])
    if complete is not None:
        warnings.warn(
            f"{missing} is missing (the run stopped between the model and its replay buffer?): resuming from "
            f"{complete}, the newest checkpoint saved with its replay buffer",
            stacklevel=2,
        )
        return complete
    warnings.warn(f"{missing} is missing: resuming from {path} with an EMPTY replay buffer", stacklevel=2)
    return path


@contextmanager
def resumable_checkpoints() -> Iterator[None]:
    """
    Within this context (what ``sb3-bdqn train`` uses), RL Zoo's periodic checkpoints (``--save-freq``) save the
    replay buffer too when ``--save-replay-buffer`` is given (SB3's ``CheckpointCallback`` with
    ``save_replay_buffer=True``: ``rl_model_replay_buffer_{n}_steps.pkl`` next to ``rl_model_{n}_steps.zip``), and
    ``-i .../rl_model_{n}_steps.zip`` loads that buffer (RL Zoo itself only loads the ``replay_buffer.pkl`` that a
    finished run writes), so that a run killed at any moment resumes from its last checkpoint with its replay buffer.
    RL Zoo's ``ExperimentManager`` is restored on exit.
    """
    create_callbacks = ExperimentManager.create_callbacks
    load_pretrained_agent = ExperimentManager._load_pretrained_agent

    def create_callbacks_saving_buffers(self: ExperimentManager) -> None:
        create_callbacks(self)
        for callback in self.callbacks:
            if isinstance(callback, CheckpointCallback) and self.save_replay_buffer:
                callback.save_replay_buffer = True

    def load_pretrained_agent_with_its_buffer(self: ExperimentManager, hyperparams: dict[str, Any], env: VecEnv) -> Any:
        model = load_pretrained_agent(self, hyperparams, env)
        buffer_path = checkpoint_replay_buffer(self.trained_agent)
        missing = _missing_replay_buffer(Path(self.trained_agent))
        if missing is not None:
            warnings.warn(f"{missing} is missing: resuming from {self.trained_agent} with an EMPTY replay buffer")
        if buffer_path is not None and hasattr(model, "load_replay_buffer"):
            print(f"Loading replay buffer of the checkpoint: {buffer_path}")
            model.load_replay_buffer(buffer_path, truncate_last_traj=self.truncate_last_trajectory)
        return model

    ExperimentManager.create_callbacks = create_callbacks_saving_buffers  # type: ignore[method-assign]
    ExperimentManager._load_pretrained_agent = load_pretrained_agent_with_its_buffer  # type: ignore[method-assign]
    try:
        yield
    finally:
        ExperimentManager.create_callbacks = create_callbacks  # type: ignore[method-assign]
        ExperimentManager._load_pretrained_agent = load_pretrained_agent  # type: ignore[method-assign]
