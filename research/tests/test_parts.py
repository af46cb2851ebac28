"""An experiment landed in parts: each subset published alone, the page without verdict, the whole from the parts."""

import json
from pathlib import Path

import pandas as pd
import pytest

from research.harness.cli import main as research_main
from research.harness.data import run_keys, tidy_rows
from research.harness.parts import held_runs, load_parts, part_label, parts_folder, reused_rows
from research.harness.registry import EXPERIMENTS, run_experiment
from research.report.results_page import render, render_section
from research.harness.runner import Experiment

NAME = "lunar-lander"  # smoke: one run per arm


@pytest.fixture(scope="module", autouse=True)
def _smoke_publishes(smoke_publishes):
    """This file publishes the smoke profile's runs into its own folders."""
    with smoke_publishes():
        yield


def experiment(out, docs, *only):
    argv = [
        NAME,
        "--profile",
        "smoke",
        "--jobs",
        "1",
        "--out",
        str(out),
        "--no-progress",
        "--publish",
        str(docs),
    ]
    return research_main([*argv, *(["--only", *only] if only else [])])


@pytest.fixture(scope="module")
def whole(tmp_path_factory):
    """The experiment run and published whole, and the folder of its runs (shared with the parts: no run twice)."""
    out, docs = tmp_path_factory.mktemp("out"), tmp_path_factory.mktemp("docs-whole")
    assert experiment(out, docs) == 0
    return out, docs


def test_parts_land_one_at_a_time_and_the_last_writes_the_whole(whole, tmp_path):
    out, docs_whole = whole
    specs = EXPERIMENTS[NAME].specs("smoke")
    arms = [spec.variant for spec in specs]
    assert len(arms) == len(set(arms)) == 3
    docs = tmp_path / "docs"
    assert experiment(out, docs, f"variant={arms[0]}") == 0
    folder = parts_folder(NAME, docs)
    assert sorted(path.name for path in folder.iterdir()) == [f"variant={arms[0]}.csv", f"variant={arms[0]}.json"]
    assert not (docs / "data" / f"{NAME}.csv").exists() and not (docs / "images").exists()
    (part,) = load_parts(NAME, docs)
    assert part.label == f"variant={arms[0]}" and part.run_ids == {specs[0].run_id}
    assert set(part.table["run_id"]) == {specs[0].run_id} and set(part.table["arm"]) == {arms[0]}
    run = part.meta["runs"][specs[0].run_id]
    assert part.meta["only"] == {"variant": arms[0]} and run["wall_time_s"] > 0 and isinstance(run["commit"], str)
    # the page names what is on disk and what is still to run, and gives no verdict
    text = render_section(NAME, docs / "data")
    assert "Landing in parts: no verdict yet" in text and "1 of its 3 runs" in text
    assert "Wall time per arm so far (" in text and f"`{arms[0]}` {run['wall_time_s']:,.0f} s over 1 run" in text
    assert f"`variant={arms[1]}`" in text and f"`variant={arms[2]}`" in text and "Reproduced" not in text
    status = render(docs / "data", [NAME])["status"]
    assert f"`data/parts/{NAME}/` (1 of 3 runs)" in status and "no verdict (1 of 3 runs)" in status
    # a subset with a run of another part is refused before it runs
    with pytest.raises(SystemExit):
        experiment(out, docs, "seed=0")
    assert experiment(out, docs, f"variant={arms[1]}") == 0
    assert len(load_parts(NAME, docs)) == 2 and not (docs / "data" / f"{NAME}.csv").exists()
    # the part that completes the set writes the whole from the parts and removes them
    assert experiment(out, docs, f"variant={arms[2]}") == 0
    assert not folder.exists()
    assembled = pd.read_csv(docs / "data" / f"{NAME}.csv")
    pd.testing.assert_frame_equal(assembled, pd.read_csv(docs_whole / "data" / f"{NAME}.csv"))
    meta = json.loads((docs / "data" / f"{NAME}.json").read_text())
    assert [part["label"] for part in meta["parts"]] == [f"variant={arm}" for arm in sorted(arms)]
    assert sum(part["n_runs"] for part in meta["parts"]) == meta["n_runs"] == 3 and meta["compute_time_s"] > 0
    # each arm's wall time is its run's, as the run cache (and so the part) recorded it, here and in the whole run
    runs = {spec.variant: json.loads((out / "runs" / f"{spec.run_id}.json").read_text()) for spec in specs}
    walls = {arm: run["total_wall_time_s"] for arm, run in runs.items()}
    for published in (meta, json.loads((docs_whole / "data" / f"{NAME}.json").read_text())):
        assert published["arm_wall_time_s"] == {
            arm: dict(runs=1, total_s=wall, median_s=wall, min_s=wall, max_s=wall) for arm, wall in sorted(walls.items())
        }
    assert sum(time["total_s"] for time in meta["arm_wall_time_s"].values()) == pytest.approx(meta["compute_time_s"])
    assert (docs / "images" / "results_lunar_lander.png").read_bytes().startswith(b"\x89PNG")
    text = render_section(NAME, docs / "data")
    assert "from the parts it landed in: `variant=" in text and "Landing in parts" not in text


