"""
Run the README's first example on seeds 0-4 and write ``docs/data/readme_example.csv``: ``python scripts/readme_example.py``.

The example is the README's first Python block, run as it stands but for its ``seed=0``, which becomes each seed in
turn (its evaluation environment keeps its own seed). Each seed runs in a process of its own, one after the other,
with one torch thread (``torch.set_num_threads(1)``, ``OMP_NUM_THREADS=1``) and at ``nice -n 15``, in a temporary
folder that takes the example's TensorBoard log, so nothing is written but the data file. About two CPU minutes per
seed. One row per seed: ``seed, score, std, n_members, wall_s, cpu_s, commit, date`` (the greedy score and its standard
deviation over the example's 10 evaluation episodes, the members merged into ``Q^T``, the run's wall and CPU seconds,
the commit of the code and the date, UTC).
"""

import argparse
import csv
import datetime
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parent.parent
README = REPOSITORY / "README.md"
DATA = REPOSITORY / "docs" / "data" / "readme_example.csv"
COLUMNS = ("seed", "score", "std", "n_members", "wall_s", "cpu_s", "commit", "date")
SEEDS = (0, 1, 2, 3, 4)

#: Runs the example's code in the child process and prints what the data file records, as JSON on the last line
_RUNNER = """
import json, sys, time
import torch
torch.set_num_threads(1)
code = sys.stdin.read()
wall, cpu = time.perf_counter(), time.process_time()
namespace = {"__name__": "__main__"}
exec(compile(code, "README.md", "exec"), namespace)
wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
record = dict(score=float(namespace["score"]), std=float(namespace["std"]), n_members=int(namespace["model"].n_members))
print(json.dumps(dict(record, wall_s=wall, cpu_s=cpu)))
"""


def example(readme: str) -> str:
    """The README's first Python block."""
    match = re.search(r"```python\n(.*?)```", readme, re.DOTALL)
    if match is None:
        raise ValueError(f"{README.name}: no ```python block")
    return match.group(1)


def with_seed(code: str, seed: int) -> str:
    """
    The example with its model's seed replaced.

    :param code: The example (its model built with ``seed=0,`` on a line of its own)
    :param seed: The seed
    :return: The example on that seed
    :raises ValueError: If the example has not exactly one such line
    """
    pattern = re.compile(r"^(\s*)seed=0,$", re.MULTILINE)
    if len(pattern.findall(code)) != 1:
        raise ValueError(f"{README.name}: the example must build its model with one line 'seed=0,'")
    return pattern.sub(rf"\g<1>seed={seed},", code)


def commit() -> str:
    """The commit of the code (``-dirty`` where the package differs from it), ``unknown`` outside git."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPOSITORY, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "sb3_bdqn"], cwd=REPOSITORY).returncode != 0
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("-dirty" if dirty else "")


def run_seed(code: str, seed: int) -> dict[str, object]:
    """One seed of the example in a process of its own (one thread, ``nice -n 15``, a temporary working folder)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPOSITORY), env.get("PYTHONPATH", "")]))
    command = [sys.executable, "-c", _RUNNER]
    if shutil.which("nice"):
        command = ["nice", "-n", "15", *command]
    with tempfile.TemporaryDirectory(prefix="readme-example-") as folder:
        result = subprocess.run(command, input=with_seed(code, seed), cwd=folder, env=env, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"seed {seed}: the example failed:\n{result.stderr[-3000:]}")
    record = json.loads(result.stdout.strip().splitlines()[-1])
    return dict(seed=seed, **record)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), help="the seeds (default: 0 1 2 3 4)")
    parser.add_argument("--out", type=Path, default=DATA, help=f"the data file (default: {DATA.relative_to(REPOSITORY)})")
    args = parser.parse_args(argv)
    code, version = example(README.read_text()), commit()
    rows = []
    for seed in args.seeds:
        record = run_seed(code, seed)
        record.update(commit=version, date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d"))
        rows.append(record)
        print(
            f"seed {seed}: greedy score {record['score']:.1f} +- {record['std']:.1f}, {record['n_members']} members, "
            f"{record['wall_s']:.0f} s wall, {record['cpu_s']:.0f} s CPU",
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({key: f"{row[key]:.2f}" if isinstance(row[key], float) else row[key] for key in COLUMNS})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
