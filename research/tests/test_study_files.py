"""
The study files of ``python -m research`` (``research/studies/*.yml``, :mod:`research.harness.study_file`).

The experiments against a frozen record of their runs: for every experiment and profile the runs (each run's variant
and identity, in order), the profile's settings (their ``repr``: types and order included) and the experiment's
metadata (page, publishing, seeds that chose, data columns) equal those recorded in ``data/experiments.json``, made
before the settings moved from Python into the study files. The learning-quality follow-up depends on the ablation's
results: its grid is checked for every variant that could be the best. Rewrite the record (only when the runs are
meant to change) with ``python research/tests/test_study_files.py``.

And the checks of a study file: an unknown key, a missing one or a value of the wrong type is refused with an error
naming the file, the key and what it allows.
"""

import hashlib
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
import yaml

RECORD = Path(__file__).parent / "data" / "experiments.json"
#: Devices the timing experiment is expanded on (it takes the machine's; the record has both)
DEVICES = ["cpu", "cuda"]


def _digest(value: Any) -> str:
    return hashlib.sha256(value.encode()).hexdigest()[:16]


def _specs_digest(specs: Sequence[Any]) -> str:
    return _digest(json.dumps([[spec.variant, spec.run_id, spec.identity()] for spec in specs], sort_keys=True))


def _follow_up_digest(name: str, settings: dict[str, Any], seeds: Sequence[int]) -> str | None:
    """The grids of the learning-quality follow-up, one per variant it could choose."""
    if name != "learning-quality":
        return None
    from research.studies.learning_quality import grid_specs

    return _specs_digest([spec for best in settings["variants"] for spec in grid_specs(settings, seeds, best)])


def record() -> dict[str, Any]:
    """The record of every experiment of :data:`~research.harness.registry.EXPERIMENTS`."""
    from research.harness.registry import EXPERIMENTS

    result: dict[str, Any] = {}
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("research.studies.thesis.timing_devices", lambda: list(DEVICES))
        for name, experiment in EXPERIMENTS.items():
            entry: dict[str, Any] = dict(
                figure=experiment.figure,
                title=experiment.title,
                page=experiment.page,
                out=experiment.out,
                publish=experiment.publish,
                publish_runs=experiment.publish_runs,
                replaces=list(experiment.replaces),
                data_columns=list(experiment.data_columns),
                in_parts=experiment.in_parts,
                chosen=[choice.describe() for choice in experiment.chosen],
                follow_up=experiment.follow_up is not None,
                build=experiment.build.__name__,
                report=experiment.report.__name__,
            )
            for profile in ("full", "smoke"):
                settings = experiment.settings(profile)
                seeds = experiment.seeds(profile)
                specs = experiment.specs(profile)
                entry[profile] = dict(
                    seeds=list(seeds),
                    settings=_digest(repr(settings)),
                    n_runs=len(specs),
                    first_run=specs[0].run_id,
                    last_run=specs[-1].run_id,
                    runs=_specs_digest(specs),
                    follow_up=_follow_up_digest(name, settings, seeds),
                )
            result[name] = entry
    return result


def _differences(expected: Any, actual: Any, where: str = "") -> Iterator[str]:
    if isinstance(expected, dict) and isinstance(actual, dict):
        for key in sorted(set(expected) | set(actual)):
            yield from _differences(expected.get(key), actual.get(key), f"{where}/{key}")
    elif expected != actual:
        yield f"{where}: recorded {expected!r}, now {actual!r}"


def test_experiments_expand_as_recorded() -> None:
    expected = json.loads(RECORD.read_text())
    actual = json.loads(json.dumps(record()))
    assert list(actual) == list(expected)
    assert not list(_differences(expected, actual))


def test_every_experiment_has_its_study_file() -> None:
    from research.harness.registry import EXPERIMENTS
    from research.harness.study_file import STUDIES, read_study, study_path

    assert len(EXPERIMENTS) == 10
    for name, experiment in EXPERIMENTS.items():
        path = study_path(name)
        assert path.parent == STUDIES and path.name == f"{name.replace('-', '_')}.yml"
        study = read_study(path)
        assert study["name"] == name
        for profile in ("full", "smoke"):
            # the reporting seeds the file states are the profile's
            assert list(experiment.seeds(profile)) == study["seeds"]["report"][profile]
        # every run starts from a block the file names
        for spec in experiment.specs("full") + experiment.specs("smoke"):
            assert spec.env_id in study["blocks"][spec.algo]["keys"], (name, spec.algo, spec.env_id)


