"""Figures of finished runs: learning curves over seeds and heatmaps over hidden sizes and iterations."""

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from research.harness.statistics import aggregate


def pyplot() -> Any:
    """Matplotlib's ``pyplot`` with the non-interactive ``Agg`` backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_learning_curves(
    rows: pd.DataFrame,
    path: str | Path,
    labels: Sequence[str],
    hidden_sizes: Sequence[int],
    title: str = "",
    reference: float | None = None,
) -> None:
    """
    Mean score over seeds after each iteration, with a bootstrap 95% band, one panel per hidden size.

    :param rows: Tidy rows (with a ``variant`` label per run)
    :param path: PNG file to write
    :param labels: Variant labels to draw, in this order
    :param hidden_sizes: One panel per hidden size
    :param title: Figure title
    :param reference: A score to mark with a dashed line (e.g. the thesis' peak)
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, len(hidden_sizes), figsize=(6.0 * len(hidden_sizes), 4.4), dpi=110, squeeze=False)
    colors = plt.get_cmap("tab10")
    for ax, hidden in zip(axes[0], hidden_sizes, strict=True):
        for index, label in enumerate(labels):
            subset = rows[(rows["variant"] == label) & (rows["hidden"] == hidden)]
            if subset.empty:
                continue
            curve = aggregate(subset, ["iteration"], ["score"], n_resamples=2000)
            style = "--" if "dqn" in label.lower() else "-"
            color = colors(index % 10)
            ax.plot(curve["iteration"], curve["score_mean"], style, color=color, label=label, linewidth=1.4)
            ax.fill_between(curve["iteration"], curve["score_low"], curve["score_high"], color=color, alpha=0.12)
        if reference is not None:
            ax.axhline(reference, color="grey", linestyle=":", linewidth=1)
        ax.set_title(f"hidden {hidden}")
        ax.set_xlabel("iteration (C steps each)")
        ax.set_ylabel("greedy score (mean over seeds, 95% CI)")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def heatmap_matrix(rows: pd.DataFrame, hidden_sizes: Sequence[int], n_iterations: int, row: str = "hidden") -> np.ndarray:
    """
    Mean score over seeds per hidden size (rows) and iteration (columns); NaN where no run exists.

    :param rows: Tidy rows of one algorithm or variant
    :param hidden_sizes: Row order (values of the ``row`` column)
    :param n_iterations: Number of columns (iterations ``1..n_iterations``)
    :param row: Column of the rows, e.g. ``"C"`` for thesis Fig. 4.4
    :return: ``[len(hidden_sizes), n_iterations]``
    """
    means = rows.groupby([row, "iteration"])["score"].mean()
    matrix = np.full((len(hidden_sizes), n_iterations), math.nan)
    for i, hidden in enumerate(hidden_sizes):
        for k in range(1, n_iterations + 1):
            if (hidden, k) in means.index:
                matrix[i, k - 1] = means.loc[(hidden, k)]
    return matrix


def heatmap_figure(
    matrix_a: np.ndarray,
    matrix_b: np.ndarray,
    names: tuple[str, str],
    hidden_sizes: Sequence[int],
    title: str = "",
    row_label: str = "hidden neurons",
) -> Any:
    """
    The figure of :func:`plot_heatmaps` from its matrices: the colour range of the two score panels spans their
    scores, that of the difference panel is symmetric around 0 and spans the largest difference; the ticks are
    whole iterations and the row values.

    :param matrix_a: Scores of ``a``, ``[len(hidden_sizes), n_iterations]`` (:func:`heatmap_matrix`)
    :param matrix_b: Scores of ``b``, the same shape
    :param names: Display names of ``a`` and ``b``
    :param hidden_sizes: Row values
    :param title: Figure title
    :param row_label: Label of the vertical axis
    :return: The matplotlib figure (three image panels with colour bars)
    """
    from matplotlib.ticker import MaxNLocator

    plt = pyplot()
    difference = matrix_a - matrix_b
    scores = np.concatenate([matrix_a.ravel(), matrix_b.ravel()])
    scores = scores[np.isfinite(scores)]
    low, high = (float(scores.min()), float(scores.max())) if scores.size else (0.0, 1.0)
    if low == high:  # one score everywhere: a unit range around it
        low, high = low - 0.5, high + 0.5
    limit = float(np.nanmax(np.abs(difference))) if np.isfinite(difference).any() else 0.0
    limit = limit if limit > 0 else 1.0
    panels = (
        (matrix_a, names[0], dict(cmap="viridis", vmin=low, vmax=high)),
        (matrix_b, names[1], dict(cmap="viridis", vmin=low, vmax=high)),
        (difference, f"{names[0]} - {names[1]}", dict(cmap="RdBu", vmin=-limit, vmax=limit)),
    )
    n_iterations = matrix_a.shape[1]
    fig, axes = plt.subplots(1, 3, figsize=(17, 4.4), dpi=110)
    extent = (0.5, n_iterations + 0.5, -0.5, len(hidden_sizes) - 0.5)
    for ax, (matrix, name, style) in zip(axes, panels, strict=True):
        image = ax.imshow(matrix, aspect="auto", origin="lower", extent=extent, interpolation="nearest", **style)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_yticks(range(len(hidden_sizes)), [str(h) for h in hidden_sizes])
        ax.set_xlabel("iteration")
        ax.set_ylabel(row_label)
        ax.set_title(name)
        fig.colorbar(image, ax=ax, label="score" if ax is not axes[2] else "score difference")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_heatmaps(
    rows_a: pd.DataFrame,
    rows_b: pd.DataFrame,
    path: str | Path,
    names: tuple[str, str],
    hidden_sizes: Sequence[int],
    n_iterations: int,
    title: str = "",
    row: str = "hidden",
    row_label: str = "hidden neurons",
) -> np.ndarray:
    """
    The thesis' Fig. 4.3 layout: mean score over seeds per hidden size and iteration for ``a``, for ``b`` and their
    difference ``a - b`` (Fig. 4.4 with ``row="C"``), drawn by :func:`heatmap_figure`.

    :param rows_a: Tidy rows of the first algorithm
    :param rows_b: Tidy rows of the second algorithm
    :param path: PNG file to write
    :param names: Display names of ``a`` and ``b``
    :param hidden_sizes: Hidden sizes (rows)
    :param n_iterations: Iterations (columns)
    :param title: Figure title
    :param row: Column of the rows (``hidden_sizes`` are its values)
    :param row_label: Label of the vertical axis
    :return: The difference matrix
    """
    plt = pyplot()
    matrix_a = heatmap_matrix(rows_a, hidden_sizes, n_iterations, row)
    matrix_b = heatmap_matrix(rows_b, hidden_sizes, n_iterations, row)
    fig = heatmap_figure(matrix_a, matrix_b, names, hidden_sizes, title, row_label)
    fig.savefig(path)
    plt.close(fig)
    return matrix_a - matrix_b
