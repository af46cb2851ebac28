"""
The sections of the thesis' figures on the results page (``docs/results.md``), one renderer per experiment
(:data:`RENDERERS`): each recomputes its tables and the verdicts of the thesis' claims from the experiment's data file
alone (:class:`~research.report.published.Published`), per arm and per comparison of equal gradient steps. The
claims (their words, the arms they compare, the side the thesis puts the first on and the thesis' numbers) are the
``claims`` of each experiment's study file (``research/studies/<name>.yml``); how a verdict is drawn is here.
"""

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from research.harness.arms import Arm, arm_label, comparisons
from research.harness.data import run_keys
from research.report.published import Published, comparison_label, data_arms, header, per_run, select
from research.harness.statistics import bootstrap_ci, bootstrap_difference_ci
from research.harness.study_file import read_study, study_path
from research.report.verdicts import (
    MINUS,
    Claim,
    Difference,
    claim_outcome,
    claims_markdown,
    combine,
    difference,
    inside,
    interval,
    mean_text,
    number,
    on_seeds,
    plural,
    table_markdown,
    threshold,
    within,
)


@dataclass(frozen=True)
class Section:
    """A thesis figure's section: its Markdown, and the claims its verdicts state (in the order the renderer made them)."""

    text: str
    claims: list[Claim]


@functools.cache
def _claims(name: str) -> dict[str, dict[str, Any]]:
    """The claims of a thesis figure's study file, by key."""
    return dict(read_study(study_path(name))["claims"])


def claim(name: str, key: str) -> dict[str, Any]:
    """
    A claim of a thesis figure's study file.

    :param name: The experiment
    :param key: The claim's key in its file's ``claims``
    :return: ``claim`` (the words), ``compares``, ``expect`` (the side, ``"ahead"`` by default) and ``values``
    """
    entry = _claims(name)[key]
    return dict(
        entry,
        compares=list(entry.get("compares", [])),
        expect=entry.get("expect", "ahead"),
        values=dict(entry.get("values", {})),
    )


def stated(name: str, key: str, **filled: Any) -> str:
    """The words of a claim, its ``{...}`` filled in from its ``values`` and ``filled``."""
    entry = claim(name, key)
    return str(entry["claim"]).format(**{**entry["values"], **filled})


# -------------------------------------------------------------------------------------------- model-complexity

#: The thesis' protocol: Algorithm 2 against DQN, one gradient step each
THESIS_PAIR = tuple(claim("model-complexity", "strongly_outperformed")["compares"])
#: "Slightly higher" (Fig. 4.3): a peak higher by at most this many points, a third of the thesis' peak of -150
SLIGHTLY = float(claim("model-complexity", "slightly_higher")["values"]["slightly"])


def _pairs(table: pd.DataFrame) -> list[tuple[Arm, Arm]]:
    """The comparisons of a data file's arms (:func:`~research.harness.arms.comparisons`), as arms."""
    arms = {arm.key: arm for arm in data_arms(table)}
    return [(arms[bdqn], arms[dqn]) for bdqn, dqn, _ in comparisons(list(arms.values()))]


def _peak(table: pd.DataFrame, arm: str, row: str) -> tuple[float, float, float, int, int]:
    """The best cell of an arm's heat-map of seed means: its mean, interval, row value and iteration."""
    rows = table[table["arm"] == arm]
    means = rows.groupby([row, "iteration"])["score"].mean()
    cell = means.idxmax()
    values = rows[(rows[row] == cell[0]) & (rows["iteration"] == cell[1])]["score"].to_numpy()
    mean, low, high = bootstrap_ci(values)
    return mean, low, high, int(cell[0]), int(cell[1])


