"""
Many runs: :func:`run_specs` executes specs in local worker processes (one torch thread each) or as Ray tasks
(``backend="ray"``) with a progress bar, writes one CSV per finished run under ``<out>/runs/`` (with its metadata,
value grids, evaluations, training episodes, final evaluations and model, atomically) plus a combined CSV and RL Zoo's
``logs/<algo>/<env>_<n>/evaluations.npz``
layout (:func:`write_zoo_logs`), and skips runs already finished there with the same settings.
"""

import functools
import json
import multiprocessing
import os
import platform
import time
import traceback
import warnings
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sb3_bdqn.common.io import atomic_write
from sb3_bdqn.zoo_config import hyperparams_dir
from research.harness.execution import RunResult, execute
from research.harness.runner import ROW_COLUMNS, RunSpec, resolve_hyperparams, settings_digest

BACKENDS = ("local", "ray")


def is_finished(spec: RunSpec, runs_dir: Path) -> bool:
    """Whether ``runs_dir`` holds this run, finished with the current settings."""
    csv_path, json_path = runs_dir / f"{spec.run_id}.csv", runs_dir / f"{spec.run_id}.json"
    if not (csv_path.exists() and json_path.exists()):
        return False
    stored = json.loads(json_path.read_text()).get("settings_digest")
    if stored != settings_digest(spec):
        warnings.warn(f"run {spec.run_id}: its settings changed since it ran (Zoo file edited?), running it again")
        return False
    return True


def _init_worker() -> None:
    import torch as th

    th.set_num_threads(1)


def cpu_model() -> str:
    """
    The processor's model name (``model name`` of ``/proc/cpuinfo`` on Linux, ``platform.processor()`` elsewhere);
    ``""`` where neither says. Two machines of one architecture can give different floating-point results (e.g. through
    the SIMD paths NumPy and torch pick at run time), so the model is part of what a run records.
    """
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as cpuinfo:
            for line in cpuinfo:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or ""


def machine() -> str:
    """One line: architecture, processor model, cores, GPU (if any), library versions (NumPy's among them)."""
    import numpy as np
    import stable_baselines3
    import torch as th

    gpu = th.cuda.get_device_name(0) if th.cuda.is_available() else "no GPU"
    return (
        f"{platform.machine()} {cpu_model()}".strip()
        + f", {os.cpu_count()} cores, {gpu}, python {platform.python_version()}, numpy {np.__version__}, "
        f"torch {th.__version__}, SB3 {stable_baselines3.__version__}"
    )


#: What runs, relative to the checkout's top: the package, its Zoo files and the harness with the studies' settings
CODE_PATHS = ("sb3_bdqn", "hyperparams", "research/harness", "research/studies")


def code_commit() -> str:
    """
    The commit of the checkout of the imported ``sb3_bdqn`` (the code that runs), with ``-dirty`` where the tracked
    files of :data:`CODE_PATHS` (the package, ``hyperparams/``, the harness and the studies' settings) have changes;
    ``"unknown"`` outside a git checkout. Changes elsewhere in the checkout (e.g. ``docs/`` after a part was published
    into it, or the report generators) do not change what runs.
    """
    import subprocess

    import sb3_bdqn

    where = Path(sb3_bdqn.__file__).resolve().parent
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"], cwd=where, capture_output=True, text=True, check=True
        ).stdout.strip()
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=top, capture_output=True, text=True, check=True
        ).stdout.strip()
        changes = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *CODE_PATHS],
            cwd=top,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{commit}-dirty" if changes else commit


_Result = tuple[RunResult, dict[str, Any]]