def test_choices_come_from_the_study_that_made_them() -> None:
    from research.harness.registry import EXPERIMENTS
    from research.studies.learning_quality import PENDULUM_DEFAULTS
    from research.studies.lunar_lander_search import CHOSEN

    assert PENDULUM_DEFAULTS.what.startswith("BDQN's defaults residual_init='zero_output'")
    assert PENDULUM_DEFAULTS.seeds == tuple(range(10))
    for name, experiment in EXPERIMENTS.items():
        expected = {"timing": (), "lunar-lander-search": (CHOSEN,)}.get(name, (PENDULUM_DEFAULTS,))
        assert experiment.chosen == expected, name
    assert CHOSEN.seeds == (100, 0, 1, 2, 3, 4)


def test_comparison_arms_are_stated_as_the_harness_states_them() -> None:
    from research.harness.arms import STATED_ARMS
    from research.studies.thesis import STUDY_FILES

    for name in ("model-complexity", "update-rate", "sparse-rewards", "lunar-lander"):
        arms = {key: (arm["algo"], arm.get("overrides", {})) for key, arm in STUDY_FILES[name]["arms"].items()}
        assert arms == STATED_ARMS, name


def test_lunar_lander_search_history_and_seed_roles() -> None:
    from research.studies.lunar_lander_search import CONFIGS, HELD_OUT, HELD_OUT_SEEDS, REPORTED, RUNS, SEARCH_SEED, STUDY

    assert REPORTED == ("bdqn_c2500_g16", "bdqn_c2500_g8", "dqn_g4", "dqn_g16")
    assert HELD_OUT == ("bdqn_c2500_g16", "dqn_g4", "dqn_g16") and HELD_OUT_SEEDS == (5, 6, 7, 8, 9)
    assert ("first search", "bdqn_c2500_n3", (SEARCH_SEED,), 500_000) in RUNS
    assert ("reporting", "dqn_g4", None, 500_000) in RUNS
    # every configuration says why it was run, and the history names configurations only
    assert all(arm.get("why") for label, arm in STUDY["arms"].items() if label != "bdqn_c2500")
    assert {run for step in STUDY["history"] for run in step["runs"]} <= set(CONFIGS)
    # the shared goal values are merged into the goal runs' overrides, a configuration's own on top
    assert CONFIGS["bdqn_c2500_g16"][2]["gradient_steps"] == 16 and CONFIGS["bdqn_c2500"][2]["gradient_steps"] == 2
    assert CONFIGS["bdqn_c2500_g4_warm"][2]["policy_kwargs"] == dict(net_arch=[256], residual_init="warm_start")


def _write(tmp_path: Path, study: dict[str, Any]) -> Path:
    path = tmp_path / "bad.yml"
    path.write_text(yaml.safe_dump(study, sort_keys=False))
    return path


@pytest.fixture
def double_study() -> dict[str, Any]:
    from research.harness.study_file import study_path

    return yaml.safe_load(study_path("double").read_text())


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda s: s.update(profile=s["profiles"]), r"unknown key 'profile'; allowed: name, figure, title"),
        (lambda s: s.pop("publish"), r"missing key 'publish' \(required: name, figure, title, code, build, report"),
        (lambda s: s.update(in_parts="yes"), r"'in_parts' must be true or false, got 'yes'"),
        (lambda s: s.update(title=["a", "b"]), r"'title' must be text"),
        (lambda s: s["seeds"].update(reporting=[0]), r"unknown key 'seeds.reporting'; allowed: report, search, held_out"),
        (lambda s: s["seeds"].pop("report"), r"missing key 'seeds.report'"),
        (lambda s: s["seeds"]["report"].update(full=[10, 12]), r"seeds.report.full must be consecutive seeds"),
        (lambda s: s["seeds"]["report"].update(smoke=[-1]), r"seeds.report.smoke must be a non-empty list of non-negative"),
        (lambda s: s["seeds"]["report"].pop("smoke"), r"missing key 'seeds.report.smoke'"),
        (
            lambda s: s["profiles"]["full"].update(seeds=10),
            r"profiles.full.seeds: the reporting seeds are set in seeds.report",
        ),
        (lambda s: s["profiles"].pop("smoke"), r"missing key 'profiles.smoke'"),
        (lambda s: s["publish"].update(folder="x"), r"unknown key 'publish.folder'; allowed: page, out, files, runs"),
        (lambda s: s["arms"]["BDQN"].update(algo="dqn"), r"arms.BDQN.algo must be one of bdqn, dqn_baseline, got 'dqn'"),
        (lambda s: s["arms"]["BDQN"].update(override={}), r"unknown key 'arms.BDQN.override'; allowed: algo, env_id"),
        (lambda s: s["blocks"].update(dqn={}), r"unknown key 'blocks.dqn'; allowed: bdqn, dqn_baseline"),
        (lambda s: s["blocks"]["bdqn"].update(keys=["Nope-v0"]), r"blocks.bdqn.keys: No hyperparameters for 'Nope-v0'"),
        (lambda s: s["blocks"]["bdqn"].update(file="bdqn.yml"), r"blocks.bdqn.file must be 'hyperparams/bdqn.yml'"),
        (
            lambda s: s["seeds"].update(chosen=[{"chose": "x", "study": "y", "env_id": "z"}]),
            r"missing key 'seeds.chosen\[0\].seeds'",
        ),
        (lambda s: s.update(data_columns=[1]), r"data_columns must be a list of column names"),
    ],
)
def test_a_bad_study_file_names_the_file_the_key_and_what_it_allows(
    tmp_path: Path, double_study: dict[str, Any], change: Any, message: str
) -> None:
    from research.harness.study_file import StudyFileError, read_study

    change(double_study)
    path = _write(tmp_path, double_study)
    with pytest.raises(StudyFileError, match=message) as error:
        read_study(path)
    assert str(path) in str(error.value)


