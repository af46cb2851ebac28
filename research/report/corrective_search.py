"""
The corrective-boosting options screened on the search seeds, and the chosen setting on the reporting seeds: the
per-run rows of ``research/harness/classic_suite.py`` runs (labels ``screen_dropin/ARM`` for the search seeds,
``report_dropin/ARM`` for the reporting seeds, ``heldout_dropin/ARM`` for the held-out seeds, ``screen_block/ARM`` and
``screen_block_small/ARM`` for the package's blocks, ``report_block/ARM`` and ``heldout_block/ARM`` for the setting
chosen per environment; the stages of ``research/studies/corrective_boosting.yml``) as one tidy CSV, and the tables and
verdicts of the BDQN page's corrective-boosting section from it (with the classic suite's reporting runs,
``classic_suite_runs.csv`` beside it, for the block alone and DQN on the reporting seeds).

Subcommands::

    python -m research.report.corrective_search collect RUNS_DIR [--data docs/data/corrective_search.csv]
    python -m research.report.corrective_search report [--data docs/data/corrective_search.csv] [--page docs/modules/bdqn.md]

``collect`` reads every ``run.json`` under ``RUNS_DIR``; ``report`` rewrites the page's generated section
(:data:`SECTION`, which ``python -m research report`` rewrites with the other pages') from the CSV alone, so the table
recomputes exactly from the committed data.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from research.harness.classic_suite import ENVS, GOAL as ZOO_BAR, PREVIOUS, SUITE
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci
from research.report.pages import rewrite_page
from research.report.verdicts import AGAINST, plural, side


ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "docs" / "data" / "corrective_search.csv"
PAGE = ROOT / "docs" / "modules" / "bdqn.md"
STUDY = ROOT / "research" / "studies" / "corrective_boosting.yml"
#: The page's generated section (:mod:`research.report.pages`), rewritten by ``python -m research report`` too
SECTION = "corrective-search"
#: The arm of the classic suite that the drop-in check's BDQN arms start from (RL Zoo's DQN block, run by BDQN): a stage
#: with such an arm is one of the drop-in check's, any other one of the package's blocks
DROP_IN_ARM = "bdqn_zoo"


def stage_prefixes(study: Path, drop_in: bool, seeds: str) -> tuple[str, ...]:
    """
    The run labels' prefixes (``STAGE/``) of the study's stages of one kind on one seed set, in the file's order.

    :param study: The study file (``research/studies/corrective_boosting.yml``)
    :param drop_in: The drop-in check's stages (an arm starts from :data:`DROP_IN_ARM`), else the package's blocks'
    :param seeds: The stages' seed set: ``"search"``, ``"report"`` or ``"held_out"``
    """
    stages = yaml.safe_load(study.read_text())["stages"]
    return tuple(
        f"{name}/"
        for name, stage in stages.items()
        if stage["seeds"] == seeds
        and drop_in == any(arm["arm"] == DROP_IN_ARM for group in stage["groups"] for arm in group["arms"].values())
    )


#: The drop-in check's stages (RL Zoo's DQN blocks): its screens on the search seeds (the options, n-step returns, the
#: setting on the other environments), the settings they chose on the reporting and on the held-out seeds
SEARCH = stage_prefixes(STUDY, True, "search")
REPORT = stage_prefixes(STUDY, True, "report")
HELD_OUT = stage_prefixes(STUDY, True, "held_out")
#: The DQN arms of the drop-in check: RL Zoo's block as it is (the bar's), and with the n-step returns of the ``_n3`` arms
DQN, DQN_N3 = "dqn", "dqn_n3"
#: The options screened on the package's own blocks, on the search seeds (``screen_block``, ``screen_block_small``,
#: ``screen_block_nstep``, ...)
BLOCKS = stage_prefixes(STUDY, False, "search")
#: The setting chosen per environment on the reporting and the held-out seeds (the stages ``report_block`` and
#: ``heldout_block``); where ``report_block`` has no run of an environment, the chosen setting there is the block alone
CHOSEN_REPORT, CHOSEN_HELD_OUT = "report_block/", "heldout_block/"
#: The other checks of the package's blocks on the reporting and the held-out seeds (e.g. ``report_block_window``): each
#: an option on a block, beside the chosen setting and DQN on the same seeds
BLOCK_CHECKS = tuple(
    prefix
    for prefix in (*stage_prefixes(STUDY, False, "report"), *stage_prefixes(STUDY, False, "held_out"))
    if prefix not in (CHOSEN_REPORT, CHOSEN_HELD_OUT)
)
#: The bar of the drop-in check: BDQN with RL Zoo's DQN block for Acrobot-v1, ``net_arch=[64]``, 30,000 steps
GOAL = -150.0
COLUMNS = (
    "arm",
    "algo",
    "env_id",
    "seed",
    "env_steps",
    "gradient_steps",
    "train_wall_s",
    "train_cpu_s",
    "n_members",
    "final_mean",
    "final_std",
    "commit",
    "date",
    "hyperparams",
    # from ``curve_fit`` (runs made since d81d84b): the last merge's fit at the end of training
    "final_fit_error",
    "final_residual_rms",
    "start_value_predicted",
    "start_value_returned",
)


def collect(runs: Path, data: Path) -> None:
    """
    Write a row per run (``run.json`` under ``runs``) to ``data``; the rows already in ``data`` stay, except those of
    the same arm, environment and seed as a collected run, which it replaces.
    """
    rows = []
    for path in sorted(runs.rglob("run.json")):
        record = json.loads(path.read_text())
        row = {key: record.get(key) for key in COLUMNS}
        row["hyperparams"] = json.dumps(record["hyperparams"], sort_keys=True)
        fits = [fit for fit in record.get("curve_fit") or [] if fit is not None]
        row["final_fit_error"], row["final_residual_rms"] = fits[-1] if fits else (None, None)
        rows.append(row)
    frame = pd.DataFrame(rows, columns=list(COLUMNS))
    if data.exists():
        kept = pd.read_csv(data, float_precision="round_trip").reindex(columns=list(COLUMNS))
        key = ["arm", "env_id", "seed"]
        new = frame.set_index(key).index
        frame = pd.concat([kept[~kept.set_index(key).index.isin(new)], frame], ignore_index=True)
    frame = frame.sort_values(["env_id", "arm", "seed"])
    data.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(data, index=False)
    print(f"{len(frame)} runs -> {data}")


def table(data: Path) -> str:
    """
    :return: The Markdown of the section: the search table (per arm, each search seed's final score over 100 greedy
        episodes, their mean, the gradient steps and the mean wall time of ``learn`` per run) and the reporting seeds'
        table and verdict
    """
    frame = pd.read_csv(data)
    search = frame[frame.arm.str.startswith(SEARCH)]
    lines = ["**Search seeds** (every choice was made here):", "", *_score_rows(search), ""]
    block = frame[frame.arm.str.startswith(BLOCKS)]
    if len(block):
        lines += _block_rows(block)
    for prefixes, title in ((REPORT, "Reporting seeds"), (HELD_OUT, "Held-out seeds")):
        part = _seed_set(frame, prefixes)
        if len(part):
            lines += [f"**{title}** (no choice was made on them):", "", *_score_rows(part), "", _verdict(part), ""]
    lines += _pooled_verdict(frame)
    suite_file = data.parent / "classic_suite_runs.csv"
    suite = pd.read_csv(suite_file) if suite_file.exists() else None
    lines += _chosen_rows(frame, suite)
    lines += _block_check_rows(frame, suite)
    lines += _member_rows(data.parent)
    commits = ", ".join(sorted(frame.commit.unique()))
    dates = ", ".join(sorted(frame.date.unique()))
    lines.append(f"{len(frame)} runs, made at commits {commits} on {dates}.")
    return "\n".join(lines)


def _seed_table(seeds: list[int], columns: list[str]) -> list[str]:
    """The header of a table with a row per environment and arm: a column per seed, then ``columns``."""
    return [
        "| env | arm | " + " | ".join([*(f"seed {seed}" for seed in seeds), *columns]) + " |",
        "| --- | --- | " + " | ".join("---" for _ in [*seeds, *columns]) + " |",
    ]


def _score_rows(frame: pd.DataFrame) -> list[str]:
    seeds = sorted(frame.seed.unique())
    lines = _seed_table(seeds, ["mean", "gradient steps", "wall time of learn"])
    for (env_id, arm), group in frame.groupby(["env_id", "arm"], sort=True):
        scores = {int(seed): float(score) for seed, score in zip(group.seed, group.final_mean, strict=True)}
        cells = [f"{scores[seed]:.1f}" if seed in scores else "not run" for seed in seeds]
        mean = f"{np.mean(list(scores.values())):.1f}" if len(scores) == len(seeds) else f"({plural(len(scores), 'seed')})"
        steps = f"{int(group.gradient_steps.iloc[0]):,}"
        lines.append(
            f"| {env_id} | `{arm.split('/')[-1]}` | " + " | ".join(cells) + f" | {mean} | {steps} | "
            f"{group.train_wall_s.mean():.0f} s |"
        )
    return lines


def _block_rows(frame: pd.DataFrame) -> list[str]:
    """
    The options on the package's blocks, on the search seeds: per environment and arm each seed's score, their mean,
    the diagnostics each option aims at (means over the seeds), the compute, and which arms beat the block alone.
    """
    seeds = sorted(frame.seed.unique())
    lines = [
        "**On the package's blocks** (search seeds; `bdqn` is the block alone, the other arms add the options their "
        'names list: `ln` `layer_norm=True`, `td` `residual_target="target_difference"`, `cons` `consolidate_every=10`, '
        "`fit` `merge_trigger=\"fit\"`, `w2` `trainable_members=2`, `n3` `n_steps=3`; `dqn` is SB3's DQN with RL Zoo's "
        "block and `dqn_blk` SB3's DQN with the block's network, C and gradient steps: references, not options). "
        "Diagnostics at the end of training, "
        "means over "
        "the seeds: the last merge's relative fit error (0 a perfect fit, 1 no better than a zero member) and the "
        "size of its target (RMS), and `max_a Q(s_0, a)` against the discounted return on the first state of the "
        "final episodes (a bounded sum keeps them close):",
        "",
        *_seed_table(seeds, ["mean", "fit error", "target RMS", "Q(s_0) / return", "gradient steps", "wall time of learn"]),
    ]
    better = []
    for env_id, env_rows in frame.groupby("env_id", sort=True):
        means = {}
        for arm, group in env_rows.groupby("arm", sort=True):
            name = arm.partition("/")[2]
            scores = {int(seed): float(score) for seed, score in zip(group.seed, group.final_mean, strict=True)}
            cells = [f"{scores[seed]:.1f}" if seed in scores else "not run" for seed in seeds]
            seed_mean = float(np.mean(list(scores.values()))) if len(scores) == len(seeds) else None
            if seed_mean is not None and (group.algo == "bdqn").all():  # DQN at a block's settings: a reference
                means[name] = seed_mean
            mean = f"{seed_mean:.1f}" if seed_mean is not None else f"({plural(len(scores), 'seed')})"
            lines.append(
                f"| {env_id} | `{name}` | " + " | ".join(cells) + f" | {mean} | {_mean_cell(group.final_fit_error, '.2f')} | "
                f"{_mean_cell(group.final_residual_rms, '.3g')} | {group.start_value_predicted.mean():.1f} / "
                f"{group.start_value_returned.mean():.1f} | {int(group.gradient_steps.iloc[0]):,} | "
                f"{group.train_wall_s.mean():.0f} s |"
            )
        if "bdqn" in means:
            ahead = [
                f"`{name}` ({mean:.1f})" for name, mean in sorted(means.items()) if name != "bdqn" and mean > means["bdqn"]
            ]
            better.append(f"{env_id}: " + (", ".join(ahead) if ahead else "none") + f", against `bdqn` {means['bdqn']:.1f}")
    lines += ["", "Ahead of the block alone on the mean of the search seeds: " + "; ".join(better) + ".", ""]
    return lines


def _mean_cell(values: pd.Series, spec: str) -> str:
    """The mean of a diagnostic over the seeds, or a dash where the runs have none (DQN: no members)."""
    return "—" if values.isna().all() else format(values.mean(), spec)


def _seed_set(frame: pd.DataFrame, prefixes: tuple[str, ...]) -> pd.DataFrame:
    """The drop-in runs of the stages ``prefixes`` (one seed set), each arm named without its stage."""
    part = frame[frame.arm.str.startswith(prefixes)]
    return part.assign(arm=part.arm.str.split("/").str[-1])


def _verdict(runs: pd.DataFrame) -> str:
    """
    Each BDQN arm of one seed set (:func:`_seed_set`) against SB3's DQN with RL Zoo's block (:data:`DQN`) and, for an
    arm with n-step returns (``_n3``), against DQN with the same returns (:data:`DQN_N3`), and the bar :data:`GOAL`
    (95% bootstrap intervals).
    """
    sentences = []
    scores = {arm: group.sort_values("seed").final_mean.to_numpy() for arm, group in runs.groupby("arm")}
    for arm, bdqn in scores.items():
        if arm in (DQN, DQN_N3):
            continue
        _, low, high = bootstrap_ci(bdqn)
        goal = "reached" if low >= GOAL else "not reached"
        text = (
            f"`{arm}`: {bdqn.mean():.1f} [{low:.1f}, {high:.1f}] over {len(bdqn)} seeds, the bar of {GOAL:.0f} {goal} "
            "(reached only where the interval lies at or above it)"
        )
        for dqn_arm in (DQN, DQN_N3) if arm.endswith("_n3") else (DQN,):
            if dqn_arm not in scores:
                continue
            dqn = scores[dqn_arm]
            _, dqn_low, dqn_high = bootstrap_ci(dqn)
            _, d_low, d_high = bootstrap_difference_ci(bdqn, dqn)
            against = AGAINST[side(d_low, d_high)]
            dqn_goal = "reached" if dqn_low >= GOAL else "not reached"
            text += (
                f"; `{dqn_arm}` {dqn.mean():.1f} [{dqn_low:.1f}, {dqn_high:.1f}] over {len(dqn)} seeds, the bar {dqn_goal}; "
                f"difference {bdqn.mean() - dqn.mean():+.1f} [{d_low:+.1f}, {d_high:+.1f}]: {against} `{dqn_arm}`"
            )
        sentences.append(text + ".")
    return " ".join(sentences)


def _pooled_verdict(frame: pd.DataFrame) -> list[str]:
    """
    The verdict over the reporting and the held-out seeds together (no choice was made on either), for the arms that ran
    on both: the bar of :data:`GOAL` came from one DQN run, and ten seeds say where DQN itself lies.
    """
    parts = [_seed_set(frame, prefixes) for prefixes in (REPORT, HELD_OUT)]
    arms = set(parts[0].arm) & set(parts[1].arm)
    if DQN not in arms or len(arms) < 2:
        return []
    pooled = pd.concat(parts)
    pooled = pooled[pooled.arm.isin(arms)]
    seeds = sorted(pooled.seed.unique())
    return [f"**Both seed sets together** (seeds {seeds[0]}-{seeds[-1]}): {_verdict(pooled)}", ""]


def changed_envs(study: Path = STUDY) -> set[str]:
    """The environments whose chosen setting is not the block alone: those of the study's ``report_block`` stage."""
    groups = yaml.safe_load(study.read_text())["stages"]["report_block"]["groups"]
    return {env_id for group in groups for env_id in group["envs"]}


