"""
The generated section of the Lunar Lander search (``docs/beyond_the_thesis.md``, and its summary on
``docs/results.md``) and its two figures, recomputed from the runs' own files in ``docs/data/lunar_lander_search/``
(:func:`~research.studies.lunar_lander_search.write_run_files`) by ``python -m research report``: per part
(the reporting seeds 0-4, the held-out seeds 5-9) the final models' seed mean and its interval from
:data:`LUNAR_MIN_INTERVAL_SEEDS` seeds on, whether the goal of 200 is reached (the interval at 200 or above), the
differences to both DQNs, and the learning curves.
"""

import json
from pathlib import Path

import numpy as np
import pandas as pd

from research.studies.lunar_lander_search import CHOSEN, HELD_OUT, HELD_OUT_SEEDS, REPORTED, SEARCH_SEED, plot_goal
from research.harness.runner import seed_text
from research.harness.statistics import bootstrap_ci
from research.report.verdicts import MIN_INTERVAL_SEEDS, difference, mean_text, number, table_markdown

#: The goal of Lunar Lander (RL Zoo's and Gymnasium's "solved")
LUNAR_GOAL = 200.0

#: The fewest seeds of a configuration that get an interval in the search's tables and differences: with two, a
#: percentile bootstrap of the mean only sees three resampled means and its "95%" interval is the two values' range
#: (Fig. 4.7 calls its 2 seeds too few for intervals for the same reason): the verdicts' own fewest seeds
LUNAR_MIN_INTERVAL_SEEDS = MIN_INTERVAL_SEEDS


#: The runs each reported part of the Lunar Lander search holds when complete: its configurations and seeds
LUNAR_SEARCH_PARTS = {"reporting": (REPORTED, tuple(range(5))), "held-out": (HELD_OUT, HELD_OUT_SEEDS)}


def _lunar_search_data(data: Path) -> tuple[pd.DataFrame, pd.DataFrame, str] | None:
    """
    The evaluations and final scores of the Lunar Lander search's reported runs, from the runs' own files in
    ``lunar_lander_search/`` (:func:`~research.studies.lunar_lander_search.write_run_files`): the reported
    configurations on the reporting seeds 0-4, the held-out ones on the held-out seeds, whichever of them are there.

    :return: Evaluations (part, arm, seed, steps, score), final scores (part, arm, seed, final: the mean return over the
        longest final evaluation) and the files they come from; ``None`` without any
    """
    folder = data / "lunar_lander_search"
    frames, finals = [], []
    for part, (configs, seeds) in LUNAR_SEARCH_PARTS.items():
        for config in configs:
            for seed in seeds:
                run = folder / f"{config}-s{seed}.csv"
                evaluations = [json.loads(path.read_text()) for path in sorted(folder.glob(f"{config}-s{seed}-final*.json"))]
                if not (run.exists() and evaluations):
                    continue
                frames.append(pd.read_csv(run).rename(columns={"config": "arm"}).assign(part=part))
                returns = max((evaluation["returns"] for evaluation in evaluations), key=len)
                finals.append(dict(part=part, arm=config, seed=seed, final=float(np.mean(returns))))
    if not frames:
        return None
    return pd.concat(frames, ignore_index=True), pd.DataFrame(finals), "the per-run files in `docs/data/lunar_lander_search/`"


def _lunar_search_rows(evaluations: pd.DataFrame, finals: pd.DataFrame, part: str) -> tuple[list[list[str]], dict]:
    rows, values = [], {}
    for arm in [config for config in dict.fromkeys(evaluations[evaluations["part"] == part]["arm"])]:
        runs = evaluations[(evaluations["part"] == part) & (evaluations["arm"] == arm)]
        curves = runs.pivot_table(index="steps", columns="seed", values="score")
        mean = curves.mean(axis=1)
        final = finals[(finals["part"] == part) & (finals["arm"] == arm)]["final"].to_numpy()
        values[arm] = final
        if curves.shape[1] < LUNAR_MIN_INTERVAL_SEEDS:
            bound = f"n/a ({_lunar_seeds(curves.shape[1])})"
        else:
            lows = np.array([bootstrap_ci(curves.loc[steps].to_numpy())[1] for steps in curves.index])
            bound = f"{int((lows >= LUNAR_GOAL).sum())} of {len(mean)}"
        rows.append(
            [
                f"`{arm}`",
                seed_text(curves.columns),
                mean_text(final, min_seeds=LUNAR_MIN_INTERVAL_SEEDS),
                f"{int((mean >= LUNAR_GOAL).sum())} of {len(mean)}",
                bound,
                f"{number(mean.max())} ({int(mean.idxmax()):,})",
            ]
        )
    return rows, values


