"""The output-target policy: kept here for compatibility; the home is :mod:`common.outputs`.

Code that imports ``sim.outputs`` keeps working and gets the very same objects.
"""

from common.outputs import *  # noqa: F401,F403
from common.outputs import __all__  # noqa: F401
