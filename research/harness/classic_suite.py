"""
BDQN against SB3's DQN on RL Zoo's classic suite (CartPole-v1, Acrobot-v1, MountainCar-v0, LunarLander-v3), at the
environment steps of RL Zoo's DQN blocks.

Protocol of every run (one process, one torch thread): an RL Zoo train run, ``sb3-bdqn train --algo ALGO --env ENV_ID
--seed S --conf-file FOLDER/hyperparams.yml -f FOLDER/logs --eval-freq -1 --num-threads 1``, of

- settings: an arm of :data:`ARMS` (``research/studies/classic_suite.yml``) — a Zoo block (RL Zoo's own ``dqn.yml``
  or this package's ``hyperparams/bdqn.yml``) and the arm's overrides; the block's ``n_timesteps`` environment steps
  (the run's ``hyperparams.yml``, whose ``callback`` entry, :class:`~research.harness.suite_record.SuiteRecord`,
  measures what follows);
- training environment: RL Zoo's (``make_vec_env(env_id, n_envs, seed=seed)``); model seed ``seed``;
- learning curve: the greedy policy every ``n_timesteps / 10`` steps over 10 episodes of a separate environment
  (seed ``seed + 10000``), written as RL Zoo's ``evaluations.npz`` (``timesteps``, ``results``, ``ep_lengths``);
- score: the final model's greedy return over 100 episodes (seed ``seed + 20000``);
- compute: gradient steps (``model._n_updates``), the wall time and the process's CPU time of ``learn`` without
  the evaluations (on a shared machine the CPU time is the steadier measure);
- value accuracy: ``max_a Q(s_0, a)`` against the discounted return, on the first state of each final episode;
- the final model, RL Zoo's in ``logs/`` (not committed; ``model.zip`` in runs made before the runs were RL Zoo's).

Subcommands::

    python -m research.harness.classic_suite run ARM ENV_ID --seed S [--out runs/classic]
    python -m research.harness.classic_suite queue ARM[,ARM...] ENV_ID[,ENV_ID...] --seeds 0-4 [--jobs 2] [--out ...]
    python -m research.harness.classic_suite batch --study research/studies/NAME.yml --stage STAGE [--jobs 2] [--out ...]
    python -m research.harness.classic_suite table [--out runs/classic]
    python -m research.harness.classic_suite collect [--out runs/classic] [--data docs/data]
    python -m research.harness.classic_suite promote LABEL [--out runs/classic] [--data docs/data]
    python -m research.harness.classic_suite add-timing [--out runs/timing] [--data docs/data]

``run`` writes ``<out>/<arm>/<env_id>_<seed>/`` (``evaluations.npz``, ``run.json``); a finished run (its
``run.json`` exists) is not rerun. ``queue`` runs the missing runs of a product of arms, environments and seeds,
``--jobs`` processes at a time. ``table`` prints one line per arm and environment. ``promote`` makes a study stage's
runs of a changed block the suite's ``bdqn`` rows (:func:`promote`); ``add-timing`` adds a new timing sitting
(:func:`add_timing`).
"""

import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
#: The suite's settings: environments, arms, protocol, seeds and claims (one RL Zoo-style YAML file)
SUITE_FILE = ROOT / "research" / "studies" / "classic_suite.yml"
SUITE: dict[str, Any] = yaml.safe_load(SUITE_FILE.read_text())

ENVS = tuple(SUITE["envs"])
N_CURVE_POINTS = int(SUITE["protocol"]["curve_points"])
CURVE_EPISODES = int(SUITE["protocol"]["curve_episodes"])
FINAL_EPISODES = int(SUITE["protocol"]["final_episodes"])
CURVE_SEED_OFFSET = int(SUITE["protocol"]["curve_seed_offset"])
FINAL_SEED_OFFSET = int(SUITE["protocol"]["final_seed_offset"])

