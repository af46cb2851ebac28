"""
Run SB3's own DQN tests against BDQN: ``python scripts/run_sb3_suite.py`` (``make sb3-tests``).

The tests come from SB3's source distribution on the package registry, for the installed version of SB3
(``pip download --no-deps --no-binary :all: stable-baselines3==VERSION``), downloaded once into a cache folder;
only their ``tests/`` and ``pyproject.toml`` (pytest's settings) are unpacked, so the installed SB3 is the one
tested. ``scripts/sb3_suite_conftest.py`` becomes their ``conftest.py``: it replaces ``stable_baselines3.DQN`` by
``sb3_bdqn.BDQN`` and marks the tests whose premise contradicts BDQN as expected failures. The selection is
``-k "dqn or DQN" --ignore=tests/test_utils.py``; ``--reference`` runs it on SB3's DQN itself. Arguments after
``--`` go to pytest (e.g. ``-- -n 2 -x``).
"""

import argparse
import os
import pathlib
import shlex
import shutil
import subprocess
import sys
import tarfile

REPOSITORY = pathlib.Path(__file__).resolve().parent.parent
CONFTEST = REPOSITORY / "scripts" / "sb3_suite_conftest.py"
SELECTION = ["-k", "dqn or DQN", "--ignore=tests/test_utils.py"]


def default_cache() -> pathlib.Path:
    """``$XDG_CACHE_HOME/sb3-bdqn/sb3-suite`` (``~/.cache/...`` without it)."""
    return pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache")) / "sb3-bdqn" / "sb3-suite"


def installed_sb3_version() -> str:
    import stable_baselines3

    return stable_baselines3.__version__


def sb3_tests(version: str, cache: pathlib.Path) -> pathlib.Path:
    """
    SB3's ``tests/`` and ``pyproject.toml`` of this version, unpacked from its source distribution (downloaded once).

    :param version: SB3's version
    :param cache: The cache folder
    :return: The folder that holds ``tests/``
    """
    folder = cache / f"stable_baselines3-{version}"
    if (folder / "tests").is_dir() and (folder / "pyproject.toml").is_file():
        return folder
    cache.mkdir(parents=True, exist_ok=True)
    archive = cache / f"stable_baselines3-{version}.tar.gz"
    if not archive.is_file():
        command = [sys.executable, "-m", "pip", "download", "--no-deps", "--no-binary", ":all:"]
        subprocess.run([*command, f"stable-baselines3=={version}", "-d", str(cache)], check=True)
    if not archive.is_file():
        raise FileNotFoundError(f"pip download gave no {archive.name} in {cache}")
    partial = cache / f"{folder.name}.partial"
    shutil.rmtree(partial, ignore_errors=True)
    prefix = f"{folder.name}/"
    with tarfile.open(archive) as tar:
        members = [
            member
            for member in tar.getmembers()
            if member.name.startswith(f"{prefix}tests/") or member.name == f"{prefix}pyproject.toml"
        ]
        tar.extractall(partial, members=members, filter="data")
    shutil.rmtree(folder, ignore_errors=True)
    (partial / folder.name).rename(folder)
    shutil.rmtree(partial)
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].strip())
    parser.add_argument("--version", default=None, help="SB3's version whose tests run (default: the installed one)")
    parser.add_argument("--cache", type=pathlib.Path, default=None, help=f"cache folder (default: {default_cache()})")
    parser.add_argument("--reference", action="store_true", help="run the selection on SB3's DQN (no replacement)")
    parser.add_argument("pytest_args", nargs="*", help="arguments for pytest, after --")
    args = parser.parse_args(argv)
    folder = sb3_tests(args.version or installed_sb3_version(), args.cache or default_cache())
    conftest = folder / "tests" / "conftest.py"
    if args.reference:
        conftest.write_text('"""SB3\'s tests on SB3\'s own DQN (the reference run of scripts/run_sb3_suite.py)."""\n')
    else:
        shutil.copyfile(CONFTEST, conftest)
    env = dict(os.environ)
    # this checkout's sb3_bdqn first, installed or not
    env["PYTHONPATH"] = os.pathsep.join([str(REPOSITORY), *filter(None, [env.get("PYTHONPATH")])])
    command = [sys.executable, "-m", "pytest", "tests", *SELECTION, "-p", "no:cacheprovider", *args.pytest_args]
    print(f"{shlex.join(command)}  (in {folder})", flush=True)
    return subprocess.run(command, cwd=folder, env=env).returncode


if __name__ == "__main__":
    sys.exit(main())