def _run_worker(spec: RunSpec) -> _Result:
    """Worker (a local process or a Ray task): execute a run; the caller writes its files."""
    _init_worker()
    start = time.perf_counter()
    result = execute(spec)
    _, kwargs, source = resolve_hyperparams(spec)
    meta = dict(
        spec=spec.identity(),
        variant=spec.variant,
        run_id=spec.run_id,
        hyperparams_source=source,
        settings_digest=settings_digest(spec),
        hyperparams_dir=str(hyperparams_dir()),
        constructor_kwargs={key: repr(value) for key, value in kwargs.items()},
        total_wall_time_s=time.perf_counter() - start,
        host=platform.node(),
        commit=code_commit(),
    )
    return result, meta


def _write_bytes(data: bytes, file: Any) -> None:
    file.write(data)


def _save_run(spec: RunSpec, runs_dir: Path, outcome: _Result) -> None:
    """
    Write a run's value grids, evaluations, training episodes, final evaluations, model and metadata, then (last,
    marking it finished) its CSV.
    """
    result, meta = outcome
    values, evaluations, final, model = result.values, result.evaluations, result.final_evaluations, result.model

    def write(name: str, data: bytes) -> None:
        atomic_write(runs_dir / f"{spec.run_id}.{name}", name.rsplit(".", 1)[-1], functools.partial(_write_bytes, data))

    if values is not None:
        atomic_write(runs_dir / f"{spec.run_id}.npz", "npz", lambda file: np.savez_compressed(file, values=values))
    if evaluations is not None:
        atomic_write(runs_dir / f"{spec.run_id}.evaluations.npz", "npz", lambda file: np.savez(file, **evaluations))  # type: ignore[arg-type]
    episodes = {column: result.episodes[column].to_numpy() for column in result.episodes.columns}
    atomic_write(runs_dir / f"{spec.run_id}.episodes.npz", "npz", lambda file: np.savez_compressed(file, **episodes))
    if final is not None:
        write("final.json", json.dumps({str(episodes): value for episodes, value in final.items()}).encode())
    if model is not None:
        write("zip", model)
    write("json", json.dumps(meta, indent=2).encode())
    write("csv", result.rows.to_csv(index=False).encode())


_Outcome = tuple[RunSpec, _Result | None, BaseException | None]


def zoo_folder(spec: RunSpec) -> str:
    """
    A run's folder in RL Zoo's layout, ``<algo>/<env>_<n>``: ``<env>`` is the env id with ``/`` written ``-`` (as
    RL Zoo names its run folders), ``<n>`` the digest at the end of :attr:`~research.harness.runner.RunSpec.run_id`
    read as a hexadecimal number, so the folder is the same wherever and whenever the run is written, and distinct
    for distinct runs.
    """
    return f"{spec.algo}/{spec.env_id.replace('/', '-')}_{int(spec.run_id.rsplit('-', 1)[1], 16)}"