def render_model_complexity(published: Published) -> Section:
    table = published.table
    hidden = sorted(table["hidden"].unique())
    settings = published.meta.get("settings", {})
    low, high = settings.get("window", (8, 10))
    window_hidden = [h for h in hidden if low <= h <= high]
    window_iterations = tuple(settings.get("window_iterations", (9, 15)))
    in_window = table["hidden"].isin(window_hidden) & table["iteration"].between(*window_iterations)
    window = per_run(table, "score", "mean", in_window)
    last = int(table["iteration"].max())
    final = per_run(table, "score", "last", table["iteration"] == last)
    arms = data_arms(table)
    peak_rows, claims = [], []
    for arm in arms:
        mean, low, high, h, k = _peak(table, arm.key, "hidden")
        peak_rows.append(
            [
                arm_label(arm.key),
                number(arm.gradient_steps, 1 if arm.gradient_steps % 1 else 0),
                f"{interval(mean, low, high)} ({h} neurons, iteration {k})",
                mean_text(select(window, arm=arm.key)),
            ]
        )
    pair_rows = []
    for bdqn, dqn in _pairs(table):
        found = difference(select(window, arm=bdqn.key), select(window, arm=dqn.key))
        pair_rows.append([comparison_label(bdqn, dqn), found.text(), found.side])
        if (bdqn.key, dqn.key) == THESIS_PAIR:
            claims.append(
                Claim(
                    stated(
                        "model-complexity",
                        "strongly_outperformed",
                        low=window_hidden[0],
                        high=window_hidden[-1],
                        first=window_iterations[0],
                        last=window_iterations[1],
                    ),
                    claim_outcome(found.low, found.high, claim("model-complexity", "strongly_outperformed")["expect"]),
                    f"Difference of the window means {found.text()} ({number(found.a)} against {number(found.b)}).",
                )
            )
    by_key = {arm.key: row for arm, row in zip(arms, peak_rows, strict=True)}
    others = [f"{arm_label(arm.key)}: {by_key[arm.key][2]}" for arm in arms if arm.algo == "bdqn" and arm.key != "bdqn_alg2"]
    peak = claim("model-complexity", "peak")
    if "bdqn_alg2" in by_key:
        mean, low, high, h, k = _peak(table, "bdqn_alg2", "hidden")
        outcome = within(peak["values"]["peak"], low, high)
        claims.append(
            Claim(
                stated("model-complexity", "peak"),
                outcome,
                f"Algorithm 2's best cell of seed means is {interval(mean, low, high)} ({h} neurons, iteration {k})"
                + (f"; {'; '.join(others)}." if others else "."),
            )
        )
    if {"bdqn_alg2", "dqn"} <= set(by_key):
        peak_alg2, peak_dqn = _peak(table, "bdqn_alg2", "hidden")[0], _peak(table, "dqn", "hidden")[0]
        gap = peak_dqn - peak_alg2
        claims.append(
            Claim(
                stated("model-complexity", "slightly_higher", slightly=number(SLIGHTLY)),
                threshold(gap, 0 < gap <= SLIGHTLY),
                f"Best cells of seed means: DQN {number(peak_dqn)}, Algorithm 2 {number(peak_alg2)}, DQN "
                f"{'higher' if gap > 0 else 'lower'} by {number(abs(gap))} (maxima of noisy means, no interval).",
            )
        )
    final_rows = [[arm_label(arm.key), *[mean_text(select(final, arm=arm.key, hidden=h)) for h in hidden]] for arm in arms]
    text = "\n\n".join(
        [
            header(published),
            "Verdicts (thesis §4.2.1):",
            claims_markdown(claims),
            f"Per arm: gradient steps per environment step, the best heat-map cell (seed mean [95% CI]), and the mean "
            f"score over {window_hidden[0]}-{window_hidden[-1]} neurons and iterations "
            f"{window_iterations[0]}-{window_iterations[1]} (the thesis' window; per run, then over seeds):",
            table_markdown(["arm", "gradient steps", "best cell", "window mean"], peak_rows),
            "Differences over the thesis' window (BDQN - DQN, 95% CI):",
            table_markdown(["comparison", "difference", "BDQN is"], pair_rows),
            f"Score after iteration {last} (mean [95% CI]):",
            table_markdown(["arm", *[str(h) for h in hidden]], final_rows),
        ]
    )
    return Section(text, claims)


# ------------------------------------------------------------------------------------------------- update-rate


def _cell_differences(final: pd.Series, pair: tuple[str, str], Cs: Sequence[int], hidden: Sequence[int]) -> dict:
    return {
        (C, h): difference(select(final, arm=pair[0], C=C, hidden=h), select(final, arm=pair[1], C=C, hidden=h))
        for C in Cs
        for h in hidden
    }


def _difference_table(cells: dict, Cs: Sequence[int], hidden: Sequence[int]) -> str:
    rows = []
    for C in Cs:
        texts = []
        for h in hidden:
            found = cells[C, h]
            texts.append(f"**{found.text()}**" if found.side != "not distinguishable" else found.text())
        rows.append([str(C), *texts])
    return table_markdown(["C", *[str(h) for h in hidden]], rows)


def _side_counts(cells: dict) -> dict[str, int]:
    """In how many cells BDQN is ahead and in how many behind (the interval excludes 0)."""
    return {name: sum(found.side == name for found in cells.values()) for name in ("ahead", "behind")}


