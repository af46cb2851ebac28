"""
``python -m research``: reproduce a figure of the thesis' chapter 4 (:mod:`research.studies.thesis`) or a study
that the documentation reports (:mod:`research.harness.registry`).

::

    python -m research --list
    python -m research model-complexity --profile smoke
    python -m research model-complexity --profile full --jobs 2 --out runs/thesis-full
    python -m research all --profile full --backend ray --address auto
    python -m research sparse-rewards --profile full --seeds 2 --only hidden=50 C=500
    python -m research model-complexity --profile full --publish docs       # + its figures and per-run data into docs/
    python -m research update-rate --profile full --only C=50 --publish docs  # one part of it (docs/data/parts/update-rate/)
    python -m research report --data docs/data --page docs/results.md docs/beyond_the_thesis.md

A run names its profile (``--profile smoke`` or ``--profile full``: a bare command would start every run of the full
protocol) and runs one run at a time unless ``--jobs`` says more. ``--publish`` never replaces published data of another
profile, or of more runs, without ``--force``, and a smoke profile never publishes.

Finished runs under ``--out`` are reused (resumption); runs shared by two experiments run once. An experiment that lands
in parts (:mod:`~research.harness.parts`) publishes a subset with ``--only ... --publish``; the part that
completes it writes the whole. ``report`` rewrites
the generated sections of the results pages from the per-run data files alone
(:mod:`~research.report.results_page`), and writes nothing but those pages and the figures of their sections
(``images/`` beside a page with the Lunar Lander search); it checks every page before it writes any, and a missing
data folder or page, or a page without generated sections, stops it with a message naming what is missing (exit 2).
"""

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from research.harness.runner import Experiment

