"""The example count of a property test, by hypothesis profile (registered in tests/conftest.py).

``make test`` runs the default profile: every test its full count. ``make check`` (the quick tier)
loads the ``quick`` profile (``SOFTARM_HYPOTHESIS_PROFILE=quick``): each count is capped at that
profile's ``max_examples``, so the quick tier runs the same properties on fewer examples (the
``@example`` cases, which pin failures found once, always run).
"""

import os

from hypothesis import settings

__all__ = ["examples"]


def examples(n: int) -> int:
    """``n``, or under the quick profile ``min(n, quick max_examples)``."""
    if os.environ.get("SOFTARM_HYPOTHESIS_PROFILE", "default") == "quick":
        return min(n, settings.get_profile("quick").max_examples)
    return n