def _update_rate_claims(
    table: pd.DataFrame,
    cells_by_pair: list[tuple[Arm, Arm, dict]],
    late: pd.Series,
    Cs: list[int],
    hidden: list[int],
    size: int,
) -> list[Claim]:
    """The thesis' claims of §4.2.2, the two comparisons of BDQN with DQN stated for each pair of the same gradient
    steps (Algorithm 2 against the thesis' DQN, the project's defaults against DQN at their steps); ``cells_by_pair``:
    ``(bdqn arm, dqn arm, its cells)`` per pair, the cells of :func:`_cell_differences` after the last iteration."""
    claims: list[Claim] = []
    similar = claim("update-rate", "rather_similar")
    slow = [C for C in Cs if C > similar["values"]["above"]]
    for bdqn, dqn, cells in cells_by_pair:
        if bdqn.gradient_steps != dqn.gradient_steps:
            continue
        pair = f"{arm_label(bdqn.key)} against {arm_label(dqn.key)}"
        if slow:
            level = {C: difference(select(late, arm=bdqn.key, C=C), select(late, arm=dqn.key, C=C)) for C in slow}
            evidence = "; ".join(
                f"C = {C}: {found.text()}, " + ("similar" if found.side == "not distinguishable" else f"BDQN {found.side}")
                for C, found in level.items()
            )
            claims.append(
                Claim(
                    stated("update-rate", "rather_similar", size=size, pair=pair),
                    combine([claim_outcome(found.low, found.high, similar["expect"]) for found in level.values()]),
                    f"BDQN {MINUS} DQN, mean of iterations 20-30 at the heat-maps' size (similar where the interval "
                    f"contains 0, else ahead or behind): {evidence}.",
                )
            )
        ahead_everywhere = all(any(cells[C, h].side == "ahead" for h in hidden) for C in Cs)
        counts = _side_counts(cells)
        claims.append(
            Claim(
                stated("update-rate", "improved_at_every_C", pair=pair),
                "contradicted" if counts["behind"] else ("reproduced" if ahead_everywhere else "not shown"),
                f"BDQN {MINUS} DQN after the last iteration: ahead in {counts['ahead']} of {len(cells)} cells, behind in "
                f"{counts['behind']}; at every C ahead somewhere: {'yes' if ahead_everywhere else 'no'}.",
            )
        )
    means = table[table["iteration"] == table["iteration"].max()].groupby(["arm", "C", "hidden"])["score"].mean()
    best = float(means.max())
    score = claim("update-rate", "fewer_neurons")["values"]["score"]
    reached = means[means >= score]
    claims.append(
        Claim(
            stated("update-rate", "fewer_neurons"),
            "reproduced" if len(reached) else "contradicted",
            f"Seed means after the last iteration reach {score} in {len(reached)} of {len(means)} cells of all arms; "
            f"the best is {number(best)}.",
        )
    )
    best_size = means.groupby(["arm", "C"]).max()
    each = "; ".join(
        f"{arm_label(arm.key)}: " + ", ".join(f"C = {C}: {number(best_size[arm.key, C])}" for C in Cs)
        for arm in data_arms(table)
    )
    claims.append(
        Claim(
            stated("update-rate", "stable_policies"),
            "not shown",
            "The thesis gives no threshold for a stable policy, so no verdict is drawn. The best size's seed mean after "
            f"the last iteration per C: {each}.",
        )
    )
    return claims


def render_update_rate(published: Published) -> Section:
    table = published.table
    Cs, hidden = sorted(table["C"].unique()), sorted(table["hidden"].unique())
    last = int(table["iteration"].max())
    final = per_run(table, "score", "last", table["iteration"] == last)
    size = int(published.meta.get("settings", {}).get("heatmap_hidden", 10))
    late = per_run(table, "score", "mean", table["iteration"].between(20, 30) & (table["hidden"] == size))
    parts = [header(published), "Verdicts (thesis §4.2.2):"]
    cells_by_pair = [(bdqn, dqn, _cell_differences(final, (bdqn.key, dqn.key), Cs, hidden)) for bdqn, dqn in _pairs(table)]
    claims = _update_rate_claims(table, cells_by_pair, late, Cs, hidden, size)
    parts.append(claims_markdown(claims))
    for bdqn, dqn, cells in cells_by_pair:
        counts = _side_counts(cells)
        parts.append(
            f"{comparison_label(bdqn, dqn)}, score after iteration {last} (difference of means [95% CI]; bold: "
            f"the interval excludes 0; BDQN ahead in {counts['ahead']} of {len(cells)} cells, behind in "
            f"{counts['behind']}):"
        )
        parts.append(_difference_table(cells, Cs, hidden))
    rows = []
    for arm in data_arms(table):
        for C in Cs:
            rows.append(
                [arm_label(arm.key), str(C), *[number(np.mean(select(final, arm=arm.key, C=C, hidden=h))) for h in hidden]]
            )
    parts += [
        f"Score after iteration {last}, seed means per arm (hidden neurons across):",
        table_markdown(["arm", "C", *[str(h) for h in hidden]], rows),
    ]
    return Section("\n\n".join(parts), claims)