def test_a_part_of_other_settings_is_refused(whole, tmp_path):
    out, _ = whole
    docs = tmp_path / "docs"
    arm = EXPERIMENTS[NAME].specs("smoke")[0].variant
    assert experiment(out, docs, f"variant={arm}") == 0
    path = parts_folder(NAME, docs) / f"variant={arm}.json"
    meta = json.loads(path.read_text())
    for run in meta["runs"].values():
        run["settings_digest"] = "0" * 16
    path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="ran with other settings"):
        run_experiment(NAME, profile="smoke", out=out, progress=False, parts_from=docs)
    assert reused_rows([], EXPERIMENTS[NAME].specs("smoke")).empty


def test_the_whole_reuses_the_parts_runs(whole, tmp_path):
    out, docs_whole = whole
    docs = tmp_path / "docs"
    arm = EXPERIMENTS[NAME].specs("smoke")[0].variant
    assert experiment(out, docs, f"variant={arm}") == 0
    # a new run folder: only the two runs outside the part run again
    fresh = tmp_path / "fresh"
    summary = run_experiment(NAME, profile="smoke", out=fresh, progress=False, parts_from=docs)
    assert len(list((fresh / "runs").glob("*.csv"))) == 2
    assert [part["label"] for part in summary["parts"]] == [f"variant={arm}"]
    pd.testing.assert_frame_equal(
        pd.read_csv(fresh / NAME / "data.csv"), pd.read_csv(docs_whole / "data" / f"{NAME}.csv"), check_exact=False
    )


def test_what_cannot_land_in_parts(tmp_path):
    assert part_label({"seed": "3", "C": "50"}) == "C=50,seed=3"
    with pytest.raises(ValueError, match="cannot name a part"):
        part_label({"C": "5/0"})
    with pytest.raises(ValueError, match="no KEY=VALUE"):
        part_label({})
    with pytest.raises(ValueError, match="in_parts needs data_columns"):
        Experiment("x", "", "", {}, {}, build=lambda *_: [], report=lambda *_: None, in_parts=True)  # type: ignore[arg-type]
    # a figure whose report reads more than its data file publishes no subset
    assert not EXPERIMENTS["value-function"].in_parts
    with pytest.raises(SystemExit):
        research_main(["value-function", "--profile", "smoke", "--only", "seed=10", "--publish", str(tmp_path)])
    assert {name for name, e in EXPERIMENTS.items() if e.in_parts} == {"update-rate", "sparse-rewards", "lunar-lander"}


def test_the_committed_parts_give_back_their_rows():
    # the parts on disk still resolve to their runs' settings, and the whole would take exactly their rows
    docs = Path(__file__).resolve().parents[2] / "docs"
    for name, experiment in EXPERIMENTS.items():
        parts = load_parts(name, docs)
        if not parts:
            continue
        specs = experiment.specs(parts[0].meta["profile"])
        rows = reused_rows(parts, specs)
        assert set(rows["run_id"]) == held_runs(parts) <= {spec.run_id for spec in specs}
        held = [spec for spec in specs if spec.run_id in set(rows["run_id"])]
        again = tidy_rows(rows, held, experiment.data_columns).reset_index(drop=True)
        expected = pd.concat([part.table for part in parts]).drop(columns="run_id")
        point = [column for column in ("iteration", "episode", "steps") if column in expected][:1]
        expected = expected.sort_values(run_keys(expected) + point, kind="stable", ignore_index=True)
        pd.testing.assert_frame_equal(again, expected, check_dtype=False)


def test_the_commit_of_the_runs_is_dirty_for_changes_to_the_code_only(tmp_path, monkeypatch):
    # a part published into the checkout's docs/ or a report generator's change does not make the next runs' commit
    # "-dirty"; a change to the package, to the Zoo files (behind the package's link) or to the harness does
    import subprocess

    import sb3_bdqn
    from research.harness.backends import code_commit

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=tmp_path, capture_output=True, text=True, check=True).stdout.strip()

    for folder in ("sb3_bdqn", "hyperparams", "docs", "research/harness", "research/report"):
        (tmp_path / folder).mkdir(parents=True)
    (tmp_path / "sb3_bdqn" / "hyperparams").symlink_to("../hyperparams")
    paths = ("sb3_bdqn/__init__.py", "hyperparams/bdqn.yml", "docs/results.md", "research/harness/run.py")
    paths += ("research/report/page.py",)
    for path in paths:
        (tmp_path / path).write_text("a\n")
    git("init", "-q")
    git("add", ".")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "first")
    monkeypatch.setattr(sb3_bdqn, "__file__", str(tmp_path / "sb3_bdqn" / "__init__.py"))
    commit = git("rev-parse", "--short", "HEAD")
    assert code_commit() == commit
    for path in ("docs/results.md", "research/report/page.py"):
        (tmp_path / path).write_text("b\n")
        assert code_commit() == commit
    for path in ("hyperparams/bdqn.yml", "research/harness/run.py", "sb3_bdqn/__init__.py"):
        (tmp_path / path).write_text("b\n")
        assert code_commit() == f"{commit}-dirty"
        git("checkout", "--", path)
    assert code_commit() == commit
    monkeypatch.setattr(sb3_bdqn, "__file__", str(tmp_path.parent / "elsewhere" / "sb3_bdqn" / "__init__.py"))
    assert code_commit() == "unknown"