def chosen_runs(frame: pd.DataFrame, suite: pd.DataFrame | None, changed: set[str] | None = None) -> dict[str, pd.DataFrame]:
    """
    The runs of the setting chosen per environment, beside DQN (and, on the reporting seeds, the block alone), as rows
    with the arms ``chosen``, ``dqn`` and ``bdqn``.

    :param frame: The rows of ``corrective_search.csv``
    :param suite: The rows of ``classic_suite_runs.csv`` (its ``dqn`` arm and the block alone, :func:`_block_alone`, on
        the reporting seeds), or ``None``
    :param changed: The environments where the chosen setting is not the block alone (:func:`changed_envs`): their
        ``report_block`` runs (none yet: none); elsewhere the block alone's runs
    :return: ``{"report": ..., "held_out": ...}``, each empty where its stage has no run
    """
    changed = changed_envs() if changed is None else changed
    parts: dict[str, list[pd.DataFrame]] = {"report": [], "held_out": []}
    chosen = frame[frame.arm.str.startswith(CHOSEN_REPORT)]
    if len(chosen) and suite is not None:
        report_seeds = sorted(chosen.seed.unique())
        for env_id in ENVS:
            block = _block_alone(suite, env_id)
            block = block[block.seed.isin(report_seeds)].assign(arm="bdqn")
            dqn = suite[(suite.arm == "dqn") & (suite.env_id == env_id) & suite.seed.isin(report_seeds)]
            mine = chosen[chosen.env_id == env_id]
            parts["report"] += [(mine if env_id in changed else block).assign(arm="chosen"), block, dqn]
    held_out = frame[frame.arm.str.startswith(CHOSEN_HELD_OUT)]
    if len(held_out):
        arms = np.where(held_out.arm.str.endswith("/dqn"), "dqn", "chosen")
        parts["held_out"].append(held_out.assign(arm=arms))
    return {key: pd.concat(each, ignore_index=True) if each else pd.DataFrame() for key, each in parts.items()}


