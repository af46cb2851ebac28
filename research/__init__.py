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

import importlib
from typing import Any

from sb3_bdqn.extras import require_extra

#: The names this package lends from its modules, imported on first use (so that ``python -m research`` can say what
#: is missing before anything needs the extra's libraries)
_EXPORTS = {
    "ALGOS": "research.harness.runner",
    "BACKENDS": "research.harness.backends",
    "RunSpec": "research.harness.runner",
    "aggregate": "research.harness.statistics",
    "bootstrap_ci": "research.harness.statistics",
    "bootstrap_difference_ci": "research.harness.statistics",
    "execute_run": "research.harness.execution",
    "load_values": "research.harness.execution",
    "plot_heatmaps": "research.report.plots",
    "plot_learning_curves": "research.report.plots",
    "resolve_hyperparams": "research.harness.runner",
    "run_metrics": "research.harness.statistics",
    "run_specs": "research.harness.backends",
    "value_grid_states": "research.harness.execution",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'research' has no attribute {name!r}")
    require_extra("research", "the research package")
    return getattr(importlib.import_module(_EXPORTS[name]), name)
