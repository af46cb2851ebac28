"""The algorithm's package carries real types: ``mypy --strict sb3_bdqn/bdqn`` reports no error."""

import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bdqn_package_passes_mypy_strict(monkeypatch: pytest.MonkeyPatch) -> None:
    api = pytest.importorskip("mypy.api")
    # from the repository root: its pyproject.toml configures mypy, and the package's imports resolve to this checkout
    monkeypatch.chdir(ROOT)
    stdout, stderr, status = api.run(["--strict", "sb3_bdqn/bdqn"])
    errors = [line for line in stdout.splitlines() if ": error:" in line]
    assert errors == [], stdout
    assert status == 0, stdout + stderr
    assert stdout.startswith("Success: no issues found in "), stdout