#: RL Zoo's published DQN scores (its benchmark table, one run each; LunarLander: v2) and the goal for BDQN
ZOO_DQN_SCORE: dict[str, float] = {key: float(value) for key, value in SUITE["claims"]["zoo_dqn_score"].items()}
GOAL: dict[str, float] = {key: float(value) for key, value in SUITE["claims"]["goal"].items()}
#: A uniformly random policy's mean return over the 100 final-evaluation episodes (seeds 20000-20099, actions seeded 0):
#: the zero of the normalised score, whose one is RL Zoo's published DQN score
RANDOM_SCORE: dict[str, float] = {key: float(value) for key, value in SUITE["claims"]["random_score"].items()}
#: Seeds that report (no choice was made on them); the searches ran on seeds from 100 on
REPORT_SEEDS = tuple(SUITE["seeds"]["report"])

#: arm -> (algorithm, block source, overrides per env id ("*": every env))
#: block source: "zoo_dqn" (RL Zoo's dqn.yml) or "bdqn" (hyperparams/bdqn.yml)
ARMS: dict[str, tuple[str, str, dict[str, dict[str, Any]]]] = {
    name: (arm["algo"], arm["block"], arm.get("overrides", {})) for name, arm in SUITE["arms"].items()
}

#: One run: (arm, env id, seed, JSON of the block entries that replace the arm's or None, label or None)
Run = tuple[str, str, int, str | None, str | None]


def expand(study: Path, stage: str) -> list[Run]:
    """
    The runs of one stage of a study file (``research/studies/*.yml``): for each of its groups, every env id, arm and
    seed of the stage's seed set (the suite's ``seeds``), in that order; an arm starts from the suite's arm it names
    (``arm``), with the group's ``overrides`` and then its own entries; a run's label is ``STAGE/ARM``.

    :raises ~research.harness.study_file.StudyFileError: For a file that does not hold what a staged study must
        (:func:`~research.harness.study_file.read_stages`)
    :raises SystemExit: For a stage the file does not have
    """
    from research.harness.study_file import read_stages

    stages = read_stages(study, ENVS, tuple(ARMS), tuple(SUITE["seeds"]))["stages"]
    if stage not in stages:
        raise SystemExit(f"{study}: no stage {stage!r}; its stages: {', '.join(stages)}")
    seeds = [int(seed) for seed in SUITE["seeds"][stages[stage]["seeds"]]]
    runs: list[Run] = []
    for group in stages[stage]["groups"]:
        for env_id in group["envs"]:
            for name, arm in group["arms"].items():
                extra = {**group.get("overrides", {}), **{key: value for key, value in arm.items() if key != "arm"}}
                runs += [(arm["arm"], env_id, seed, json.dumps(extra), f"{stage}/{name}") for seed in seeds]
    return runs


def _zoo_dqn_block(env_id: str) -> dict[str, Any]:
    import rl_zoo3

    with open(Path(rl_zoo3.__file__).parent / "hyperparams" / "dqn.yml") as file:
        return dict(yaml.safe_load(file)[env_id])


