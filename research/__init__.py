"""
The research of the repository, outside the installed package: run many training runs with the thesis' evaluation
protocol, in parallel (local processes or Ray tasks) and resumable, and aggregate their scores over seeds.
``research/harness/`` runs them: the run specs (:mod:`research.harness.runner`), one run
(:mod:`~research.harness.execution`), many runs and their files (:mod:`~research.harness.backends`), statistics
(:mod:`~research.harness.statistics`), the experiments of ``python -m research NAME``
(:mod:`research.harness.registry`); ``research/report/`` writes the results pages and figures
(:mod:`~research.report.plots`); ``research/studies/`` holds the thesis' figures of chapter 4
(:mod:`research.studies.thesis`) and the studies beyond it.
Needs the ``research`` extra (``pip install -e '.[research]'`` in a clone: pandas, scipy, Ray).
"""

from sb3_bdqn.extras import require_extra

require_extra("research", "python -m research")

# The extra's modules are there: the rest imports them
from research.harness.backends import BACKENDS, run_specs  # noqa: E402
from research.harness.execution import execute_run, load_values, value_grid_states  # noqa: E402
from research.report.plots import plot_heatmaps, plot_learning_curves  # noqa: E402
from research.harness.runner import ALGOS, RunSpec, resolve_hyperparams  # noqa: E402
from research.harness.statistics import aggregate, bootstrap_ci, bootstrap_difference_ci, run_metrics  # noqa: E402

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
