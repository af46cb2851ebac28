"""
Reproducible experiments: run many training runs with the thesis' evaluation protocol, in parallel (local processes
or Ray tasks) and resumable, and aggregate their scores over seeds: the run specs (:mod:`sb3_bdqn.experiments.runner`),
one run (:mod:`~sb3_bdqn.experiments.execution`), many runs and their files (:mod:`~sb3_bdqn.experiments.backends`),
statistics (:mod:`~sb3_bdqn.experiments.statistics`) and figures (:mod:`~sb3_bdqn.experiments.plots`); the
experiments of ``sb3-bdqn experiment NAME`` (:mod:`sb3_bdqn.experiments.registry`): the thesis' figures of chapter 4
(:mod:`sb3_bdqn.experiments.thesis`) and the studies beyond it.
Needs the ``experiments`` extra (``pip install 'sb3-bdqn[experiments]'``: pandas, scipy, Ray).
"""

from sb3_bdqn.extras import require_extra

require_extra("experiments", "sb3_bdqn.experiments")

# The extra's modules are there: the rest imports them
from sb3_bdqn.experiments.backends import BACKENDS, run_specs  # noqa: E402
from sb3_bdqn.experiments.execution import execute_run, load_values, value_grid_states  # noqa: E402
from sb3_bdqn.experiments.plots import plot_heatmaps, plot_learning_curves  # noqa: E402
from sb3_bdqn.experiments.runner import ALGOS, RunSpec, resolve_hyperparams  # noqa: E402
from sb3_bdqn.experiments.statistics import aggregate, bootstrap_ci, bootstrap_difference_ci, run_metrics  # noqa: E402

__all__ = [
    "ALGOS",
    "BACKENDS",
    "RunSpec",
    "aggregate",
    "bootstrap_ci",
    "bootstrap_difference_ci",
    "execute_run",
    "load_values",
    "plot_heatmaps",
    "plot_learning_curves",
    "resolve_hyperparams",
    "run_metrics",
    "run_specs",
    "value_grid_states",
]
