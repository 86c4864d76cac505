"""Atomic output (temp path, then rename): kept here for compatibility; the home is :mod:`common.atomic`.

Code that imports ``sim.atomic`` keeps working and gets the very same objects.
"""

from common.atomic import *  # noqa: F401,F403
from common.atomic import __all__  # noqa: F401
