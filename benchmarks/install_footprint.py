"""
What a plain install of sb3-bdqn adds beside torch: disk size, number of packages and install time, measured from
a wheel in a new virtual environment.

Steps: build the wheel of the checkout (``pip wheel --no-deps``), create a virtual environment, install
``torch==2.13.0`` (the CPU build), then time ``pip install WHEEL[EXTRAS]`` and compare ``site-packages`` and
``pip list`` before and after it. The time depends on pip's cache (downloads) and the machine.

Usage::

    python benchmarks/install_footprint.py [--extras experiments,box2d] [--work DIR] [--keep]
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TORCH = "torch==2.13.0"


def _run(*args: str | Path) -> str:
    return subprocess.run([str(arg) for arg in args], check=True, capture_output=True, text=True).stdout


def _size_mb(folder: Path) -> float:
    total = sum(path.stat().st_size for path in folder.rglob("*") if path.is_file() and not path.is_symlink())
    return total / 1e6


def _packages(python: Path) -> set[str]:
    listing = json.loads(_run(python, "-m", "pip", "list", "--format", "json"))
    return {entry["name"].lower() for entry in listing} - {"pip", "setuptools", "wheel"}


def build_wheel(out: Path, source: Path = ROOT) -> Path:
    """:return: The wheel of ``source`` built into ``out``"""
    _run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", "-w", out, source)
    return next(out.glob("sb3_bdqn-*.whl"))


def measure(wheel: Path, venv: Path, extras: str = "") -> dict[str, object]:
    """
    Install ``torch`` and then ``wheel[extras]`` into a new virtual environment ``venv``.

    :return: ``added_mb`` (site-packages growth), ``added_packages`` (names), ``seconds`` (the wheel's install)
    """
    _run(sys.executable, "-m", "venv", venv)
    python = venv / "bin" / "python"
    _run(python, "-m", "pip", "install", "--quiet", TORCH)
    site = Path(_run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").strip())
    size_before, packages_before = _size_mb(site), _packages(python)
    requirement = f"{wheel}[{extras}]" if extras else str(wheel)
    start = time.perf_counter()
    _run(python, "-m", "pip", "install", "--quiet", requirement)
    seconds = time.perf_counter() - start
    added = sorted(_packages(python) - packages_before)
    return {"added_mb": round(_size_mb(site) - size_before), "added_packages": added, "seconds": round(seconds)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--extras", default="", help="comma-separated extras, e.g. experiments,box2d")
    parser.add_argument("--source", type=Path, default=ROOT, help="the checkout to build (default: this one)")
    parser.add_argument("--work", type=Path, default=None, help="folder for the wheel and the venv (default: temporary)")
    parser.add_argument("--keep", action="store_true", help="keep the work folder")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="sb3-bdqn-install-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        wheel = build_wheel(work / "dist", args.source)
        result = measure(wheel, work / "venv", args.extras)
        print(f"{wheel.name}[{args.extras}] beside {TORCH}, python {sys.version.split()[0]}, {os.cpu_count()} cores")
        print(f"added: {result['added_mb']} MB, {len(result['added_packages'])} packages, {result['seconds']} s")
        print("packages:", " ".join(result["added_packages"]))  # type: ignore[arg-type]
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
