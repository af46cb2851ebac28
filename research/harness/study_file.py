"""
The study files of ``python -m research``: each experiment's settings are one YAML file of ``research/studies/``
(``model-complexity`` in ``model_complexity.yml``), and its code (the functions that build its runs and report them)
is in the module that the file names (``code``). :func:`read_study` reads and checks a file; :func:`study_experiment`
builds its :class:`~research.harness.runner.Experiment`.

A study file's keys (:data:`KEYS`; ``?``: optional):

- ``name``, ``figure`` (the thesis figure, ``""`` for a study beyond the thesis), ``title``, ``what``?: what it is;
- ``code``, ``build``, ``report``, ``follow_up``?, ``settings``?: the module of its code and the names of its functions
  there (``settings``: a function that completes a profile's settings from the file, e.g. seeds named by their role);
- ``blocks``: the RL Zoo blocks its runs start from, per algorithm: ``file`` (``hyperparams/<algo>.yml``) and
  ``keys`` (the env ids of its blocks there, each checked to exist);
- ``shared``?: settings that arms share (YAML anchors, merged with ``<<: *name``);
- ``arms``?: each arm's algorithm, its environment (``env_id``?, where the experiment has several) and overrides of
  its block (``why``? says what the arm is for);
- ``seeds``: ``report`` (the reporting seeds of each profile: consecutive, the profile's ``seeds`` and ``first_seed``),
  ``search``? and ``held_out``? (seeds that chose, and seeds that chose nothing), ``chosen``? (what was chosen on
  which seeds: ``chose`` (what it chose, in words), ``study``, ``env_id``, ``seeds``, ``why``?; or ``{from: STUDY}``,
  that study file's own choice), ``why``?;
- ``protocol``?: the evaluation protocol (values the code reads, and words);
- ``profiles``: the settings of ``full`` and ``smoke`` (YAML lists become tuples);
- ``publish``: ``page``, ``out`` (``runs/<out>-<profile>``), ``files`` (glob -> where under the documentation folder),
  ``runs``? (the files of single runs), ``replaces``?;
- ``data_columns``, ``in_parts``?, ``history``? (how the settings came about, as data);
- ``claims``?: the thesis' claims that the results page gives a verdict on, by key: ``claim`` (the words, ``{...}``
  filled in from the data), ``compares``? (arms), ``expect``? (the side the thesis puts the first arm on:
  :data:`EXPECTED_SIDES`), ``values``? (the thesis' numbers it is tested against), ``why``?.

A file with an unknown key, a missing one or a value of the wrong type is refused with an error that names the file,
the key and what it allows.
"""

import importlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from sb3_bdqn.zoo_config import load_hyperparams
from research.harness.runner import ALGOS, PROFILES, Choice, Experiment

#: The folder of the study files
STUDIES = Path(__file__).resolve().parents[1] / "studies"

#: The keys of a mapping: key -> (type, required)
Keys = dict[str, tuple[type | tuple[type, ...], bool]]

#: The keys of a study file
KEYS: Keys = dict(
    name=(str, True),
    figure=(str, True),
    title=(str, True),
    what=(str, False),
    code=(str, True),
    build=(str, True),
    report=(str, True),
    follow_up=(str, False),
    settings=(str, False),
    blocks=(dict, True),
    shared=(dict, False),
    arms=(dict, False),
    seeds=(dict, True),
    protocol=(dict, False),
    profiles=(dict, True),
    publish=(dict, True),
    data_columns=(list, True),
    in_parts=(bool, False),
    history=(list, False),
    claims=(dict, False),
)
# The keys of the file's sections (``seeds``, ``publish``) and of its entries (a block, an arm, a claim, a choice)
_SECTIONS: dict[str, Keys] = dict(
    seeds=dict(report=(dict, True), search=(list, False), held_out=(list, False), chosen=(list, False), why=(str, False)),
    publish=dict(page=(str, True), out=(str, True), files=(dict, True), runs=(dict, False), replaces=(list, False)),
)
_ENTRIES: dict[str, Keys] = dict(
    block=dict(file=(str, True), keys=(list, True)),
    arm=dict(algo=(str, True), env_id=(str, False), overrides=(dict, False), why=(str, False)),
    claim=dict(claim=(str, True), compares=(list, False), expect=(str, False), values=(dict, False), why=(str, False)),
    choice=dict(chose=(str, True), study=(str, True), env_id=(str, True), seeds=(list, True), why=(str, False)),
)