def _lunar_seeds(n_seeds: int) -> str:
    """``"one seed"``, ``"2 seeds"``: a configuration's seeds where they are too few for an interval."""
    return "one seed" if n_seeds == 1 else f"{n_seeds} seeds"


def _lunar_search_missing(evaluations: pd.DataFrame, part: str) -> list[str]:
    """The sentence naming a part's runs that are not on disk yet (none when the part is complete)."""
    configs, seeds = LUNAR_SEARCH_PARTS[part]
    runs = evaluations[evaluations["part"] == part]
    ran = set(zip(runs["arm"], runs["seed"], strict=True))
    left_out = {config: [seed for seed in seeds if (config, seed) not in ran] for config in configs}
    missing = {config: left for config, left in left_out.items() if left}
    if not missing:
        return []
    names = ", ".join(
        f"`{config}` ({'seed' if len(left) == 1 else 'seeds'} {seed_text(left)})" for config, left in missing.items()
    )
    total = len(configs) * len(seeds)
    return [f"Not run yet: {names}; the numbers here are of {len(ran)} of the part's {total} runs."]


def render_lunar_lander_search(data: Path) -> str:
    """The Lunar Lander search's reported configurations: the goal of 200, BDQN against DQN, per part."""
    found = _lunar_search_data(data)
    if found is None:
        return "**No data of the Lunar Lander search on disk.**"
    evaluations, finals, source = found
    parts = [
        f"Data: {source}. Final model: the mean return over 100 new episodes per run, then the mean over the seeds "
        f"[95% CI, from {LUNAR_MIN_INTERVAL_SEEDS} seeds on]; the goal counts as reached where that interval lies at "
        f"{number(LUNAR_GOAL)} or above; the learning curve is the seed mean of the 5-episode evaluations every 10,000 steps."
    ]
    for part, title in (("reporting", "Reporting seeds"), ("held-out", "Held-out seeds")):
        configs, part_seeds = LUNAR_SEARCH_PARTS[part]
        if part not in set(evaluations["part"]):
            if part == "held-out":
                parts.append(
                    f"**Held-out seeds {seed_text(part_seeds)}: not run yet** ({', '.join(f'`{c}`' for c in configs)}); "
                    f"the reporting seeds {seed_text(sorted(set(CHOSEN.seeds) - {SEARCH_SEED}))} served the choice of "
                    "`bdqn_c2500_g16` too, so until then no number here is on seeds that chose nothing."
                )
            continue
        rows, values = _lunar_search_rows(evaluations, finals, part)
        chosen = values.get("bdqn_c2500_g16", np.array([]))
        lines = []
        if chosen.size:
            mean, chosen_text = float(np.mean(chosen)), mean_text(chosen, min_seeds=LUNAR_MIN_INTERVAL_SEEDS)
            if chosen.size < len(part_seeds):
                # a verdict on the goal waits for all of the part's seeds
                lines.append(
                    f"**Goal of {number(LUNAR_GOAL)}: no verdict yet**: the chosen BDQN (`bdqn_c2500_g16`) has run on "
                    f"{chosen.size} of the part's {len(part_seeds)} seeds; its final "
                    f"{'model scores' if chosen.size == 1 else 'models score'} {chosen_text} over 100 new "
                    "episodes."
                )
            else:
                # reached only where the interval supports it: its lower end at the goal or above
                low = bootstrap_ci(chosen)[1]
                reached = bool(np.isfinite(low) and low >= LUNAR_GOAL)
                why = {
                    (True, True): ", the whole interval at the goal or above",
                    (False, True): ": the mean is above the goal, but the interval reaches below it",
                }.get((reached, mean >= LUNAR_GOAL), "")
                lines.append(
                    f"**Goal of {number(LUNAR_GOAL)} {'reached' if reached else 'not reached'}** by the chosen BDQN "
                    f"(`bdqn_c2500_g16`): its final models score {chosen_text} over 100 new episodes{why}."
                )
            for dqn in ("dqn_g16", "dqn_g4"):
                if dqn in values:
                    gap = difference(chosen, values[dqn])
                    steps = "the same gradient steps" if dqn == "dqn_g16" else "a quarter of its gradient steps"
                    fewest, dqn_text = min(gap.n_a, gap.n_b), mean_text(values[dqn], min_seeds=LUNAR_MIN_INTERVAL_SEEDS)
                    if fewest < LUNAR_MIN_INTERVAL_SEEDS:
                        # a difference with too few seeds on a side is given without an interval or a side
                        said = f"no interval yet ({_lunar_seeds(fewest)} on a side)"
                        gap_text = number(gap.difference, sign=True)
                    else:
                        verdict = gap.side if gap.side != "not distinguishable" else "not distinguishable from it"
                        said, gap_text = f"BDQN is {verdict}", gap.text()
                    lines.append(f"Against `{dqn}` (DQN with {steps}; {dqn_text}): {gap_text}, {said}.")
        lines += _lunar_search_missing(evaluations, part)
        ran = evaluations[evaluations["part"] == part]["seed"].unique()
        if len(ran) == 1:
            title, served = title.removesuffix("s"), " (it chose nothing)"
        else:
            served = " (they also served the choice of `bdqn_c2500_g16`)" if part == "reporting" else " (they chose nothing)"
        parts += [
            f"{title} {seed_text(ran)}{served}:",
            " ".join(lines),
            table_markdown(
                [
                    "config",
                    "seeds",
                    "final model, 100 episodes",
                    "curve at 200 or more",
                    "curve's lower bound at 200 or more",
                    "peak of the curve (steps)",
                ],
                rows,
            ),
        ]
    return "\n\n".join(part for part in parts if part)


