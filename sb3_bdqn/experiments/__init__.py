"""
Reproducible experiments: run many training runs with the thesis' evaluation protocol, in parallel and resumable,
and aggregate their scores over seeds (:mod:`sb3_bdqn.experiments.runner`).
"""

from sb3_bdqn.experiments.runner import (
    ALGOS,
    RunSpec,
    aggregate,
    bootstrap_ci,
    bootstrap_difference_ci,
    execute_run,
    plot_heatmaps,
    plot_learning_curves,
    resolve_hyperparams,
    run_metrics,
    run_specs,
)

__all__ = [
    "ALGOS",
    "RunSpec",
    "aggregate",
    "bootstrap_ci",
    "bootstrap_difference_ci",
    "execute_run",
    "plot_heatmaps",
    "plot_learning_curves",
    "resolve_hyperparams",
    "run_metrics",
    "run_specs",
]