# ---------------------------------------------------------------------------------------------- sparse-rewards

#: The step budget of a Mountain Car run (the Zoo blocks' n_timesteps): a run that did not finish its episodes
#: counts it as its steps
MOUNTAIN_CAR_BUDGET = 300_000


def _sparse_metrics(table: pd.DataFrame, episodes: int, late_after: int) -> pd.DataFrame:
    keys = run_keys(table)
    records = []
    for key, run in table.groupby(keys, sort=False):
        run = run.sort_values("episode")
        late = run[run["episode"] > late_after]["episode_length"]
        middle = run[run["episode"].between(late_after + 1, late_after + 15)]["episode_length"]
        end = run[run["episode"] > late_after + 15]["episode_length"]
        finished = int(run["episode"].max()) >= episodes
        records.append(
            dict(
                zip(keys, key, strict=True),
                finished=finished,
                first=float(run["episode_length"].iloc[0]),
                late=float(late.median()) if len(late) else math.nan,
                drift=float(end.median() - middle.median()) if len(end) and len(middle) else math.nan,
                total=float(run["steps"].iloc[-1]) if finished else float(MOUNTAIN_CAR_BUDGET),
            )
        )
    return pd.DataFrame(records)


def _sparse_claims(metrics: pd.DataFrame) -> list[Claim]:
    claims = []
    first = metrics["first"].to_numpy()
    mean, low, high = bootstrap_ci(first)
    claims.append(
        Claim(
            stated("sparse-rewards", "first_episode"),
            within(claim("sparse-rewards", "first_episode")["values"]["steps"], low, high),
            f"First episode over all arms and panels: {interval(mean, low, high)} steps.",
        )
    )
    small = metrics[metrics["hidden"] == metrics["hidden"].min()]
    for bdqn in [arm.key for arm in data_arms(metrics) if arm.algo == "bdqn"]:
        found = {
            C: difference(
                small[(small.arm == bdqn) & (small.C == C)]["total"], small[(small.arm == "dqn") & (small.C == C)]["total"]
            )
            for C in sorted(small["C"].unique())
        }
        outcomes = [claim_outcome(f.low, f.high, claim("sparse-rewards", "fewer_steps")["expect"]) for f in found.values()]
        evidence = "; ".join(f"C = {C}: {f.text()}" for C, f in found.items())
        claims.append(
            Claim(
                stated("sparse-rewards", "fewer_steps", hidden=int(small["hidden"].iloc[0]), arm=arm_label(bdqn)),
                combine(outcomes),
                f"Steps for 50 episodes, BDQN {MINUS} DQN: {evidence}.",
            )
        )
    Cs = sorted(metrics["C"].unique())
    if len(Cs) > 1:
        slow, fast = Cs[-1], Cs[0]
        side = claim("sparse-rewards", "slower_is_better")["expect"]
        for arm in [arm.key for arm in data_arms(metrics)]:
            outcomes, said = [], []
            for hidden, runs in metrics[metrics["arm"] == arm].groupby("hidden"):
                steps = [runs[runs["C"] == C]["total"].to_numpy() for C in (slow, fast)]
                better = difference(steps[0], steps[1])
                spread, low, high = bootstrap_difference_ci(steps[0], steps[1], statistic="std")
                outcomes += [claim_outcome(better.low, better.high, side), claim_outcome(low, high, side)]
                said.append(f"{hidden} hidden: {better.text()}, standard deviation {interval(spread, low, high, sign=True)}")
            claims.append(
                Claim(
                    stated("sparse-rewards", "slower_is_better", arm=arm_label(arm)),
                    combine(outcomes),
                    f"Steps for 50 episodes over the seeds, C = {slow} {MINUS} C = {fast}: {'; '.join(said)}.",
                )
            )
    large = metrics[metrics["hidden"] == metrics["hidden"].max()]
    solved = claim("sparse-rewards", "solved")["values"]
    for arm in [arm.key for arm in data_arms(large)]:
        mean, low, high = bootstrap_ci(large[large["arm"] == arm]["late"].to_numpy())
        claims.append(
            Claim(
                stated("sparse-rewards", "solved", hidden=int(large["hidden"].iloc[0]), arm=arm_label(arm)),
                inside(low, high, solved["low"], solved["high"]),
                f"Median episode length after episode 20, both C: {interval(mean, low, high)} (reproduced where the "
                f"interval lies in {solved['low']}-{solved['high']}, contradicted where it misses that range).",
            )
        )
    for bdqn in [arm.key for arm in data_arms(metrics) if arm.algo == "bdqn"]:
        mean, low, high = bootstrap_ci(metrics[metrics["arm"] == bdqn]["drift"].to_numpy())
        claims.append(
            Claim(
                stated("sparse-rewards", "overfits", arm=arm_label(bdqn)),
                claim_outcome(low, high, claim("sparse-rewards", "overfits")["expect"]),
                f"Median of episodes 36-50 minus that of 21-35, per run: {interval(mean, low, high, sign=True)}.",
            )
        )
    return claims