#: The figures of the Lunar Lander search's reported parts: part -> file name in the images folder
LUNAR_SEARCH_FIGURES = {"reporting": "beyond_lunar_lander.png", "held-out": "beyond_lunar_lander_held_out.png"}


def draw_lunar_lander_search(data: str | Path, images: str | Path) -> list[Path]:
    """
    Draw the learning curves of the Lunar Lander search's reported parts from the runs' own files in the data folder
    (the runs of the pages' section ``lunar-lander-search``): per configuration the mean over the seeds, the band
    between the lowest and the highest seed, and each seed thinly.

    :param data: The data folder (``docs/data``)
    :param images: The folder of the figures (``docs/images``): :data:`LUNAR_SEARCH_FIGURES`
    :return: The figures drawn (none without the search's files)
    """
    found = _lunar_search_data(Path(data))
    if found is None:
        return []
    evaluations = found[0].rename(columns={"arm": "config"})
    drawn = []
    for part, name in LUNAR_SEARCH_FIGURES.items():
        runs = evaluations[evaluations["part"] == part]
        if runs.empty:
            continue
        configs = [config for config in LUNAR_SEARCH_PARTS[part][0] if config in set(runs["config"])]
        seeds = seed_text(sorted(runs["seed"].unique()))
        path = Path(images) / name
        plot_goal(runs, configs, path, f"LunarLander-v3, {part} seeds {seeds} (band: lowest to highest seed)")
        drawn.append(path)
    return drawn


__all__ = [
    "LUNAR_GOAL",
    "LUNAR_MIN_INTERVAL_SEEDS",
    "LUNAR_SEARCH_FIGURES",
    "draw_lunar_lander_search",
    "render_lunar_lander_search",
]
