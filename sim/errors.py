"""The project's exceptions and warnings: kept here for compatibility; the home is :mod:`common.errors`.

Code that imports ``sim.errors`` keeps working and gets the very same objects.
"""

from common.errors import *  # noqa: F401,F403
from common.errors import __all__  # noqa: F401
