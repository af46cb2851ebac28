"""``python -m sb3_bdqn``: the ``sb3-bdqn`` command (:mod:`sb3_bdqn.cli`)."""

import sys

from sb3_bdqn.cli import main

if __name__ == "__main__":
    sys.exit(main())