# A staged study of the classic suite (research/studies/corrective_boosting.yml): its stages, their groups
_STAGED: dict[str, Keys] = dict(
    file=dict(name=(str, True), suite=(str, True), stages=(dict, True)),
    stage=dict(what=(str, True), seeds=(str, True), chose=(str, True), groups=(list, True)),
    group=dict(envs=(list, True), overrides=(dict, False), arms=(dict, True)),
)


#: The sides a claim may put the first arm it compares on (:func:`~research.report.verdicts.claim_outcome`)
EXPECTED_SIDES = ("ahead", "behind", "level")


class StudyFileError(ValueError):
    """A study file that does not hold what it must."""


def _type_name(kind: type | tuple[type, ...]) -> str:
    names = {str: "text", bool: "true or false", int: "an integer", dict: "a mapping", list: "a list"}
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def _check_keys(path: Path, where: str, data: Any, keys: Keys) -> dict[str, Any]:
    """``data`` as a mapping with the allowed ``keys`` only, the required ones present, each of its type."""
    if not isinstance(data, dict):
        raise StudyFileError(f"{path}: {where or 'the file'} must be a mapping of {', '.join(keys)}, got {data!r}")
    for key in data:
        if key not in keys:
            raise StudyFileError(f"{path}: unknown key '{where}{key}'; allowed: {', '.join(keys)}")
    for key, (kind, required) in keys.items():
        if key not in data:
            if required:
                raise StudyFileError(
                    f"{path}: missing key '{where}{key}' (required: {', '.join(k for k, (_, r) in keys.items() if r)})"
                )
            continue
        value = data[key]
        # YAML's true/false are not integers here
        if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
            raise StudyFileError(f"{path}: '{where}{key}' must be {_type_name(kind)}, got {value!r}")
    return data


def _seed_list(path: Path, where: str, value: Any) -> list[int]:
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value)
    ):
        raise StudyFileError(f"{path}: {where} must be a non-empty list of non-negative integer seeds, got {value!r}")
    return list(value)


def _check_blocks(path: Path, blocks: dict[str, Any]) -> None:
    for algo, reference in blocks.items():
        if algo not in ALGOS:
            raise StudyFileError(f"{path}: unknown key 'blocks.{algo}'; allowed: {', '.join(ALGOS)}")
        _check_keys(path, f"blocks.{algo}.", reference, _ENTRIES["block"])
        if reference["file"] != f"hyperparams/{algo}.yml":
            raise StudyFileError(f"{path}: blocks.{algo}.file must be 'hyperparams/{algo}.yml', got {reference['file']!r}")
        for env_id in reference["keys"]:
            try:
                load_hyperparams(algo, env_id)
            except KeyError as error:
                raise StudyFileError(f"{path}: blocks.{algo}.keys: {error.args[0]}") from None


def _check_seeds(path: Path, seeds: dict[str, Any], profiles: dict[str, Any]) -> None:
    reporting = _check_keys(path, "seeds.report.", seeds["report"], {profile: (list, True) for profile in PROFILES})
    for profile in PROFILES:
        where = f"seeds.report.{profile}"
        report = _seed_list(path, where, reporting[profile])
        if report != list(range(report[0], report[0] + len(report))):
            raise StudyFileError(
                f"{path}: {where} must be consecutive seeds (a profile runs first_seed, first_seed + 1, ...), got {report}"
            )
        for key in ("seeds", "first_seed"):
            if key in profiles[profile]:
                raise StudyFileError(f"{path}: profiles.{profile}.{key}: the reporting seeds are set in {where}")
    for key in ("search", "held_out"):
        if key in seeds:
            _seed_list(path, f"seeds.{key}", seeds[key])
    for index, choice in enumerate(seeds.get("chosen", [])):
        if not (isinstance(choice, dict) and set(choice) == {"from"}):
            _check_keys(path, f"seeds.chosen[{index}].", choice, _ENTRIES["choice"])
            _seed_list(path, f"seeds.chosen[{index}].seeds", choice["seeds"])


