"""
The optional parts of the install, ``pip install 'sb3-bdqn[EXTRA]'`` (``pyproject.toml``), and the one-line error
that names the extra when a feature needs one that is not installed. The plain install is what the algorithm and
the ``sb3-bdqn`` command's ``train``, ``enjoy`` and ``record-video`` need (docs/install.md).
"""

import importlib.util

__all__ = ["EXTRAS", "MissingExtraError", "is_installed", "missing_modules", "require_extra"]

#: Each extra and the modules whose presence shows that it is installed
EXTRAS: dict[str, tuple[str, ...]] = {
    # the research of a clone of the repository (python -m research; Ray only for --backend ray)
    "research": ("pandas", "scipy"),
    # RL Zoo's plot commands and train -optimize's report (pandas)
    "plots": ("seaborn", "pandas", "scipy"),
    # Lunar Lander
    "box2d": ("Box2D",),
    # MinAtar and Atari
    "atari": ("minatar", "ale_py", "cv2"),
}


class MissingExtraError(ImportError):
    """A feature needs an extra of this package that is not installed (the message names it)."""


def is_installed(module: str) -> bool:
    """:return: Whether ``module`` can be imported (it is found, not imported)"""
    return importlib.util.find_spec(module) is not None


def missing_modules(extra: str) -> list[str]:
    """
    :param extra: A key of :data:`EXTRAS`
    :return: Its modules that cannot be imported, in :data:`EXTRAS`' order
    """
    if extra not in EXTRAS:
        raise ValueError(f"extra must be one of {sorted(EXTRAS)}, got {extra!r}")
    return [module for module in EXTRAS[extra] if not is_installed(module)]


def require_extra(extra: str, feature: str, modules: tuple[str, ...] | None = None) -> None:
    """
    Fail with one line naming the extra if ``feature`` cannot work without it.

    :param extra: A key of :data:`EXTRAS`
    :param feature: What needs it, for the message (e.g. ``"sb3-bdqn plot_train"``)
    :param modules: The modules ``feature`` needs (default: all of :data:`EXTRAS` ``[extra]``)
    :raises MissingExtraError: If one of them is missing
    """
    missing = missing_modules(extra) if modules is None else [module for module in modules if not is_installed(module)]
    if missing:
        raise MissingExtraError(
            f"{feature} needs the {extra!r} extra (no module {', '.join(map(repr, missing))}): pip install 'sb3-bdqn[{extra}]'"
        )