def render_sparse_rewards(published: Published) -> Section:
    table = published.table
    metrics = _sparse_metrics(table, 50, 20)
    rows = []
    for (hidden, C), panel in metrics.groupby(["hidden", "C"]):
        for arm in [arm.key for arm in data_arms(metrics)]:
            runs = panel[panel["arm"] == arm]
            rows.append(
                [
                    f"{hidden} / {C}",
                    arm_label(arm),
                    f"{int(runs['finished'].sum())} of {len(runs)}",
                    mean_text(runs["first"]),
                    mean_text(runs["late"]),
                    mean_text(runs["total"]),
                ]
            )
    claims = _sparse_claims(metrics)
    text = "\n\n".join(
        [
            header(published),
            "Verdicts (thesis §4.2.3):",
            claims_markdown(claims),
            f'Per panel (hidden / C) and arm, means over seeds [95% CI]; "after episode 20" is each run\'s median '
            f"episode length over episodes 21-50; a run that did not finish 50 episodes counts "
            f"{MOUNTAIN_CAR_BUDGET:,} steps:",
            table_markdown(
                ["hidden / C", "arm", "finished 50 episodes", "first episode", "after episode 20", "steps for 50 episodes"],
                rows,
            ),
        ]
    )
    return Section(text, claims)


# ------------------------------------------------------------------------------------------------ lunar-lander


def _moving(table: pd.DataFrame, window: int = 5) -> pd.DataFrame:
    table = table.sort_values([*run_keys(table), "episode"])
    smooth = table.groupby(run_keys(table), sort=False)["score"].transform(lambda s: s.rolling(window, min_periods=1).mean())
    return table.assign(moving=smooth)


def _lunar_row(arm: str, hidden: int, curve: pd.Series) -> tuple[list[str], dict[str, float]]:
    """A table row of one arm and model size, and its numbers, from its seed-mean curve."""
    values = dict(
        plateau=float(curve.loc[20:200].median()),
        last=float(curve.iloc[-50:].mean()),
        positive=float((curve.loc[50:] > 0).mean()) if len(curve.loc[50:]) else math.nan,
        peak=float(curve.max()),
    )
    row = [
        arm_label(arm),
        str(hidden),
        number(values["plateau"]),
        f"{number(values['peak'])} (episode {int(curve.idxmax())})",
        number(values["last"]),
        f"{number(100 * values['positive'])}%",
        str(int((curve >= 200).sum())),
    ]
    return row, values


def _fewer_seeds(group: pd.DataFrame, seeds: int) -> str:
    """Where the budget of steps ends some of a curve's runs early: from which episode on it averages fewer seeds."""
    counts = group.groupby("episode")["seed"].nunique()
    fewer = counts[counts < seeds]
    if fewer.empty:
        return ""
    return (
        f" From episode {int(fewer.index.min())} on the budget of steps has ended some of its runs: it averages "
        f"{int(fewer.min())} of the {seeds} seeds at its last episode."
    )


