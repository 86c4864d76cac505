"""The earlier name of :mod:`rosio.bag`: ``python -m ros2lite.bag reindex DIR`` still works.

Only the command is kept here; code imports :mod:`rosio.bag`.
"""

import sys

from rosio.bag import main

if __name__ == "__main__":
    sys.exit(main())