PROG = "python -m research"


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m research``."""
    from research.harness.registry import EXPERIMENTS
    from research.harness.runner import PROFILES

    listing = "\n".join(f"  {name:20s} {_source(e):20s} {e.title}" for name, e in EXPERIMENTS.items())
    parser = argparse.ArgumentParser(
        prog=PROG,
        description=(
            "Reproduce a figure of the thesis' chapter 4 or a study of the documentation: runs (resumable), tidy CSV "
            "results, PNG figures."
        ),
        epilog=(
            f"experiments:\n{listing}\n  {'all':20s} every thesis figure above, in this order\n\n"
            f"{PROG} report [--data DIR] [--page PAGE ...]: rewrite the results pages from the per-run data files"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("name", nargs="?", choices=[*EXPERIMENTS, "all"], metavar="NAME", help="experiment (see below)")
    parser.add_argument("--list", action="store_true", help="list the experiments and their runs per profile, then exit")
    parser.add_argument(
        "--profile",
        choices=PROFILES,
        default=None,
        help="required to run: full, the protocol of the reported results (hours); smoke, seconds (checks the pipeline)",
    )
    parser.add_argument("--seeds", type=int, default=None, help="number of seeds (default: the profile's)")
    parser.add_argument(
        "--first-seed",
        type=int,
        default=None,
        help="the first seed (default: the profile's: 10 for the Pendulum figures, whose settings were chosen on 0-9)",
    )
    parser.add_argument(
        "--jobs", type=int, default=1, help=f"local worker processes (default: 1; this machine has {os.cpu_count()} cores)"
    )
    others = "".join(f", runs/{e.out}-PROFILE for {name}" for name, e in EXPERIMENTS.items() if e.out != "thesis")
    parser.add_argument("--out", default=None, help=f"output directory (default: runs/thesis-PROFILE{others})")
    parser.add_argument("--backend", choices=("local", "ray"), default="local", help="local processes or Ray tasks")
    parser.add_argument("--address", default=None, help="Ray cluster address (--backend ray; default: a local Ray)")
    parser.add_argument(
        "--only",
        nargs="+",
        default=None,
        metavar="KEY=VALUE",
        help="a subset of the runs, e.g. --only hidden=50 C=500 (keys: hidden, C, seed, algo, variant, an override)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--publish",
        default=None,
        metavar="DOCS",
        help="then copy the figures and tables that the documentation shows into DOCS (e.g. docs); the runs of the "
        "experiment's parts published there are not run again; with --only: publish the subset as a part (for "
        "update-rate, sparse-rewards and lunar-lander), or its runs' own files (lunar-lander-search); never with the "
        "smoke profile, and never over published data of another profile or of more runs (unless --force)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="with --publish: replace the published data even where they are of another profile or of more runs",
    )
    parser.add_argument(
        "--publish-rerun",
        default=None,
        metavar="DOCS",
        help="then copy the per-run data file and summary into DOCS/data/reruns/NAME-COMMIT.csv and .json: a rerun of "
        "the runs published in DOCS (the same seeds and settings, e.g. on another machine), which the results page "
        "compares with them; for a thesis figure, all its runs, not with --publish",
    )
    return parser


#: The pages with generated sections, which ``report`` rewrites by default (paths from the repository's root)
REPORT_PAGES = (
    "docs/results.md",
    "docs/beyond_the_thesis.md",
    "docs/learning_quality.md",
    "docs/benchmark.md",
    "docs/modules/bdqn.md",
)


def build_report_parser() -> argparse.ArgumentParser:
    """The parser of ``python -m research report``."""
    parser = argparse.ArgumentParser(
        prog=f"{PROG} report",
        description=(
            "Rewrite the generated sections of the documentation's pages (tables, intervals, verdicts and their "
            "figures) from the per-run data files alone."
        ),
    )
    parser.add_argument("--data", default="docs/data", help="the folder of the data files (default: docs/data)")
    parser.add_argument(
        "--page",
        nargs="+",
        default=list(REPORT_PAGES),
        help=f"the pages to rewrite (default: {' '.join(REPORT_PAGES)})",
    )
    parser.add_argument("--print", action="store_true", help="print the sections instead of rewriting the page")
    return parser


def report_main(argv: Sequence[str]) -> int:
    """
    Run ``python -m research report``.

    :param argv: Arguments after ``report``
    :return: Exit status
    """
    from research.report import classic_report
    from research.report.lunar_lander_report import draw_lunar_lander_search
    from research.report.results_page import page_sections, render, update_page

    parser = build_report_parser()
    args = parser.parse_args(list(argv))
    if not Path(args.data).is_dir():
        parser.error(f"--data {args.data}: no such folder (the folder of the per-run data files, e.g. docs/data)")
    if not args.print:
        # every page checked before any is written
        for page in args.page:
            try:
                page_sections(page)
            except ValueError as error:
                parser.error(f"--page: {error}")
    if args.print:
        for name, content in render(args.data).items():
            print(f"## {name}\n\n{content}\n")
        return 0
    drawn_into = set()
    for page in args.page:
        names = update_page(page, args.data)
        print(f"{page}: rewrote the sections {', '.join(names)} from {args.data}")
        images = Path(page).parent / "images"
        if "lunar-lander-search" in names and images not in drawn_into:
            # the section's figures come from the same per-run files, next to the page (once for pages side by side)
            drawn_into.add(images)
            figures = draw_lunar_lander_search(args.data, images)
            print(f"{page}: drew {', '.join(str(figure) for figure in figures) or 'no figure (no runs on disk)'}")
        if "benchmark" in names:
            figures = classic_report.draw(Path(args.data), images)
            print(f"{page}: drew {', '.join(str(figure) for figure in figures)}")
    return 0


def _source(experiment: "Experiment") -> str:
    """Where an experiment comes from: its thesis figure, or the documentation page that reports it."""
    return f"Fig. {experiment.figure}" if experiment.figure else experiment.page


def _print_list(args: argparse.Namespace) -> None:
    """``--list``: each experiment, where it comes from, its runs per profile and its title."""
    from research.harness.registry import EXPERIMENTS

    for name, experiment in EXPERIMENTS.items():
        runs = {
            profile: len({s.run_id for s in experiment.specs(profile, args.seeds, args.first_seed)})
            for profile in ("smoke", "full")
        }
        more = " + a follow-up chosen from them" if experiment.follow_up is not None else ""
        counts = f"runs: smoke {runs['smoke']}, full {runs['full']}{more}"
        print(f"{name:20s} {_source(experiment):20s} {counts}  {experiment.title}")


def main(argv: Sequence[str] | None = None) -> int:
    """
    Run ``python -m research``.

    :param argv: Arguments after ``python -m research`` (``sys.argv[1:]`` when ``None``)
    :return: Exit status
    """
    from research.studies.thesis import THESIS_EXPERIMENTS

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["report"]:
        return report_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.list:
        _print_list(args)
        return 0
    if args.name is None:
        parser.error("NAME is required (or --list)")
    if args.seeds is not None and args.seeds <= 0:
        parser.error("--seeds must be positive")
    if args.first_seed is not None and args.first_seed < 0:
        parser.error("--first-seed must be 0 or more")
    if args.jobs < 1:
        parser.error(f"--jobs must be 1 or more, got {args.jobs}")
    names = list(THESIS_EXPERIMENTS) if args.name == "all" else [args.name]
    if args.profile is None:
        parser.error(_profile_required(names, args))
    only = None
    if args.only:
        if any("=" not in item for item in args.only):
            parser.error("--only takes KEY=VALUE pairs")
        only = dict(item.split("=", 1) for item in args.only)
    _check_publishing(parser, args, names, only)
    for name in names:
        _run_one(name, args, only)
    return 0


def _profile_required(names: Sequence[str], args: argparse.Namespace) -> str:
    """The error of a command without ``--profile``: what each profile would run."""
    from research.harness.registry import EXPERIMENTS

    counts = {
        profile: len({spec.run_id for name in names for spec in EXPERIMENTS[name].specs(profile, args.seeds, args.first_seed)})
        for profile in ("smoke", "full")
    }
    more = " (+ a follow-up chosen from them)" if any(EXPERIMENTS[name].follow_up is not None for name in names) else ""
    return (
        f"--profile is required: --profile smoke ({counts['smoke']} runs{more}, seconds each: checks the pipeline) or "
        f"--profile full ({counts['full']} runs{more}, the protocol of the reported results: minutes to hours of CPU "
        f"time each; --list shows the runs, --jobs N runs N at a time)"
    )


def _check_publishing(
    parser: argparse.ArgumentParser, args: argparse.Namespace, names: Sequence[str], only: dict[str, str] | None
) -> None:
    """
    Refuse ``--publish`` and ``--publish-rerun`` where they cannot publish what the runs make, where the profile is
    not published (smoke), and (before any run, without ``--force``) where the runs would replace published data of
    another profile or of more runs.
    """
    from research.harness.parts import check_part
    from research.harness.registry import EXPERIMENTS, PUBLISHED_PROFILES, check_replacing, select_specs
    from research.studies.thesis import THESIS_EXPERIMENTS

    if args.publish_rerun is not None and (
        args.publish is not None or only is not None or args.name not in THESIS_EXPERIMENTS
    ):
        parser.error(
            f"--publish-rerun: the experiment must be a thesis figure ({', '.join(THESIS_EXPERIMENTS)}; got {args.name}), "
            "run whole (no --only), without --publish"
        )
    if args.publish is not None and not any(EXPERIMENTS[name].publish for name in names):
        parser.error(f"--publish: {args.name} has no files that the documentation shows")
    if args.force and args.publish is None:
        parser.error("--force goes with --publish")
    if (args.publish is not None or args.publish_rerun is not None) and args.profile not in PUBLISHED_PROFILES:
        option = "--publish" if args.publish is not None else "--publish-rerun"
        parser.error(
            f"{option}: the {args.profile} profile never publishes (its runs check the pipeline; the documentation "
            f"reports the profile {', '.join(PUBLISHED_PROFILES)}): run with --profile full, or without {option}"
        )
    if args.publish is not None and not args.force:
        for name in names:
            experiment = EXPERIMENTS[name]
            if only and not (experiment.in_parts and experiment.publish):
                continue  # a subset publishes its runs' own files only (checked below)
            # an experiment in parts writes the whole once they complete: all its runs
            runs = (
                None
                if experiment.follow_up is not None
                else len({spec.run_id for spec in experiment.specs(args.profile, args.seeds, args.first_seed)})
            )
            try:
                check_replacing(name, args.publish, args.profile, runs)
            except ValueError as error:
                parser.error(f"--publish: {error}")
    if args.publish is not None and only:
        whole = [name for name in names if not (EXPERIMENTS[name].publish_runs or EXPERIMENTS[name].in_parts)]
        if whole:
            parser.error(
                f"--publish with --only: {', '.join(whole)} publishes the data file and figures of all its runs, not of "
                "a subset (run it whole to publish)"
            )
        for name in names:
            experiment = EXPERIMENTS[name]
            if experiment.in_parts:
                try:
                    check_part(
                        experiment,
                        only,
                        select_specs(experiment.specs(args.profile, args.seeds, args.first_seed), only),
                        args.publish,
                    )
                except ValueError as error:
                    parser.error(f"--publish with --only: {error}")


def _run_one(name: str, args: argparse.Namespace, only: dict[str, str] | None) -> None:
    """Run one experiment of ``python -m research`` (or a subset of it) and publish it as ``args`` say."""
    from research.harness.parts import is_complete, load_parts, write_part
    from research.harness.registry import EXPERIMENTS, check_replacing, default_out, run_experiment, select_specs

    experiment = EXPERIMENTS[name]
    options = dict(
        profile=args.profile,
        seeds=args.seeds,
        jobs=args.jobs,
        out=args.out,
        backend=args.backend,
        address=args.address,
        progress=not args.no_progress,
        first_seed=args.first_seed,
    )
    all_specs = experiment.specs(args.profile, args.seeds, args.first_seed)
    subset = select_specs(all_specs, only) if only else all_specs
    as_part = args.publish is not None and only is not None and experiment.in_parts
    summary = run_experiment(name, only=only, parts_from=args.publish, **options)
    root = args.out or default_out(name, args.profile)
    where = os.path.join(root, name)
    print(
        f"{name}: {summary['n_runs']} runs, {summary['wall_time_s']:.0f} s wall, {summary['compute_time_s']:.0f} s "
        f"compute; figures {', '.join(summary['figures'])} and summary.csv / summary.json in {where}"
    )
    print(json.dumps(summary["headline"], default=str)[:2000])
    if args.publish_rerun is not None:
        from research.harness.registry import publish_rerun

        written = publish_rerun(name, where, args.publish_rerun)
        print(f"{name}: copied the rerun {', '.join(str(path) for path in written)}")
        return
    if args.publish is None or not experiment.publish:
        return
    if as_part:
        assert only is not None
        written = write_part(experiment, only, subset, where, os.path.join(root, "runs"), args.publish)
        print(f"{name}: published the part {', '.join(str(path) for path in written)}")
        if not is_complete(load_parts(name, args.publish), all_specs):
            return
        print(f"{name}: its parts hold all its runs; writing the whole experiment from them")
        summary = run_experiment(name, only=None, parts_from=args.publish, **options)
    published_subset = only is not None and not as_part
    if not published_subset and not args.force:
        try:  # the runs made (a follow-up's included), before anything is copied
            check_replacing(name, args.publish, args.profile, int(summary["n_runs"]))
        except ValueError as error:
            sys.exit(f"{PROG}: error: --publish: {error} (the runs are kept in {where})")
    _publish_whole(name, where, args.publish, subset=published_subset)


def _publish_whole(name: str, where: str, docs: str, subset: bool) -> None:
    """Copy an experiment's published files into ``docs``; for all its runs also retire what they replace."""
    from research.harness.parts import remove_parts
    from research.harness.registry import publish, retire

    written = publish(name, where, docs, subset=subset)
    print(f"{name}: copied {', '.join(str(path) for path in written)}")
    if subset:
        return
    removed = retire(name, docs) + remove_parts(name, docs)
    if removed:
        print(f"{name}: removed {', '.join(str(path) for path in removed)} (replaced by its data file)")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
