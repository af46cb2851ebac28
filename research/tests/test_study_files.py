"""
The experiments of ``python -m research`` against a frozen record of their runs: for every experiment and profile the
runs (each run's variant and identity, in order), the profile's settings (their ``repr``: types and order included)
and the experiment's metadata (page, publishing, seeds that chose, data columns) equal those recorded in
``data/experiments.json``. The learning-quality follow-up depends on the ablation's results: its grid is checked for
every variant that could be the best. Rewrite the record (only when the runs are meant to change) with
``python research/tests/test_study_files.py``.
"""

import hashlib
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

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


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    RECORD.parent.mkdir(exist_ok=True)
    lines = [f"{json.dumps(name)}: {json.dumps(entry)}" for name, entry in record().items()]
    RECORD.write_text("{\n" + ",\n".join(lines) + "\n}\n")
    print(f"wrote {RECORD}")
