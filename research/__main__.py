"""
``python -m research``, from a clone of the repository: run an experiment (a thesis figure or a study of the
documentation) or rewrite the results pages from the data files (:mod:`research.harness.cli`).

::

    python -m research --list
    python -m research model-complexity --profile smoke
    python -m research report
"""

import os
import sys

from sb3_bdqn.extras import MissingExtraError, require_extra


def run() -> int:
    """
    :return: The exit status of :func:`research.harness.cli.main` (0 where the reader of the output stopped early; 2,
        with the one-line message, where the extra ``research`` is not installed)
    """
    try:
        require_extra("research", "python -m research")
    except MissingExtraError as error:
        print(f"{error} (or make study, which sets up .venv)", file=sys.stderr)
        return 2
    from research.harness.cli import main

    try:
        status = main(sys.argv[1:])
        sys.stdout.flush()  # a closed pipe fails here, not at exit
    except BrokenPipeError:
        # The reader stopped early (``python -m research --list | head``): Python's recipe, no traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return status


if __name__ == "__main__":
    sys.exit(run())
