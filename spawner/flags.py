"""Values of the spawner's flags that more than the command line reads (a plan, the graph).

Pure parsing and validation, no ROS: :mod:`spawner.settings` (the flags), :mod:`spawner.plan` (the
same values in a deployment plan) and :mod:`spawner.processes` all call it.
"""

from __future__ import annotations

from arm.node_params import BRIDGE_PARAMS, validate
from common.errors import ParameterError

__all__ = ["parse_foxglove"]


def parse_foxglove(text: str) -> tuple:
    """``[HOST:]PORT`` -> (host, port), checked against the bridge's schema (``BRIDGE_PARAMS``).

    A bare port binds 127.0.0.1. Raises ParameterError naming ``--foxglove``.
    """
    host, sep, port_text = str(text).rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    try:
        port = int(port_text)
    except ValueError:
        raise ParameterError("--foxglove", text, "must be [HOST:]PORT with an integer port") from None
    if not host:
        raise ParameterError("--foxglove", text, "HOST must not be empty (omit it for 127.0.0.1)")
    try:
        validate(BRIDGE_PARAMS, "port", port)
        validate(BRIDGE_PARAMS, "host", host)
    except ParameterError as e:
        raise ParameterError("--foxglove", text, e.reason) from None
    return host, port
