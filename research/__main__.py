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

from research.harness.cli import main


def run() -> int:
    """:return: The exit status of :func:`research.harness.cli.main` (0 where the reader of the output stopped early)"""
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