def _block_alone(suite: pd.DataFrame, env_id: str) -> pd.DataFrame:
    """
    The classic suite's rows of the package's block before the corrective options on an environment: its ``bdqn``
    rows, or the :data:`~research.harness.classic_suite.PREVIOUS` rows where the chosen setting became the block
    (:func:`~research.harness.classic_suite.promote`).
    """
    rows = suite[suite.env_id == env_id]
    return rows[rows.arm == (PREVIOUS if (rows.arm == PREVIOUS).any() else "bdqn")]


def _chosen_rows(frame: pd.DataFrame, suite: pd.DataFrame | None, changed: set[str] | None = None) -> list[str]:
    """
    The chosen setting per environment against DQN (:func:`chosen_runs`), on the reporting and the held-out seeds: the
    scores with 95% bootstrap intervals, the difference, RL Zoo's bar, the compute, and rliable's IQM over the four
    environments where every seed of both arms ran.
    """
    from research.report.classic_report import aggregate

    lines: list[str] = []
    for key, title in (("report", "Reporting seeds"), ("held_out", "Held-out seeds")):
        runs = chosen_runs(frame, suite, changed)[key]
        if runs.empty:
            continue
        seeds = sorted(runs.seed.unique())
        lines += [
            f"**The chosen setting on the {title.lower()}** ({', '.join(str(seed) for seed in seeds)}; no choice was made "
            "on them): `chosen` is `layer_norm=True` on the block where the search chose it, the block alone on "
            "MountainCar-v0; " + ("`bdqn` the block alone; " if key == "report" else "") + "`dqn` RL Zoo's DQN block. "
            "Each score is the mean greedy return of the final model over 100 episodes; the difference's interval is a "
            "95% bootstrap interval over the seeds:",
            "",
            "| env | arm | mean | 95% CI | n seeds | gradient steps | wall time of learn | chosen - DQN | RL Zoo's bar |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        verdicts = []
        for env_id in ENVS:
            env_runs = runs[runs.env_id == env_id]
            if env_runs.empty:
                verdicts.append(f"{env_id}: not run")
                continue
            scores = {arm: group.sort_values("seed") for arm, group in env_runs.groupby("arm")}
            complete = all(len(scores.get(arm, ())) == len(seeds) for arm in ("chosen", "dqn"))
            if "chosen" not in scores:
                lines.append(f"| {env_id} | `chosen` | not run yet | | 0 | | | | |")
                verdicts.append(f"{env_id}: the chosen setting not run yet")
            for arm in ("chosen", "bdqn", "dqn"):
                if arm not in scores:
                    continue
                group = scores[arm]
                values = group.final_mean.to_numpy()
                _, low, high = bootstrap_ci(values) if len(values) > 1 else (0.0, float("nan"), float("nan"))
                difference = bar = ""
                if arm == "chosen":
                    bar = f"{ZOO_BAR[env_id]:g}: " + ("reached" if values.mean() >= ZOO_BAR[env_id] else "not reached")
                    if complete:
                        dqn = scores["dqn"].final_mean.to_numpy()
                        _, d_low, d_high = bootstrap_difference_ci(values, dqn)
                        outcome = side(d_low, d_high)
                        difference = f"{values.mean() - dqn.mean():+.1f} [{d_low:+.1f}, {d_high:+.1f}]: {outcome}"
                        verdicts.append(f"{env_id}: {outcome} ({values.mean() - dqn.mean():+.1f}), bar {bar.split(': ')[1]}")
                    else:
                        made = f"chosen {len(values)}, DQN {len(scores.get('dqn', ()))} of {len(seeds)} seeds run"
                        difference = f"not yet: {made}"
                        verdicts.append(f"{env_id}: not yet ({made})")
                interval = f"[{low:.1f}, {high:.1f}]" if len(values) > 1 else "none (one seed)"
                lines.append(
                    f"| {env_id} | `{arm}` | {values.mean():.1f} | {interval} | {len(values)} | "
                    f"{int(group.gradient_steps.mean()):,} | {group.train_wall_s.mean():.0f} s | {difference} | {bar} |"
                )
        iqm, _ = aggregate(runs, ["chosen", "bdqn", "dqn"])
        lines += ["", "Against DQN: " + "; ".join(verdicts) + ".", "", iqm, ""]
    return lines


def _block_check_rows(frame: pd.DataFrame, suite: pd.DataFrame | None) -> list[str]:
    """
    The other checks of the package's blocks on the reporting and the held-out seeds (:data:`BLOCK_CHECKS`): per stage,
    each arm's scores beside the chosen setting and DQN on the same seeds (:func:`chosen_runs`), with the differences
    from both (95% bootstrap intervals over the seeds, where every seed of both arms ran).
    """
    stages = yaml.safe_load(STUDY.read_text())["stages"]
    chosen = chosen_runs(frame, suite)
    lines: list[str] = []
    for prefix in BLOCK_CHECKS:
        runs = frame[frame.arm.str.startswith(prefix)]
        if runs.empty:
            continue
        seed_set = stages[prefix.rstrip("/")]["seeds"]
        beside = chosen["report" if seed_set == "report" else "held_out"]
        seeds = [int(seed) for seed in SUITE["seeds"][seed_set]]  # the stage's seeds, run or not
        title = "reporting" if seed_set == "report" else "held-out"
        lines += [
            f"**Stage `{prefix.rstrip('/')}`** ({title} seeds {', '.join(str(seed) for seed in seeds)}; no choice was "
            "made on them): beside `chosen`, the setting chosen for the block, and `dqn`, RL Zoo's DQN block, on the "
            "same seeds; each score the mean greedy return of the final model over 100 episodes:",
            "",
            *_seed_table(seeds, ["mean", "95% CI", "gradient steps", "wall time of learn", "- chosen", "- DQN"]),
        ]
        for env_id, env_runs in runs.groupby("env_id", sort=True):
            others = beside[(beside.env_id == env_id) & beside.seed.isin(seeds)] if len(beside) else beside
            groups = [(arm.partition("/")[2], group) for arm, group in env_runs.groupby("arm", sort=True)]
            groups += [(arm, others[others.arm == arm]) for arm in ("chosen", "dqn") if len(others)]
            reference = {name: group.sort_values("seed") for name, group in groups if name in ("chosen", "dqn")}
            for name, group in groups:
                group = group.sort_values("seed")
                scores = dict(zip(group.seed.astype(int), group.final_mean.astype(float), strict=True))
                cells = [f"{scores[seed]:.1f}" if seed in scores else "not run" for seed in seeds]
                values = group.final_mean.to_numpy()
                _, low, high = bootstrap_ci(values) if len(values) > 1 else (0.0, float("nan"), float("nan"))
                differences = []
                for other in ("chosen", "dqn"):
                    against = reference.get(other)
                    if name in ("chosen", "dqn") or against is None:
                        differences.append("")
                    elif len(values) == len(seeds) and list(against.seed) == seeds:
                        _, d_low, d_high = bootstrap_difference_ci(values, against.final_mean.to_numpy())
                        difference = values.mean() - against.final_mean.mean()
                        differences.append(f"{difference:+.1f} [{d_low:+.1f}, {d_high:+.1f}]: {side(d_low, d_high)}")
                    else:
                        differences.append(f"not yet ({len(values)} and {len(against)} of {len(seeds)} seeds)")
                interval = f"[{low:.1f}, {high:.1f}]" if len(values) > 1 else "none"
                lines.append(
                    f"| {env_id} | `{name}` | " + " | ".join(cells) + f" | {values.mean():.1f} | {interval} | "
                    f"{int(group.gradient_steps.mean()):,} | {group.train_wall_s.mean():.0f} s | "
                    + " | ".join(differences)
                    + " |"
                )
        lines.append("")
    return lines


def _member_rows(folder: Path) -> list[str]:
    """
    The member diagnostics of the chosen setting's models on the reporting seeds (``corrective_members.csv``, written
    by ``python -m research.harness.classic_members --name corrective_members.csv``) beside the block alone's
    (``classic_suite_members.csv``, arm ``bdqn``): whether the residual shrinks, late members fit and the sum stays
    bounded.
    """
    from research.report.classic_report import members_table

    chosen_file, suite_file = folder / "corrective_members.csv", folder / "classic_suite_members.csv"
    if not chosen_file.exists() or not suite_file.exists():
        return []
    chosen = pd.read_csv(chosen_file)
    chosen = chosen[chosen.arm.str.startswith(CHOSEN_REPORT)].assign(arm="chosen")
    suite = pd.read_csv(suite_file)
    block = pd.concat([_block_alone(suite, env_id) for env_id in ENVS]).assign(arm="bdqn")
    members = pd.concat([chosen, block[block.seed.isin(chosen.seed.unique())]], ignore_index=True)
    arms = ["chosen", "bdqn"]
    return [
        "**Member diagnostics of the chosen setting** (reporting seeds; `chosen` as above, `bdqn` the block alone; "
        "measured on 3 greedy episodes of each final model by `python -m research.harness.classic_members`, as on the "
        "benchmark page: `|y_k|` the Bellman residual member k was fitted to, `|m_k|` the member, their relative fit "
        "error, over the first and the last tenth of the members):",
        "",
        members_table(members, arms),
        "",
    ]


def page_section(data: Path) -> str:
    """The generated section from the data folder ``data`` (its ``corrective_search.csv``): :func:`table`."""
    return table(Path(data) / DATA.name)


def report(data: Path, page: Path) -> None:
    """Rewrite the generated section of ``page`` from ``data``."""
    rewrite_page(page, {SECTION: table(data)})
    print(f"{page}: corrective search section rewritten")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    collect_parser = commands.add_parser("collect")
    collect_parser.add_argument("runs", type=Path)
    report_parser = commands.add_parser("report")
    report_parser.add_argument("--page", type=Path, default=PAGE)
    for each in (collect_parser, report_parser):
        each.add_argument("--data", type=Path, default=DATA)
    args = parser.parse_args(argv)
    if args.command == "collect":
        collect(args.runs, args.data)
    else:
        report(args.data, args.page)


if __name__ == "__main__":
    main()
