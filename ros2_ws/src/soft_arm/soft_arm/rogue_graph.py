"""The graph listings the rogue watch is fed (``arm.rogue``): publishers per topic, own GIDs.

rclpy's publisher has no GID accessor and its message info no publisher GID; the graph API
(``Node.get_publishers_info_by_topic``) names every writer on a topic with its ``endpoint_gid``,
node name and namespace. A node's own writers are in its local graph cache as soon as they are
created, so a node finds its own GID there by its name and namespace.
"""

from __future__ import annotations

import time

from arm.rogue import gid_hex

__all__ = ["publishers_of", "listings", "own_gid", "GraphLook"]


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


class GraphLook:
    """Listings of many topics at a fraction of the cost: a topic is listed afresh when its writer
    count changed since its last listing, and otherwise in turn, ``per_look`` topics per look.

    Counting the writers of a topic costs a fraction of listing them; a stranger that joins raises
    the count at once. One that takes the place of a writer that left within the same interval keeps
    the count and is seen when its topic's turn comes (every ``len(topics) / per_look`` looks).

    Parameters
    ----------
    node : rclpy.node.Node
    per_look : int
        Topics listed in turn at each look, besides those whose count changed.
    """

    def __init__(self, node, per_look: int = 4):
        self.node = node
        self.per_look = max(1, int(per_look))
        self._count = {}
        self._listing = {}
        self._turn = 0

    def __call__(self, topics) -> dict:
        """topic -> [(gid, node)] for every topic of ``topics``."""
        topics = list(topics)
        if not topics:
            return {}
        turn = {topics[(self._turn + k) % len(topics)] for k in range(min(self.per_look, len(topics)))}
        self._turn = (self._turn + self.per_look) % len(topics)
        out = {}
        for t in topics:
            c = self.node.count_publishers(t)
            if t in turn or self._count.get(t) != c or t not in self._listing:
                self._listing[t] = publishers_of(self.node, t)
                self._count[t] = c
            out[t] = self._listing[t]
        return out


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