def render_lunar_lander(published: Published) -> Section:
    table = _moving(published.table)
    rows, claims, plateaus = [], [], []
    seeds, largest = table["seed"].nunique(), int(table["hidden"].max())
    dqn_200, never = claim("lunar-lander", "dqn_collects_200"), claim("lunar-lander", "bdqn_never_positive")["values"]
    for arm in data_arms(table):
        for hidden in sorted(table[table["arm"] == arm.key]["hidden"].unique()):
            group = table[(table["arm"] == arm.key) & (table["hidden"] == hidden)]
            row, values = _lunar_row(arm.key, int(hidden), group.groupby("episode")["moving"].mean())
            rows.append(row)
            plateaus.append((f"{arm_label(arm.key)}, {hidden} hidden", values["plateau"]))
            if [arm.key] == dqn_200["compares"] and hidden == largest:
                at_least = dqn_200["values"]["at_least"]
                claims.append(
                    Claim(
                        stated("lunar-lander", "dqn_collects_200", hidden=hidden),
                        threshold(values["last"], values["last"] >= at_least),
                        f"Its mean curve (5-episode moving average) averages {number(values['last'])} over its last 50 "
                        f"episodes (about {dqn_200['values']['score']}: {at_least} or more); its peak is "
                        f"{number(values['peak'])}." + _fewer_seeds(group, seeds),
                    )
                )
            if arm.algo == "bdqn":
                claims.append(
                    Claim(
                        stated("lunar-lander", "bdqn_never_positive", arm=arm_label(arm.key), hidden=hidden),
                        threshold(values["positive"], values["positive"] < never["consistently"]),
                        f"Its mean curve is positive at {number(100 * values['positive'])}% of the episodes from 50 on "
                        "(consistently: half of them or more).",
                    )
                )
    finite = [value for value in plateaus if np.isfinite(value[1])]
    hovering = claim("lunar-lander", "hovering")["values"]
    outside = [f"{label} ({number(value)})" for label, value in finite if not hovering["low"] <= value <= hovering["high"]]
    claims.append(
        Claim(
            stated("lunar-lander", "hovering"),
            threshold(float(np.mean([value for _, value in finite])) if finite else math.nan, bool(finite) and not outside),
            f"The median of the mean curve over episodes 20-200 is about {hovering['score']} (between {hovering['low']} "
            f"and {hovering['high']}) for "
            f"{len(finite) - len(outside)} of the {len(finite)} arms and sizes"
            + (f"; outside: {'; '.join(outside)}." if outside else "."),
        )
    )
    claims = [on_seeds(claim, seeds) for claim in claims]
    text = "\n\n".join(
        [
            header(published),
            f"Verdicts (thesis §4.2.4), on {plural(seeds, 'seed')} (the thesis: 2; too few for intervals):",
            claims_markdown(claims),
            f"Per arm and model size, the mean over {plural(seeds, 'seed')} of the 5-episode moving average of the greedy "
            "score (the budget of steps ends some runs before episode 250, so the last episodes average fewer runs):",
            table_markdown(
                [
                    "arm",
                    "hidden",
                    "median of episodes 20-200",
                    "peak",
                    "mean of the last 50 episodes",
                    "episodes from 50 on with a positive mean",
                    "episodes at 200 or more",
                ],
                rows,
            ),
        ]
    )
    return Section(text, claims)


# ------------------------------------------------------------------------------------------------------ double


def _final_and_late(table: pd.DataFrame) -> tuple[int, pd.Series, pd.Series]:
    """The last iteration, and per run the score after it and the mean score over iterations 20-30."""
    last = int(table["iteration"].max())
    final = per_run(table, "score", "last", table["iteration"] == last)
    return last, final, per_run(table, "score", "mean", table["iteration"].between(20, 30))


def render_double(published: Published) -> Section:
    table = published.table
    last, final, late = _final_and_late(table)
    similar = claim("double", "rather_similar")
    double, single = similar["compares"]
    rows, outcomes = [], []
    for hidden in sorted(table["hidden"].unique()):
        for C in sorted(table["C"].unique()):
            found = difference(select(late, arm=double, hidden=hidden, C=C), select(late, arm=single, hidden=hidden, C=C))
            outcomes.append(claim_outcome(found.low, found.high, similar["expect"]))
            rows.append(
                [
                    f"{hidden}, {C}",
                    mean_text(select(final, arm=single, hidden=hidden, C=C)),
                    mean_text(select(final, arm=double, hidden=hidden, C=C)),
                    found.text(),
                ]
            )
    claims = [
        Claim(
            stated("double", "rather_similar"),
            combine(outcomes),
            f"The interval of Double BDQN - BDQN over iterations 20-30 contains 0 in "
            f"{outcomes.count('not contradicted')} of {len(outcomes)} panels (similar: no difference detected).",
        )
    ]
    text = "\n\n".join(
        [
            header(published),
            "Verdict (thesis §4.2.5):",
            claims_markdown(claims),
            table_markdown(
                [
                    "hidden, C",
                    f"BDQN, after iteration {last}",
                    f"Double BDQN, after iteration {last}",
                    "Double - BDQN, mean of iterations 20-30",
                ],
                rows,
            ),
        ]
    )
    return Section(text, claims)


# ---------------------------------------------------------------------------------------------- value-function