def write_zoo_logs(specs: Sequence[RunSpec], rows: pd.DataFrame, runs_dir: Path, logs_dir: Path) -> pd.DataFrame:
    """
    Write the evaluations of finished runs in RL Zoo's layout, so that RL Zoo's ``all_plots`` (and rliable through
    it) reads them: ``<logs_dir>/<algo>/<env>_<n>/evaluations.npz`` (:func:`zoo_folder`) with the keys and shapes
    of SB3's ``EvalCallback``, and ``<logs_dir>/index.csv``, one row per spec, naming each folder's run. Runs without
    evaluations (e.g. ``n_eval_episodes=0``) get no folder; folders of an earlier index that ``specs`` no longer name are
    removed.

    :param specs: The runs
    :param rows: Their rows (:func:`run_specs`), for the columns of the index
    :param runs_dir: Where the runs' files are (``<run_id>.evaluations.npz``)
    :param logs_dir: The layout's root (RL Zoo's ``-f`` folder)
    :return: The index: ``folder``, ``run_id``, ``variant``, ``algo``, ``env_id``, ``seed``, ``hidden``, ``C``,
        ``gradient_steps``
    """
    meta = rows.drop_duplicates("run_id").set_index("run_id")
    evaluated = set(rows.loc[rows["score"].notna(), "run_id"])
    entries, missing = [], []
    for spec in specs:
        source = runs_dir / f"{spec.run_id}.evaluations.npz"
        if not source.exists():
            if spec.run_id in evaluated:
                missing.append(spec.run_id)
            continue
        folder = zoo_folder(spec)
        data = source.read_bytes()
        atomic_write(logs_dir / folder / "evaluations.npz", "npz", functools.partial(_write_bytes, data))
        run = meta.loc[spec.run_id]
        entries.append(
            dict(
                folder=folder,
                run_id=spec.run_id,
                variant=spec.variant,
                algo=spec.algo,
                env_id=spec.env_id,
                seed=spec.seed,
                hidden=run["hidden"],
                C=run["C"],
                gradient_steps=run["gradient_steps"],
            )
        )
    if missing:
        warnings.warn(
            f"{len(missing)} run(s) finished before their evaluations were kept have no evaluations.npz in "
            f"{logs_dir} (delete {runs_dir}/<run_id>.csv to run one again): {sorted(set(missing))}"
        )
    index = pd.DataFrame(entries, columns=list(_INDEX_COLUMNS)).drop_duplicates(ignore_index=True)
    index_path = logs_dir / "index.csv"
    if index_path.exists():
        for folder in set(pd.read_csv(index_path)["folder"]) - set(index["folder"]):
            (logs_dir / folder / "evaluations.npz").unlink(missing_ok=True)
            if (logs_dir / folder).is_dir() and not any((logs_dir / folder).iterdir()):
                (logs_dir / folder).rmdir()
    if entries or index_path.exists():
        atomic_write(index_path, "csv", lambda file: file.write(index.to_csv(index=False).encode()))
    return index


_INDEX_COLUMNS = ("folder", "run_id", "variant", "algo", "env_id", "seed", "hidden", "C", "gradient_steps")


def _local_results(todo: Sequence[RunSpec], jobs: int) -> Iterator[_Outcome]:
    """
    Execute runs in ``jobs`` spawned local processes, yielding each as it finishes; with ``jobs=1``, one after the
    other in this process (no start-up cost; this process's torch then uses one thread).
    """
    if jobs <= 1:
        for spec in todo:
            try:
                yield spec, _run_worker(spec), None
            except Exception as error:
                yield spec, None, error
        return
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=max(1, jobs), mp_context=context, initializer=_init_worker) as executor:
        futures: dict[Future, RunSpec] = {executor.submit(_run_worker, spec): spec for spec in todo}
        for future in as_completed(futures):
            failure = future.exception()
            yield futures[future], None if failure is not None else future.result(), failure


def _ray_results(todo: Sequence[RunSpec], address: str | None) -> Iterator[_Outcome]:
    """
    Execute runs as Ray tasks (one CPU each), yielding each as it finishes. Connects to ``address`` unless Ray is
    initialised already; without an address, a local Ray instance is started (``ray.init()``).
    """
    try:
        import ray
    except ImportError as error:
        raise ImportError("backend='ray' needs Ray: pip install 'sb3-bdqn[ray]'") from error
    if not ray.is_initialized():
        if address is None:
            ray.init(include_dashboard=False)
        else:
            ray.init(address=address)
    task = ray.remote(num_cpus=1, max_retries=0)(_run_worker)
    pending = {task.remote(spec): spec for spec in todo}
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            spec = pending.pop(ref)
            try:
                yield spec, ray.get(ref), None
            except Exception as error:
                yield spec, None, error


