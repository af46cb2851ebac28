"""
Reproducible experiments: run many training runs with the thesis' evaluation protocol, in parallel (local processes
or Ray tasks) and resumable, aggregate their scores over seeds (:mod:`sb3_bdqn.experiments.runner`), and the
thesis' figures of chapter 4 (:mod:`sb3_bdqn.experiments.thesis`, ``sb3-bdqn experiment NAME``).
Needs the ``experiments`` extra (``pip install 'sb3-bdqn[experiments]'``: pandas, scipy, Ray).
"""

from sb3_bdqn.extras import require_extra

require_extra("experiments", "sb3_bdqn.experiments")

# The extra's modules are there: the rest imports them
from sb3_bdqn.experiments.runner import (  # noqa: E402
    ALGOS,
    BACKENDS,
    RunSpec,
    aggregate,
    bootstrap_ci,
    bootstrap_difference_ci,
    execute_run,
    load_values,
    plot_heatmaps,
    plot_learning_curves,
    resolve_hyperparams,
    run_metrics,
    run_specs,
    value_grid_states,
)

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