def render_value_function(published: Published) -> Section:
    table = published.table
    last = int(table["iteration"].max())
    at_last = table[table["iteration"] == last]
    overall = per_run(table, "q_max", "max")
    rows, claims = [], []
    overestimates, below = claim("value-function", "overestimates"), claim("value-function", "only_double_below_zero")
    for arm in dict.fromkeys(table["arm"]):
        q_last = at_last[at_last["arm"] == arm]["q_max"].to_numpy()
        q_all = select(overall, arm=arm)
        rows.append(
            [
                arm,
                mean_text(q_last, 2),
                f"{int((q_last > 0).sum())} of {len(q_last)}",
                mean_text(q_all, 2),
                f"{int((q_all > 0).sum())} of {len(q_all)}",
                mean_text(at_last[at_last["arm"] == arm]["score"]),
            ]
        )
        mean, low, high = bootstrap_ci(q_all)
        if arm in overestimates["compares"]:
            claims.append(
                Claim(
                    stated("value-function", "overestimates", arm=arm),
                    claim_outcome(low, high, overestimates["expect"]),
                    f"Its largest value on the grid over all iterations: {interval(mean, low, high, 2)} (overestimation: "
                    f"the interval above 0; the thesis' {overestimates['values']['size']} is the size, not tested).",
                )
            )
        if arm in below["compares"]:
            positive = int((q_all > 0).sum())
            claims.append(
                Claim(
                    stated("value-function", "only_double_below_zero"),
                    "reproduced" if positive == 0 else "contradicted",
                    f"{positive} of {len(q_all)} Double BDQN runs have a positive value on the grid at some iteration.",
                )
            )
    text = "\n\n".join(
        [
            header(published),
            "Verdicts (thesis §4.2.6; the shape of the value function is in the figure, not in the data file):",
            claims_markdown(claims),
            table_markdown(
                [
                    "arm",
                    f"largest value, iteration {last}",
                    "runs positive then",
                    "largest value, all iterations",
                    "runs positive at some iteration",
                    f"score after iteration {last}",
                ],
                rows,
            ),
        ]
    )
    return Section(text, claims)


# --------------------------------------------------------------------------------------------------------- per


def _per_late_differences(table: pd.DataFrame, late: pd.Series) -> dict[tuple[int, int], Difference]:
    """Per ``(batch, C)``: prioritized minus uniform of the runs' mean scores over iterations 20-30."""
    return {
        (batch, C): difference(
            select(late, arm="prioritized", batch=batch, C=C), select(late, arm="uniform", batch=batch, C=C)
        )
        for batch in sorted(table["batch"].unique())
        for C in sorted(table["C"].unique())
    }


def _per_claims(table: pd.DataFrame, final: pd.Series, found: dict[tuple[int, int], Difference], last: int) -> list[Claim]:
    claims = []
    big, small = max(table["batch"]), min(table["batch"])
    slow, fast = max(table["C"]), min(table["C"])
    cell = found[big, slow]
    claims.append(
        Claim(
            stated("per", "no_improvement", slow=slow, big=big),
            claim_outcome(cell.low, cell.high, claim("per", "no_improvement")["expect"]),
            f"Prioritized {MINUS} uniform over iterations 20-30: {cell.text()}.",
        )
    )
    cell = found[small, fast]
    per, uniform = claim("per", "less_variance")["compares"]
    variance = bootstrap_difference_ci(
        select(final, arm=per, batch=big, C=slow), select(final, arm=uniform, batch=big, C=slow), statistic="std"
    )
    claims.append(
        Claim(
            stated("per", "less_variance", slow=slow, big=big),
            claim_outcome(variance[1], variance[2], claim("per", "less_variance")["expect"]),
            f"Standard deviation over the seeds of the score after iteration {last}, prioritized {MINUS} uniform: "
            f"{interval(*variance, sign=True)}.",
        )
    )
    claims.append(
        Claim(
            stated("per", "improved_slightly", small=small, fast=fast),
            claim_outcome(cell.low, cell.high, claim("per", "improved_slightly")["expect"]),
            f"Prioritized {MINUS} uniform over iterations 20-30: {cell.text()}.",
        )
    )
    return claims


def render_per(published: Published) -> Section:
    table = published.table
    last, final, late = _final_and_late(table)
    found = _per_late_differences(table, late)
    rows = []
    for (batch, C), cell in found.items():
        spread = [float(np.std(select(final, arm=arm, batch=batch, C=C), ddof=1)) for arm in ("uniform", "prioritized")]
        rows.append(
            [
                f"{batch}, {C}",
                mean_text(select(final, arm="uniform", batch=batch, C=C)),
                mean_text(select(final, arm="prioritized", batch=batch, C=C)),
                cell.text(),
                f"{number(spread[0])} / {number(spread[1])}",
            ]
        )
    claims = _per_claims(table, final, found, last)
    text = "\n\n".join(
        [
            header(published),
            "Verdicts (thesis §4.2.7):",
            claims_markdown(claims),
            table_markdown(
                [
                    "batch, C",
                    f"uniform, after iteration {last}",
                    f"prioritized, after iteration {last}",
                    "prioritized - uniform, mean of iterations 20-30",
                    "seed standard deviation after the last iteration, uniform / prioritized",
                ],
                rows,
            ),
        ]
    )
    return Section(text, claims)


# ------------------------------------------------------------------------------------------------------ timing


