"""
Run specs for the thesis' evaluation protocol: :class:`RunSpec` names one training run (the algorithm's Zoo key,
``"bdqn"`` or ``"dqn_baseline"``, the environment, hyperparameter overrides of the Zoo block, the seed, the number of
boosting iterations and the evaluation settings); its :attr:`RunSpec.run_id` is derived from all of these (not from
the ``variant`` label), so the same run requested by two parts of a study runs once. :func:`resolve_hyperparams`
gives the Zoo block and the constructor arguments a run resolves to, :func:`settings_digest` a digest of them.
:class:`Experiment` names the runs of one experiment of ``python -m research`` per profile and its report
(the experiments: :mod:`~research.harness.registry`).

The other rooms of the runner: :mod:`~research.harness.execution` (one run: training and the scores after every
iteration), :mod:`~research.harness.backends` (many runs in local processes or Ray tasks, their files),
:mod:`~research.harness.statistics` (per-run metrics, means over seeds, bootstrap intervals) and
:mod:`~research.report.plots`.
"""

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_bdqn.envs import PENDULUM_SWING_UP_ID
from sb3_bdqn.zoo_config import load_hyperparams, model_kwargs, schedules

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
        ``Q~``, DQN's online network) on a ``G x G`` grid of angle and angular velocity
        (:data:`~research.harness.execution.VALUE_GRID_RANGES`) at every evaluation point, saved in
        ``runs/<run_id>.npz`` (:func:`~research.harness.execution.load_values`)
    :param eval_every: Evaluate every this many environment steps (of all training environments together) for
        ``max_steps`` steps (``None``: the block's ``n_timesteps``), one row per evaluation, instead of once per
        iteration; the only mode in which the block may step several training environments (``n_envs``), and then
        a multiple of ``n_envs``
    :param eval_env_kwargs: Keyword arguments of ``gym.make`` for the evaluation environments only, on top of
        ``env_kwargs`` (e.g. ``max_episode_steps=500`` for Lunar Lander's evaluation episodes)
    :param final_eval_episodes: Greedy evaluations of the final model, one per entry, over that many episodes
        (unscaled returns, :func:`~research.harness.execution.load_final_evaluations`): on as many evaluation
        environments as the first entry, environment ``i`` seeded ``seed + final_eval_seed_offset + i``; every entry
        is a multiple of the first, so a longer evaluation extends the first one (the same environments, more
        episodes each)
    :param final_eval_seed_offset: Offset of the seeds of the final evaluations' environments
    :param save_model: Save the final model as ``runs/<run_id>.zip`` (SB3's ``save``, no replay buffer;
        :func:`~research.harness.execution.load_model`)
    :param n_envs: Number of training environments stepped together (``None``: the block's ``n_envs``, default 1);
        more than one needs ``eval_every``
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
    eval_every: int | None = None
    eval_env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    final_eval_episodes: tuple[int, ...] = ()
    final_eval_seed_offset: int = 20_000
    save_model: bool = False
    n_envs: int | None = None

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.hidden is not None and (not isinstance(self.hidden, int) or self.hidden <= 0):
            raise ValueError(f"hidden must be a positive integer or None, got {self.hidden!r}")
        if not isinstance(self.n_iterations, int) or self.n_iterations <= 0:
            raise ValueError(f"n_iterations must be a positive integer, got {self.n_iterations!r}")
        if not isinstance(self.n_eval_episodes, int) or self.n_eval_episodes < 0:
            raise ValueError(f"n_eval_episodes must be a non-negative integer, got {self.n_eval_episodes!r}")
        for name in ("n_episodes", "max_steps", "eval_every", "n_envs"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value <= 0):
                raise ValueError(f"{name} must be a positive integer or None, got {value!r}")
        if self.n_episodes is not None and self.eval_every is not None:
            raise ValueError("n_episodes (a row per training episode) and eval_every (one per evaluation) exclude each other")
        if self.max_steps is not None and self.n_episodes is None and self.eval_every is None:
            raise ValueError("max_steps bounds a run of n_episodes episodes or one with eval_every; set one of them too")
        if not isinstance(self.value_grid, int) or self.value_grid < 0:
            raise ValueError(f"value_grid must be a non-negative integer, got {self.value_grid!r}")
        if self.value_grid and self.env_id != PENDULUM_SWING_UP_ID:
            raise ValueError(f"value_grid is defined for {PENDULUM_SWING_UP_ID} only, not {self.env_id!r}")
        self._check_final_evaluation()
        try:
            for name in ("overrides", "env_kwargs", "eval_env_kwargs"):
                json.dumps(dict(getattr(self, name)), sort_keys=True)
        except TypeError as error:
            raise ValueError(
                "overrides, env_kwargs and eval_env_kwargs must hold JSON values only (numbers, strings, None, lists, "
                f"dicts): {error}"
            ) from None

    def _check_final_evaluation(self) -> None:
        episodes = self.final_eval_episodes
        if not isinstance(episodes, (tuple, list)) or not all(isinstance(n, int) and n > 0 for n in episodes):
            raise ValueError(f"final_eval_episodes must be a tuple of positive integers, got {episodes!r}")
        if any(n % episodes[0] for n in episodes):
            raise ValueError(
                f"final_eval_episodes must be multiples of the first entry (the number of environments), got {episodes!r}"
            )
        # a tuple, whatever sequence was given: the spec stays hashable and its identity the same
        object.__setattr__(self, "final_eval_episodes", tuple(episodes))
        if not isinstance(self.final_eval_seed_offset, int):
            raise ValueError(f"final_eval_seed_offset must be an integer, got {self.final_eval_seed_offset!r}")
        if not isinstance(self.save_model, bool):
            raise ValueError(f"save_model must be True or False, got {self.save_model!r}")

    def identity(self) -> dict[str, Any]:
        """
        The fields that define the run (all but ``variant``), as JSON values. Fields added after the first release of
        the runner appear only where they differ from their defaults, so that earlier run ids stay valid.
        """
        data = asdict(self)
        data.pop("variant")
        data["overrides"] = dict(self.overrides)
        data["env_kwargs"] = dict(self.env_kwargs)
        data["eval_env_kwargs"] = dict(self.eval_env_kwargs)
        data["final_eval_episodes"] = list(self.final_eval_episodes)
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
_LATER_FIELDS: dict[str, Any] = dict(
    n_episodes=None,
    max_steps=None,
    env_kwargs={},
    eval_env_id=None,
    value_grid=0,
    eval_every=None,
    eval_env_kwargs={},
    final_eval_episodes=[],
    final_eval_seed_offset=20_000,
    save_model=False,
    n_envs=None,
)


def algo_class(algo: str) -> type[BaseAlgorithm]:
    """The algorithm class of a Zoo key of :data:`ALGOS`."""
    from sb3_bdqn import BDQN, BaselineDQN

    classes: dict[str, type[BaseAlgorithm]] = {"bdqn": BDQN, "dqn_baseline": BaselineDQN}
    return classes[algo]


def load_block(algo: str, env_id: str) -> tuple[dict[str, Any], str]:
    """
    The Zoo block of an algorithm and environment, as ``sb3-bdqn train --algo ALGO`` reads it:
    ``hyperparams/{algo}.yml`` has a block for every env id the experiments use.

    :param algo: Zoo key, one of :data:`ALGOS`
    :param env_id: Environment id
    :return: The block (as written, strings not evaluated) and the file it came from
    :raises KeyError: If the file has no block for ``env_id``
    """
    return load_hyperparams(algo, env_id), f"{algo}.yml"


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


# ------------------------------------------------------------------------------------------------------ experiments

#: The profiles of an experiment: ``full`` (the protocol its results are reported with), ``smoke`` (seconds)
PROFILES = ("smoke", "full")


@dataclass(frozen=True)
class Choice:
    """
    A setting that a study chose, and the seeds it was chosen on: an experiment that reports the setting reports it
    on other seeds (or on another environment), and says which seeds chose and which report.

    :param what: The setting, in words (e.g. the defaults of ``hyperparams/bdqn.yml``'s Pendulum block)
    :param study: The experiment (or the documentation page) that chose it
    :param env_id: The environment it was chosen on
    :param seeds: The seeds it was chosen on
    """

    what: str
    study: str
    env_id: str
    seeds: tuple[int, ...]

    def held_out(self, specs: Sequence[RunSpec]) -> bool:
        """Whether no run of ``specs`` is on this choice's environment with one of its seeds."""
        return not any(spec.env_id == self.env_id and spec.seed in self.seeds for spec in specs)

    def describe(self) -> dict[str, Any]:
        """The choice as JSON values (for ``summary.json``)."""
        return dict(what=self.what, study=self.study, env_id=self.env_id, seeds=list(self.seeds))


def seed_text(seeds: Sequence[int]) -> str:
    """``"0-9"`` for a run of consecutive seeds, else the seeds separated by commas (``"0, 1, 100"``)."""
    ordered = sorted(set(int(seed) for seed in seeds))
    if not ordered:
        return "none"
    if len(ordered) > 2 and ordered == list(range(ordered[0], ordered[-1] + 1)):
        return f"{ordered[0]}-{ordered[-1]}"
    return ", ".join(str(seed) for seed in ordered)


@dataclass(frozen=True)
class Context:
    """What a report needs besides the rows."""

    #: The experiment's folder (its figures and tables go there; the runs' files are in ``out.parent / "runs"``)
    out: Path
    #: ``"full"`` or ``"smoke"``
    profile: str
    #: The runs reported on (those of a follow-up included)
    specs: Sequence[RunSpec]
    #: The profile's settings
    settings: dict[str, Any]


#: ``settings, seeds, smoke -> runs``
Build = Callable[[dict[str, Any], Sequence[int], bool], list[RunSpec]]
#: ``rows of the first runs, settings, seeds, smoke -> further runs``
FollowUp = Callable[[pd.DataFrame, dict[str, Any], Sequence[int], bool], list[RunSpec]]
#: ``rows, context -> (summary table, headline numbers)`` (writes the figures)
Report = Callable[[pd.DataFrame, Context], tuple[pd.DataFrame, dict[str, Any]]]


class Experiment:
    """
    One experiment of ``python -m research`` (a thesis figure, or a study beyond the thesis): its runs per profile,
    the runs chosen from their results, if any, and its report.

    :param name: Command-line name
    :param figure: Thesis figure(s) it reproduces (``""`` for a study beyond the thesis)
    :param title: One line
    :param full: Settings of the full profile (the protocol its results are reported with); ``seeds`` is the number
        of seeds
    :param smoke: Settings of the smoke profile (seconds)
    :param build: ``settings, seeds, smoke -> runs``
    :param report: ``rows, context -> (summary table, headline numbers)`` (writes the figures)
    :param follow_up: ``rows, settings, seeds, smoke -> runs``: further runs chosen from the rows of the runs of
        ``build`` (e.g. a grid for the best variant), run after them; ``None`` for none
    :param page: The documentation page that reports its results
    :param out: The default output folder is ``runs/<out>-<profile>``
    :param publish: The files of its folder that the documentation shows: a glob pattern -> where it goes under
        the documentation folder (ending in ``/``: a folder, the names kept; else the new name of the one matching
        file)
    :param chosen: What studies chose among the settings it reports, on which seeds (:class:`Choice`); its profiles'
        ``first_seed`` (default 0) is the first of its reporting seeds
    :param data_columns: The columns of its per-run data file ``data.csv`` (one row per run and iteration, episode or
        evaluation; :func:`~research.harness.data.tidy_rows`), empty for none
    :param replaces: Files under the documentation folder that its published data replace (removed by
        :func:`~research.harness.registry.retire`)
    :param publish_runs: Files of single runs that the documentation keeps (pattern -> folder, as in ``publish``):
        published with the others, and alone for a subset of the runs (``--only``), whose data, tables and figures
        would replace the whole experiment's
    :param in_parts: Its report needs nothing but the columns of its data file, so it can land a subset of its runs at a
        time (:mod:`~research.harness.parts`)
    """

    def __init__(
        self,
        name: str,
        figure: str,
        title: str,
        full: dict[str, Any],
        smoke: dict[str, Any],
        build: Build,
        report: Report,
        follow_up: FollowUp | None = None,
        page: str = "results.md",
        out: str = "thesis",
        publish: Mapping[str, str] | None = None,
        chosen: Sequence[Choice] = (),
        data_columns: Sequence[str] = (),
        replaces: Sequence[str] = (),
        publish_runs: Mapping[str, str] | None = None,
        in_parts: bool = False,
    ) -> None:
        self.name = name
        self.figure = figure
        self.title = title
        self.profiles = dict(full=full, smoke=smoke)
        self.build = build
        self.report = report
        self.follow_up = follow_up
        self.page = page
        self.out = out
        self.publish = dict(publish or {})
        self.chosen = tuple(chosen)
        self.data_columns = tuple(data_columns)
        self.replaces = tuple(replaces)
        self.publish_runs = dict(publish_runs or {})
        self.in_parts = in_parts
        if in_parts and (not self.data_columns or self.publish_runs or follow_up is not None):
            raise ValueError(f"{name}: in_parts needs data_columns, and neither publish_runs nor a follow_up")

    def settings(self, profile: str) -> dict[str, Any]:
        """The settings of a profile (``seeds`` is the number of seeds)."""
        if profile not in self.profiles:
            raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
        return dict(self.profiles[profile])

    def seeds(self, profile: str = "full", seeds: int | None = None, first_seed: int | None = None) -> range:
        """
        The reporting seeds of a profile.

        :param profile: ``"full"`` or ``"smoke"``
        :param seeds: Number of seeds; ``None``: the profile's
        :param first_seed: The first seed; ``None``: the profile's ``first_seed`` (0 unless the profile sets one:
            seeds that a study chose settings on are left out that way)
        :return: The seeds ``first_seed .. first_seed + seeds - 1``
        """
        settings = self.settings(profile)
        n_seeds = settings["seeds"] if seeds is None else seeds
        if not isinstance(n_seeds, int) or n_seeds <= 0:
            raise ValueError(f"seeds must be a positive integer, got {n_seeds!r}")
        first = settings.get("first_seed", 0) if first_seed is None else first_seed
        if not isinstance(first, int) or first < 0:
            raise ValueError(f"first_seed must be a non-negative integer, got {first!r}")
        return range(first, first + n_seeds)

    def specs(self, profile: str = "full", seeds: int | None = None, first_seed: int | None = None) -> list[RunSpec]:
        """
        The runs of a profile (without those of a follow-up, which depend on their results).

        :param profile: ``"full"`` or ``"smoke"``
        :param seeds: Number of seeds; ``None``: the profile's
        :param first_seed: The first seed; ``None``: the profile's (see :meth:`seeds`)
        :return: The runs
        """
        return self.build(self.settings(profile), self.seeds(profile, seeds, first_seed), profile == "smoke")

    def seed_plan(self, specs: Sequence[RunSpec]) -> dict[str, Any]:
        """
        Which seeds chose the settings that ``specs`` report and which report them.

        :param specs: The runs reported on
        :return: ``reporting_seeds`` (those of ``specs``), ``chosen`` (each :class:`Choice` with ``held_out``: no run on
            its environment and seeds) and ``held_out`` (every choice held out)
        """
        chosen = [dict(choice.describe(), held_out=choice.held_out(specs)) for choice in self.chosen]
        return dict(
            reporting_seeds=sorted({spec.seed for spec in specs}),
            chosen=chosen,
            held_out=all(item["held_out"] for item in chosen),
        )