def run_specs(
    specs: Iterable[RunSpec],
    out: str | Path,
    jobs: int = 2,
    progress: bool = True,
    combined_csv: str | None = "results.csv",
    backend: str = "local",
    address: str | None = None,
    runs_dir: str | Path | None = None,
    zoo_logs: str | None = "logs",
) -> pd.DataFrame:
    """
    Execute runs in parallel (local processes or Ray tasks); runs already finished in ``runs_dir`` are read, not
    rerun.

    :param specs: The runs; specs with equal :attr:`~research.harness.runner.RunSpec.run_id` run once (each keeps
        its own ``variant`` label in the returned rows)
    :param out: Output directory of the combined CSV (and, by default, of ``runs/``)
    :param jobs: Number of local worker processes (each uses one torch thread; 1: runs one after the other in this
        process); Ray schedules by its own resources
    :param progress: Show a tqdm progress bar over the runs
    :param combined_csv: File name under ``out`` for the rows of all ``specs``, ``None`` for none
    :param backend: ``"local"`` (a process pool) or ``"ray"`` (Ray tasks, :func:`ray.remote`; needs the ``ray``
        extra). Either way the caller's process writes the files, so Ray workers need no shared file system
    :param address: Ray cluster address for ``backend="ray"`` (``None``: an initialised Ray, else a local one)
    :param runs_dir: Where the per-run files live (default ``<out>/runs``): ``<run_id>.csv`` (rows),
        ``<run_id>.json`` (settings, wall time, the code's commit), ``<run_id>.npz`` (value grids, if any),
        ``<run_id>.evaluations.npz`` (the greedy episodes of each evaluation, if any), ``<run_id>.episodes.npz``
        (the training episodes), ``<run_id>.final.json`` (final evaluations, if any) and ``<run_id>.zip`` (the
        final model, if asked for) per finished run, ``<run_id>.error`` for a failed one. A run found there is reused
        while its settings are those the spec resolves to now (:func:`~research.harness.runner.settings_digest`),
        else it runs again
    :param zoo_logs: Folder under ``out`` for the evaluations of ``specs`` in RL Zoo's layout
        (:func:`write_zoo_logs`), ``None`` for none
    :return: The rows of all ``specs`` (columns :data:`~research.harness.runner.ROW_COLUMNS`)
    :raises RuntimeError: If a run failed (after all others finished; its traceback is in its ``.error`` file)
    """
    from tqdm.auto import tqdm

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    specs = list(specs)
    out = Path(out)
    runs_dir = Path(runs_dir) if runs_dir is not None else out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    unique: dict[str, RunSpec] = {}
    for spec in specs:
        unique.setdefault(spec.run_id, spec)
    todo = [spec for spec in unique.values() if not is_finished(spec, runs_dir)]
    failures: dict[str, str] = {}
    if todo:
        results = _local_results(todo, jobs) if backend == "local" else _ray_results(todo, address)
        done_before = len(unique) - len(todo)
        with tqdm(total=len(todo), desc=f"runs ({done_before} done before)", disable=not progress, unit="run") as bar:
            for spec, result, error in results:
                if error is not None or result is None:
                    message = "".join(traceback.format_exception(error)) if error is not None else "no result"
                    (runs_dir / f"{spec.run_id}.error").write_text(message)
                    failures[spec.run_id] = repr(error)
                else:
                    _save_run(spec, runs_dir, result)
                bar.update()
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed (tracebacks in {runs_dir}/<run_id>.error): {failures}")

    cache: dict[str, pd.DataFrame] = {}
    frames = []
    for spec in specs:
        if spec.run_id not in cache:
            cache[spec.run_id] = pd.read_csv(runs_dir / f"{spec.run_id}.csv").reindex(columns=list(ROW_COLUMNS))
        frames.append(cache[spec.run_id].assign(variant=spec.variant))
    rows = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=list(ROW_COLUMNS))
    rows = rows.drop_duplicates(subset=["run_id", "variant", "iteration", "episode"], ignore_index=True)
    if combined_csv is not None:
        atomic_write(out / combined_csv, "csv", lambda file: file.write(rows.to_csv(index=False).encode()))
    if zoo_logs is not None:
        write_zoo_logs(specs, rows, runs_dir, out / zoo_logs)
    return rows