def read_study(path: str | Path) -> dict[str, Any]:
    """
    Read and check a study file.

    :param path: The file (``research/studies/NAME.yml``)
    :return: Its contents
    :raises StudyFileError: Naming the file, the key and what it allows, for an unknown key, a missing one or a value
        of the wrong type
    """
    path = Path(path)
    study = _check_keys(path, "", yaml.safe_load(path.read_text()), KEYS)
    for key, keys in _SECTIONS.items():
        if key in study:
            _check_keys(path, f"{key}.", study[key], keys)
    _check_blocks(path, study["blocks"])
    for arm, settings in study.get("arms", {}).items():
        _check_keys(path, f"arms.{arm}.", settings, _ENTRIES["arm"])
        if settings["algo"] not in ALGOS:
            raise StudyFileError(f"{path}: arms.{arm}.algo must be one of {', '.join(ALGOS)}, got {settings['algo']!r}")
    for key, claim in study.get("claims", {}).items():
        _check_keys(path, f"claims.{key}.", claim, _ENTRIES["claim"])
        if claim.get("expect", "ahead") not in EXPECTED_SIDES:
            raise StudyFileError(
                f"{path}: claims.{key}.expect must be one of {', '.join(EXPECTED_SIDES)}, got {claim['expect']!r}"
            )
        arms = set(study.get("arms", {}))
        unknown = [arm for arm in claim.get("compares", []) if arm not in arms and not str(arm).startswith("dqn_gs")]
        if arms and unknown:
            raise StudyFileError(f"{path}: claims.{key}.compares: no arm {unknown[0]!r}; the arms: {', '.join(arms)}")
    profiles = _check_keys(path, "profiles.", study["profiles"], {profile: (dict, True) for profile in PROFILES})
    _check_seeds(path, study["seeds"], profiles)
    if not all(isinstance(column, str) for column in study["data_columns"]):
        raise StudyFileError(f"{path}: data_columns must be a list of column names, got {study['data_columns']!r}")
    return study


def read_stages(path: str | Path, envs: tuple[str, ...], arms: tuple[str, ...], seed_sets: tuple[str, ...]) -> dict[str, Any]:
    """
    Read and check a staged study of the classic suite (``research/studies/corrective_boosting.yml``): ``name``,
    ``suite`` and ``stages``; each stage has ``what``, ``seeds`` (one of the suite's seed sets), ``chose`` and
    ``groups``; each group ``envs`` (the suite's environments), ``arms`` (each a mapping with the suite's ``arm`` it
    starts from and its overrides) and optional ``overrides``.

    :param path: The file
    :param envs: The suite's environments
    :param arms: The suite's arms
    :param seed_sets: The suite's seed sets
    :return: Its contents
    :raises StudyFileError: Naming the file, the key and what it allows
    """
    path = Path(path)
    study = _check_keys(path, "", yaml.safe_load(path.read_text()), _STAGED["file"])
    for stage, entry in study["stages"].items():
        where = f"stages.{stage}."
        _check_keys(path, where, entry, _STAGED["stage"])
        if entry["seeds"] not in seed_sets:
            raise StudyFileError(f"{path}: '{where}seeds' must be one of {', '.join(seed_sets)}, got {entry['seeds']!r}")
        for index, group in enumerate(entry["groups"]):
            at = f"{where}groups[{index}]."
            _check_keys(path, at, group, _STAGED["group"])
            for env_id in group["envs"]:
                if env_id not in envs:
                    raise StudyFileError(f"{path}: '{at}envs' must hold the suite's {', '.join(envs)}; got {env_id!r}")
            for name, arm in group["arms"].items():
                if not isinstance(arm, dict) or arm.get("arm") not in arms:
                    got = arm.get("arm") if isinstance(arm, dict) else arm
                    raise StudyFileError(f"{path}: '{at}arms.{name}.arm' must be one of {', '.join(arms)}, got {got!r}")
    return study


def study_path(name: str) -> Path:
    """The study file of an experiment: ``research/studies/<name with _ for ->.yml``."""
    return STUDIES / f"{name.replace('-', '_')}.yml"