def test_a_study_file_names_functions_of_its_module(tmp_path: Path, double_study: dict[str, Any]) -> None:
    from research.harness.study_file import StudyFileError, read_study, study_experiment
    from research.studies import thesis

    double_study["build"] = "_build_triple"
    path = _write(tmp_path, double_study)
    with pytest.raises(
        StudyFileError, match=r"build: research.studies.thesis has no function '_build_triple'; its functions: .*_build_double"
    ):
        study_experiment(read_study(path), path)
    with pytest.raises(
        StudyFileError,
        match=r"code: 'research.studies.thesis', but its functions are looked up in 'research.studies.learning_quality'",
    ):
        study_experiment(read_study(path), path, vars(__import__("research.studies.learning_quality", fromlist=["x"])))
    double_study["build"] = "_build_double"
    experiment = study_experiment(read_study(_write(tmp_path, double_study)), path, vars(thesis))
    assert experiment.specs("smoke") == thesis.THESIS_EXPERIMENTS["double"].specs("smoke")


def test_a_run_names_a_seed_role_of_the_file() -> None:
    from research.studies.lunar_lander_search import STUDY, _settings

    with pytest.raises(ValueError, match=r"seeds 'reporting' is none of search, held_out, report"):
        _settings(dict(runs=(("reporting", "dqn_g4", "reporting", 800),)), STUDY)
    with pytest.raises(ValueError, match=r"no configuration 'dqn_g5'"):
        _settings(dict(runs=(("reporting", "dqn_g5", "report", 800),)), STUDY)


def _claim_pattern(template: str, values: dict[str, Any]) -> str:
    """A claim's words as a regular expression: its values filled in, the rest (filled from the data) any text."""
    import re
    import string

    pattern = ""
    for literal, field, spec, _ in string.Formatter().parse(template):
        pattern += re.escape(literal)
        if field is not None:
            pattern += re.escape(format(values[field], spec or "")) if field in values else ".+?"
    return pattern


def test_the_results_page_states_the_claims_of_the_study_files() -> None:
    import re

    from research.report.thesis_sections import stated
    from research.studies.thesis import STUDY_FILES

    page = (Path(__file__).resolve().parents[2] / "docs" / "results.md").read_text()
    for name, study in STUDY_FILES.items():
        assert study["claims"], name
        for key, entry in study["claims"].items():
            assert re.search(_claim_pattern(entry["claim"], entry.get("values", {})), page), (name, key)
    assert stated("model-complexity", "peak") == "BDQN peaks at about -150"
    assert stated("sparse-rewards", "first_episode") == "Every agent took around 10,000 steps to finish its first episode"
    assert stated("timing", "bdqn_grows", device="CPU") == "BDQN's time per iteration keeps growing with every merge (CPU)"


@pytest.mark.parametrize(
    "change, message",
    [
        (
            lambda c: c.update(expect="better"),
            r"claims.rather_similar.expect must be one of ahead, behind, level, got 'better'",
        ),
        (lambda c: c.update(compares=["Triple BDQN"]), r"claims.rather_similar.compares: no arm 'Triple BDQN'"),
        (lambda c: c.pop("claim"), r"missing key 'claims.rather_similar.claim'"),
        (lambda c: c.update(verdict="x"), r"unknown key 'claims.rather_similar.verdict'; allowed: claim, compares, expect"),
    ],
)
def test_a_bad_claim_names_its_key(tmp_path: Path, double_study: dict[str, Any], change: Any, message: str) -> None:
    from research.harness.study_file import StudyFileError, read_study

    change(double_study["claims"]["rather_similar"])
    with pytest.raises(StudyFileError, match=message):
        read_study(_write(tmp_path, double_study))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    RECORD.parent.mkdir(exist_ok=True)
    lines = [f"{json.dumps(name)}: {json.dumps(entry)}" for name, entry in record().items()]
    RECORD.write_text("{\n" + ",\n".join(lines) + "\n}\n")
    print(f"wrote {RECORD}")