def _timing_claims(totals: pd.Series, growth: pd.Series, second: pd.Series, device: str) -> list[Claim]:
    """The thesis' claims of §4.2.8 on one device; ``second``: each run's time of iteration 2 (the start)."""
    claims = []

    def compare(a: str, b: str, series: pd.Series) -> Difference:
        return difference(select(series, arm=a, device=device), select(series, arm=b, device=device))

    slower, grows = claim("timing", "bdqn_slower"), claim("timing", "bdqn_grows")
    uncached, dqn = slower["compares"]
    arms = set(totals.index.get_level_values("arm"))
    if {uncached, dqn} <= arms:
        found = compare(uncached, dqn, totals)
        claims.append(
            Claim(
                stated("timing", "bdqn_slower", device=device.upper()),
                claim_outcome(found.low, found.high, slower["expect"]),
                f"Uncached BDQN {MINUS} DQN over all iterations: {found.text(1)} s (ratio {number(found.a / found.b, 2)}).",
            )
        )
        growing = select(growth, arm=grows["compares"][0], device=device)
        mean, low, high = bootstrap_ci(growing)
        claims.append(
            Claim(
                stated("timing", "bdqn_grows", device=device.upper()),
                claim_outcome(low, high, grows["expect"]),
                f"Uncached BDQN, last iteration minus the second: {interval(mean, low, high, 2, sign=True)} s.",
            )
        )
    double = claim("timing", "double_slower")
    if set(double["compares"]) <= arms:
        found = compare(double["compares"][0], double["compares"][1], totals)
        claims.append(
            Claim(
                stated("timing", "double_slower", device=device.upper()),
                claim_outcome(found.low, found.high, double["expect"]),
                f"Double BDQN {MINUS} BDQN (both with cached targets) over all iterations: {found.text(1)} s.",
            )
        )
    slowest, slower_growth = claim("timing", "per_slowest_at_start"), claim("timing", "per_grows_slower")
    per, cached = slower_growth["compares"]
    if per in arms and len(arms) > 1:
        others = [arm for arm in dict.fromkeys(totals.index.get_level_values("arm")) if arm != per]
        start = {arm: compare(per, arm, second) for arm in others}
        claims.append(
            Claim(
                stated("timing", "per_slowest_at_start", device=device.upper()),
                combine([claim_outcome(found.low, found.high, slowest["expect"]) for found in start.values()]),
                f"BDQN + PER {MINUS} each other arm at iteration 2: "
                + "; ".join(f"{arm}: {found.text(2)} s" for arm, found in start.items())
                + ".",
            )
        )
    if per in arms and cached in arms:
        found = compare(per, cached, growth)
        claims.append(
            Claim(
                stated("timing", "per_grows_slower", device=device.upper()),
                claim_outcome(found.low, found.high, slower_growth["expect"]),
                f"Last iteration minus the second, BDQN + PER {MINUS} BDQN (both with cached targets, as the package "
                f"runs them): {found.text(2)} s (their growths: {number(found.a, 2)} and {number(found.b, 2)} s).",
            )
        )
    return claims


def render_timing(published: Published) -> Section:
    table = published.table
    last = int(table["iteration"].max())
    totals = per_run(table, "iteration_time_s", "sum")
    second = per_run(table, "iteration_time_s", "first", table["iteration"] == 2)
    final = per_run(table, "iteration_time_s", "first", table["iteration"] == last)
    growth = final - second
    rows, claims = [], []
    for device in dict.fromkeys(table["device"]):
        claims += _timing_claims(totals, growth, second, device)
        for arm in dict.fromkeys(table["arm"]):
            rows.append(
                [
                    device,
                    arm,
                    mean_text(select(second, arm=arm, device=device), 2),
                    mean_text(select(final, arm=arm, device=device), 2),
                    mean_text(select(totals, arm=arm, device=device)),
                ]
            )
    if "cuda" not in set(table["device"]):
        claims.append(
            Claim(
                stated("timing", "gpu_speed_up"),
                "not shown",
                "The data file has no CUDA runs (`python -m research timing --profile full` adds them where a GPU is "
                "available).",
            )
        )
    text = "\n\n".join(
        [
            header(published),
            "Verdicts (thesis §4.2.8):",
            claims_markdown(claims),
            table_markdown(["device", "variant", "iteration 2 (s)", f"iteration {last} (s)", f"{last} iterations (s)"], rows),
        ]
    )
    return Section(text, claims)


#: The renderer of each thesis experiment's section from its data file
RENDERERS: dict[str, Callable[[Published], Section]] = {
    "model-complexity": render_model_complexity,
    "update-rate": render_update_rate,
    "sparse-rewards": render_sparse_rewards,
    "lunar-lander": render_lunar_lander,
    "double": render_double,
    "value-function": render_value_function,
    "per": render_per,
    "timing": render_timing,
}


__all__ = ["RENDERERS", "Section"]
