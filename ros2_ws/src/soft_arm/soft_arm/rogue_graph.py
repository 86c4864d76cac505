"""The graph listings the rogue watch is fed (``arm.rogue``): publishers per topic, own GIDs.

rclpy's publisher has no GID accessor and its message info no publisher GID; the graph API
(``Node.get_publishers_info_by_topic``) names every writer on a topic with its ``endpoint_gid``,
node name and namespace. A node's own writers are in its local graph cache as soon as they are
created, so a node finds its own GID there by its name and namespace.
"""

from __future__ import annotations

import time

from arm.rogue import gid_hex

__all__ = ["publishers_of", "listings", "own_gid"]


def publishers_of(node, topic: str) -> list:
    """``[(gid hex, "namespace/name" of its node)]`` of the writers on ``topic`` (fully qualified)."""
    out = []
    for info in node.get_publishers_info_by_topic(topic):
        ns = info.node_namespace.rstrip("/")
        out.append((gid_hex(info.endpoint_gid), f"{ns}/{info.node_name}"))
    return out


def listings(node, topics) -> dict:
    """topic -> :func:`publishers_of` for every topic of ``topics``."""
    return {t: publishers_of(node, t) for t in topics}


def own_gid(node, topic: str, wait_s: float = 0.0) -> str:
    """The GID (hex) of ``node``'s own writer on ``topic`` ('' if the graph does not show it)."""
    deadline = time.monotonic() + wait_s
    name, ns = node.get_name(), node.get_namespace()
    while True:
        for info in node.get_publishers_info_by_topic(topic):
            if info.node_name == name and info.node_namespace == ns:
                return gid_hex(info.endpoint_gid)
        if time.monotonic() >= deadline:
            return ""
        time.sleep(0.01)