def arm_settings(arm: str, env_id: str, extra: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
    """:return: The algorithm key and the Zoo block of an arm on an environment, overrides applied (strings as written)"""
    from sb3_bdqn.zoo_config import load_hyperparams

    algo, source, overrides = ARMS[arm] if arm in ARMS else ("bdqn", "bdqn", {})
    block = _zoo_dqn_block(env_id) if source == "zoo_dqn" else load_hyperparams("bdqn", env_id)
    for key in ("*", env_id):
        block.update(overrides.get(key, {}))
    block.update(extra or {})
    return algo, block


def _commit() -> str:
    """The commit of the imported ``sb3_bdqn`` (the code that runs): :func:`~research.harness.backends.code_commit`."""
    from research.harness.backends import code_commit

    return code_commit()


def model_path(folder: Path) -> Path | None:
    """The final model of a run's folder: RL Zoo's (``logs/ALGO/ENV_1/ENV.zip``), or ``model.zip`` of a run made before
    the runs were RL Zoo train runs; ``None`` if there is none."""
    if (folder / "model.zip").exists():
        return folder / "model.zip"
    found = sorted(folder.glob("logs/*/*/*.zip"))
    return found[0] if found else None


def run(arm: str, env_id: str, seed: int, out: Path, extra: dict[str, Any] | None = None, label: str | None = None) -> Path:
    """
    One run of the protocol: RL Zoo's train run (``sb3-bdqn train``) of the arm's block with its overrides, written as
    the run's hyperparameter file ``hyperparams.yml``, whose ``callback`` entry
    (:class:`~research.harness.suite_record.SuiteRecord`) records the curve, the compute and the final score.

    :return: The run's folder: ``hyperparams.yml``, ``evaluations.npz``, ``run.json`` and RL Zoo's log folder ``logs/``
        (the model, the monitor files, the settings RL Zoo used)
    """
    from sb3_bdqn.cli import main as sb3_bdqn_command

    folder = out / (label or arm) / f"{env_id}_{seed}"
    if (folder / "run.json").exists():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    commit = _commit()  # of the code imported now, before the tree can change under a long run
    algo, block = arm_settings(arm, env_id, extra)
    record = dict(
        arm=label or arm,
        algo=algo,
        env_id=env_id,
        seed=seed,
        hyperparams={
            key: (value if isinstance(value, (int, float, str, bool, type(None))) else repr(value))
            for key, value in block.items()
        },
    )
    protocol = dict(
        folder=str(folder.resolve()),
        env_id=env_id,
        seed=seed,
        n_timesteps=int(float(block["n_timesteps"])),
        curve_points=N_CURVE_POINTS,
        curve_episodes=CURVE_EPISODES,
        curve_seed_offset=CURVE_SEED_OFFSET,
        final_episodes=FINAL_EPISODES,
        final_seed_offset=FINAL_SEED_OFFSET,
        record=record,
        commit=commit,
    )
    settings = {env_id: {**block, "callback": [{"research.harness.suite_record.SuiteRecord": protocol}]}}
    (folder / "hyperparams.yml").write_text(yaml.safe_dump(settings, sort_keys=False))
    shutil.rmtree(folder / "logs", ignore_errors=True)  # an interrupted run starts again
    command = ["train", "--algo", algo, "--env", env_id, "--seed", str(seed), "--conf-file", str(folder / "hyperparams.yml")]
    command += ["-f", str(folder / "logs"), "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0"]
    status = sb3_bdqn_command(command)
    if status != 0 or not (folder / "run.json").exists():
        raise SystemExit(f"sb3-bdqn {' '.join(command)}: exit status {status}, no run.json in {folder}")
    return folder


def _seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds.extend(range(int(low), int(high or low) + 1))
    return seeds


def queue(
    arms: list[str], envs: list[str], seeds: list[int], jobs: int, out: Path, extra: str | None, label: str | None
) -> None:
    """The runs of a product of arms, environments and seeds (the same ``extra`` and ``label`` for all)."""
    _run_all([(arm, env_id, seed, extra, label) for seed, env_id, arm in itertools.product(seeds, envs, arms)], jobs, out)


def batch(study: Path, stage: str, jobs: int, out: Path) -> None:
    """The runs of one stage of a study file (:func:`expand`)."""
    _run_all(expand(study, stage), jobs, out)


def _run_all(todo: list[Run], jobs: int, out: Path) -> None:
    """Each run that has not finished, in its own process, ``jobs`` at a time."""
    todo = [item for item in todo if not (out / (item[4] or item[0]) / f"{item[1]}_{item[2]}" / "run.json").exists()]
    running: list[subprocess.Popen] = []
    for arm, env_id, seed, extra, label in todo:
        while len(running) >= jobs:
            running = [process for process in running if process.poll() is None]
            time.sleep(1)
        command = [sys.executable, "-m", "research.harness.classic_suite", "run", arm, env_id]
        command += ["--seed", str(seed), "--out", str(out.resolve())]
        if extra:
            command += ["--extra", extra]
        if label:
            command += ["--label", label]
        print(" ".join(command), flush=True)
        running.append(subprocess.Popen(command, cwd=ROOT))
    for process in running:
        process.wait()


def table(out: Path) -> None:
    for path in sorted(out.rglob("run.json")):
        record = json.loads(path.read_text())
        print(
            f"{record['arm']:28s} {record['env_id']:16s} s{record['seed']:<4d} {record['final_mean']:8.1f} "
            f"gs={record['gradient_steps']:7d} wall={record['train_wall_s']:7.1f}s members={record['n_members']}"
        )


def _row(record: dict[str, Any]) -> dict[str, Any]:
    """A run's row of the data files, from its record (``run.json``): its returns left out, its hyperparameters JSON."""
    row = {key: value for key, value in record.items() if key not in ("hyperparams", "final_returns", "final_lengths")}
    return row | {"hyperparams": json.dumps(record["hyperparams"], sort_keys=True)}


def collect(out: Path, data: Path) -> None:
    """
    The per-run data of ``out`` as four tidy CSV files in ``data``: ``classic_suite_runs.csv`` (a row per reporting
    run), ``classic_suite_search.csv`` (a row per search run, labels ``search/...``), ``classic_suite_timing.csv`` (a
    row per run of the timing sitting, labels ``timing/ARM``: both arms on one seed, two runs at a time on an otherwise
    idle machine) and ``classic_suite_curves.csv`` (a row per reporting run and evaluation point, the mean greedy
    return of its 10 episodes).
    """
    import pandas as pd

    runs, curves = [], []
    for path in sorted(out.rglob("run.json")):
        record = json.loads(path.read_text())
        runs.append(_row(record))
        evaluations = np.load(path.parent / "evaluations.npz")
        for timestep, returns in zip(evaluations["timesteps"], evaluations["results"], strict=True):
            curves.append(
                dict(
                    arm=record["arm"],
                    env_id=record["env_id"],
                    seed=record["seed"],
                    timestep=int(timestep),
                    mean_return=float(np.mean(returns)),
                )
            )
    frame = pd.DataFrame(runs)
    labelled = {prefix: frame.arm.str.startswith(f"{prefix}/") for prefix in ("search", "timing")}
    data.mkdir(parents=True, exist_ok=True)
    frame[~(labelled["search"] | labelled["timing"])].to_csv(data / "classic_suite_runs.csv", index=False)
    for prefix, rows in labelled.items():
        part = frame[rows]
        part.assign(arm=part.arm.str.removeprefix(f"{prefix}/")).to_csv(data / f"classic_suite_{prefix}.csv", index=False)
    curve_frame = pd.DataFrame(curves)
    curve_frame = curve_frame[~curve_frame.arm.str.contains("/", regex=False)]
    curve_frame.to_csv(data / "classic_suite_curves.csv", index=False)
    print(f"{len(frame)} runs -> {data}")


def sittings(timing: Any) -> Any:
    """
    The sitting of each row of ``classic_suite_timing.csv`` (a pandas frame): its ``sitting`` column, 1 where the file
    has none or a row lacks it (the first sitting's rows predate the column).
    """
    import pandas as pd

    if "sitting" not in timing:
        return pd.Series(1, index=timing.index)
    return timing.sitting.fillna(1).astype(int)


def add_timing(out: Path, data: Path) -> int:
    """
    Add a new timing sitting to ``classic_suite_timing.csv``: the runs labelled ``timing/ARM`` under ``out`` (both arms
    on one seed, two runs at a time on an otherwise idle machine) as the next ``sitting``. The rows of the sittings
    before stay, with their numbers (1 for rows of a file without the column); the report takes a BDQN / DQN ratio only
    within one sitting (:func:`research.report.classic_report.timing_table`).

    :param out: The sitting's runs' folder
    :param data: The data folder
    :return: The new sitting's number
    :raises SystemExit: If ``out`` has no timing run, two runs of one arm on one environment, or a run already added
    """
    import pandas as pd

    records = [json.loads(path.read_text()) for path in sorted(out.rglob("run.json"))]
    records = [record for record in records if record["arm"].startswith("timing/")]
    if not records:
        raise SystemExit(f"{out}: no run labelled timing/ARM")
    new = pd.DataFrame([_row(record) for record in records])
    new["arm"] = new.arm.str.removeprefix("timing/")
    if new.duplicated(["arm", "env_id"]).any():
        pairs = sorted(zip(new.arm, new.env_id, strict=True))
        raise SystemExit(f"{out}: a sitting runs each arm once per environment, got {pairs}")
    path = data / "classic_suite_timing.csv"
    old = pd.read_csv(path) if path.exists() else pd.DataFrame(columns=[*new.columns, "sitting"])
    old["sitting"] = sittings(old)
    key = ["arm", "env_id", "seed", "commit", "train_wall_s"]
    if not old.empty and not new[key].merge(old[key]).empty:
        raise SystemExit(f"{path}: the runs of {out} were added before")
    sitting = int(old.sitting.max()) + 1 if not old.empty else 1
    new = new.reindex(columns=[column for column in old.columns if column != "sitting"]).assign(sitting=sitting)
    pd.concat([old, new], ignore_index=True).to_csv(path, index=False)
    print(f"{len(new)} runs of {out} -> {path}, sitting {sitting}")
    return sitting


#: The label that :func:`promote` gives the rows of the block a promoted stage replaces
PREVIOUS = "bdqn_previous"


def promote(out: Path, label: str, data: Path, arm: str = "bdqn", envs: list[str] | None = None) -> list[str]:
    """
    Make the reporting runs of a study stage's arm (``label``, e.g. ``report_block/bdqn_ln``: the runs of a block
    changed in ``hyperparams/bdqn.yml``) the suite's ``arm`` rows of their environments in ``data``, where
    ``docs/benchmark.md`` reads them. The rows they replace, of the block before, stay as :data:`PREVIOUS` in each
    file: the runs, the curves, the timing sitting and the member diagnostics (the promoted models' are the rows of
    ``label`` in ``corrective_members.csv``, measured first by ``python -m research.harness.classic_members --out
    OUT --name corrective_members.csv``).

    :param out: The runs' folder (``run.json`` and ``evaluations.npz`` of each)
    :param label: The arm label of the runs to promote
    :param data: The data folder (``classic_suite_*.csv``)
    :param arm: The suite's arm they become
    :param envs: Only these environments (``None``: every one ``label`` ran on)
    :return: The environments promoted
    :raises SystemExit: If there is no such run, an environment was promoted before, or its members are not measured
    """
    import pandas as pd

    records = [json.loads(path.read_text()) | {"folder": path.parent} for path in sorted(out.rglob("run.json"))]
    records = [record for record in records if record["arm"] == label and (envs is None or record["env_id"] in envs)]
    if not records:
        raise SystemExit(f"{out}: no run labelled {label!r}")
    envs = sorted({record["env_id"] for record in records})
    incomplete = {env_id: n for env_id in envs if (n := sum(r["env_id"] == env_id for r in records)) != len(REPORT_SEEDS)}
    if incomplete:
        raise SystemExit(f"{out}: {label!r} has not run every reporting seed ({len(REPORT_SEEDS)}): {incomplete}")
    files = {name: data / f"classic_suite_{name}.csv" for name in ("runs", "curves", "timing", "members")}
    frames = {name: pd.read_csv(path) for name, path in files.items()}
    for env_id in envs:
        if ((frames["runs"].arm == PREVIOUS) & (frames["runs"].env_id == env_id)).any():
            raise SystemExit(f"{files['runs']}: {env_id} was promoted before (it has {PREVIOUS!r} rows)")
    measured = data / "corrective_members.csv"
    members = pd.read_csv(measured) if measured.exists() else pd.DataFrame(columns=["arm", "env_id", "seed"])
    members = members[(members.arm == label) & members.env_id.isin(envs)]
    missing = sorted({(r["env_id"], int(r["seed"])) for r in records} - set(zip(members.env_id, members.seed, strict=True)))
    if missing:
        raise SystemExit(f"{measured}: no member diagnostics of {label!r} on {missing} (run classic_members first)")
    for frame in frames.values():
        frame.loc[(frame.arm == arm) & frame.env_id.isin(envs), "arm"] = PREVIOUS
    rows = []
    curves = []
    for record in records:
        rows.append(_row(record) | {"arm": arm})
        evaluations = np.load(record["folder"] / "evaluations.npz")
        for timestep, returns in zip(evaluations["timesteps"], evaluations["results"], strict=True):
            curves.append(dict(arm=arm, env_id=record["env_id"], seed=record["seed"], timestep=int(timestep),
                               mean_return=float(np.mean(returns))))  # fmt: skip
    new = {"runs": pd.DataFrame(rows), "curves": pd.DataFrame(curves), "members": members.assign(arm=arm)}
    for name, frame in frames.items():
        if name in new:
            frame = pd.concat([frame, new[name].reindex(columns=frame.columns)], ignore_index=True)
        frame.to_csv(files[name], index=False, **({"float_format": "%.4g"} if name == "members" else {}))
    print(f"{label} -> {arm} on {', '.join(envs)} ({len(records)} runs); the rows replaced are {PREVIOUS!r}")
    return envs


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    sub = parser.add_subparsers(dest="command", required=True)
    run_parser = sub.add_parser("run")
    run_parser.add_argument("arm")
    run_parser.add_argument("env_id")
    run_parser.add_argument("--seed", type=int, default=0)
    queue_parser = sub.add_parser("queue")
    queue_parser.add_argument("arms")
    queue_parser.add_argument("envs")
    queue_parser.add_argument("--seeds", default="0-4")
    queue_parser.add_argument("--jobs", type=int, default=2)
    batch_parser = sub.add_parser("batch")
    batch_parser.add_argument("--study", type=Path, required=True, help="a study file, research/studies/NAME.yml")
    batch_parser.add_argument("--stage", required=True, help="one of its stages")
    batch_parser.add_argument("--jobs", type=int, default=2)
    table_parser = sub.add_parser("table")
    collect_parser = sub.add_parser("collect")
    promote_parser = sub.add_parser("promote", help="a study stage's runs of a changed block become the bdqn rows")
    promote_parser.add_argument("label", help="their arm label, e.g. report_block/bdqn_ln")
    promote_parser.add_argument("--envs", default=None, help="only these environments, comma-separated")
    timing_parser = sub.add_parser("add-timing", help="a new timing sitting's runs (labels timing/ARM) join the timing data")
    for each in (collect_parser, promote_parser, timing_parser):
        each.add_argument("--data", type=Path, default=ROOT / "docs" / "data")
    for each in (run_parser, queue_parser):
        each.add_argument("--extra", default=None, help="JSON object of block entries that replace the arm's")
        each.add_argument("--label", default=None, help="folder name of the runs (default: the arm)")
    for each in (run_parser, queue_parser, batch_parser, table_parser, collect_parser, promote_parser, timing_parser):
        each.add_argument("--out", type=Path, default=Path("runs/classic"))
    args = parser.parse_args(argv)
    from research.harness.study_file import StudyFileError

    try:
        _command(args)
    except StudyFileError as error:
        raise SystemExit(str(error)) from None


def _command(args: argparse.Namespace) -> None:
    if args.command == "run":
        run(args.arm, args.env_id, args.seed, args.out, json.loads(args.extra) if args.extra else None, args.label)
    elif args.command == "batch":
        batch(args.study, args.stage, args.jobs, args.out)
    elif args.command == "queue":
        queue(args.arms.split(","), args.envs.split(","), _seeds(args.seeds), args.jobs, args.out, args.extra, args.label)
    elif args.command == "collect":
        collect(args.out, args.data)
    elif args.command == "promote":
        promote(args.out, args.label, args.data, envs=args.envs.split(",") if args.envs else None)
    elif args.command == "add-timing":
        add_timing(args.out, args.data)
    else:
        table(args.out)


if __name__ == "__main__":
    main()