def as_tuples(value: Any) -> Any:
    """YAML lists as tuples, also inside mappings and lists (the settings of a profile are hashable, as they were)."""
    if isinstance(value, list):
        return tuple(as_tuples(item) for item in value)
    if isinstance(value, dict):
        return {key: as_tuples(item) for key, item in value.items()}
    return value


def _choice(path: Path, entry: dict[str, Any]) -> Choice:
    if set(entry) == {"from"}:
        other = study_path(str(entry["from"]))
        if not other.exists():
            raise StudyFileError(f"{path}: seeds.chosen: from {entry['from']!r}: no study file {other}")
        chosen = [item for item in read_study(other)["seeds"].get("chosen", []) if set(item) != {"from"}]
        if len(chosen) != 1:
            raise StudyFileError(
                f"{path}: seeds.chosen: from {entry['from']!r}: {other} states {len(chosen)} choices, not one"
            )
        entry = chosen[0]
    return Choice(entry["chose"], entry["study"], entry["env_id"], tuple(entry["seeds"]))


def profile_settings(study: dict[str, Any], profile: str) -> dict[str, Any]:
    """
    A profile's settings as :class:`~research.harness.runner.Experiment` takes them: ``seeds`` (the number of
    reporting seeds) and ``first_seed`` (where not 0) from ``seeds.report``, then the profile's own, lists as tuples.
    """
    report = study["seeds"]["report"][profile]
    settings: dict[str, Any] = dict(seeds=len(report))
    if report[0]:
        settings["first_seed"] = report[0]
    settings.update(as_tuples(study["profiles"][profile]))
    return settings


def _function(path: Path, namespace: Mapping[str, Any], study: dict[str, Any], key: str) -> Any:
    name = study[key]
    function = namespace.get(name)
    if not callable(function):
        functions = sorted(k for k, v in namespace.items() if callable(v) and not k.startswith("__"))
        raise StudyFileError(f"{path}: {key}: {study['code']} has no function {name!r}; its functions: {', '.join(functions)}")
    return function


def study_experiment(study: dict[str, Any], path: str | Path, namespace: Mapping[str, Any] | None = None) -> Experiment:
    """
    The experiment of a study file.

    :param study: The file's contents (:func:`read_study`)
    :param path: The file (for errors)
    :param namespace: Where its functions are looked up (the globals of the module that holds them, while it is being
        imported); ``None``: the attributes of the module ``code``
    :return: The experiment
    """
    path = Path(path)
    if namespace is None:
        namespace = vars(importlib.import_module(study["code"]))
    elif namespace.get("__name__") != study["code"]:
        raise StudyFileError(
            f"{path}: code: {study['code']!r}, but its functions are looked up in {namespace.get('__name__')!r}"
        )
    profiles = {profile: profile_settings(study, profile) for profile in PROFILES}
    if "settings" in study:
        complete = _function(path, namespace, study, "settings")
        profiles = {profile: complete(settings, study) for profile, settings in profiles.items()}
    publish = study["publish"]
    return Experiment(
        study["name"],
        study["figure"],
        study["title"],
        full=profiles["full"],
        smoke=profiles["smoke"],
        build=_function(path, namespace, study, "build"),
        report=_function(path, namespace, study, "report"),
        follow_up=_function(path, namespace, study, "follow_up") if "follow_up" in study else None,
        page=publish["page"],
        out=publish["out"],
        publish=publish["files"],
        chosen=[_choice(path, entry) for entry in study["seeds"].get("chosen", [])],
        data_columns=study["data_columns"],
        replaces=publish.get("replaces", ()),
        publish_runs=publish.get("runs"),
        in_parts=study.get("in_parts", False),
    )


def load_experiment(name: str, namespace: Mapping[str, Any] | None = None) -> Experiment:
    """:func:`study_experiment` of the study file of an experiment (:func:`study_path`)."""
    path = study_path(name)
    study = read_study(path)
    if study["name"] != name:
        raise StudyFileError(f"{path}: name: {study['name']!r}, but the file is that of {name!r}")
    return study_experiment(study, path, namespace)


__all__ = [
    "EXPECTED_SIDES",
    "KEYS",
    "STUDIES",
    "Keys",
    "StudyFileError",
    "as_tuples",
    "load_experiment",
    "profile_settings",
    "read_study",
    "study_experiment",
    "study_path",
]
