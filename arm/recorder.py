"""What the recorder counts: received messages and sequence-number gaps per topic (ROS-free).

rclpy hands a subscription callback that takes two arguments the message info of each sample,
whose ``publication_sequence_number`` is the writer's RTPS sequence number: 1, 2, 3, ... for
every sample the writer sent. A jump from s to s + m (m > 1) means m - 1 samples of that
writer never arrived: a gap. A writer that starts again (a respawned segment) begins at 1 anew,
so a decrease starts a new count instead of counting as loss. Counting from the start (the
spawner's recorder, matched before step 0) also counts samples before the first one received;
a recorder started later (the standalone command) counts from its first sample.

Topics with several writers (``/diagnostics``: one per segment) interleave their sequence
numbers and are counted as received only. On latest-value topics (writer history of one sample:
``/clock``, the marker, the run state) a newer sample replaces an older one not yet delivered
by design; what was skipped there is counted as ``superseded``, not as lost.
"""

from __future__ import annotations

__all__ = ["GapCounter"]


class GapCounter:
    """Per-topic receive and gap counts.

    Parameters
    ----------
    from_start : bool or set of str
        Count the samples a writer sent before the first one received as lost (a set: on these
        topics only; a transient-local topic such as the run state hands a late reader only its
        newest sample, which is not a loss).
    single_writer : set of str, optional
        Topics whose sequence numbers are checked (others are only counted).
    latest_only : set of str, optional
        Latest-value topics: skipped numbers count as ``superseded``.
    """

    def __init__(self, from_start: bool = False, single_writer=None, latest_only=()):
        self.from_start = from_start if isinstance(from_start, (set, frozenset)) else bool(from_start)
        self.single_writer = None if single_writer is None else set(single_writer)
        self.received = {}
        self.gaps = {}           # topic -> samples lost
        self.restarts = {}       # topic -> times the writer's numbering started again
        self.latest_only = set(latest_only)
        self.superseded = {}     # latest-value topic -> samples replaced before delivery
        self._last = {}

    def on_sample(self, topic: str, seq) -> int:
        """Record one sample; returns the samples lost just before it (0 for none)."""
        self.received[topic] = self.received.get(topic, 0) + 1
        if seq is None or (self.single_writer is not None and topic not in self.single_writer):
            return 0
        seq = int(seq)
        last = self._last.get(topic)
        lost = 0
        if last is None:
            counts = topic in self.from_start if isinstance(self.from_start, (set, frozenset)) else self.from_start
            lost = seq - 1 if counts and seq > 1 else 0
        elif seq <= last:
            self.restarts[topic] = self.restarts.get(topic, 0) + 1
        else:
            lost = seq - last - 1
        self._last[topic] = seq
        if lost and topic in self.latest_only:
            self.superseded[topic] = self.superseded.get(topic, 0) + lost
            return 0
        if lost:
            self.gaps[topic] = self.gaps.get(topic, 0) + lost
        return lost

    def total_gaps(self) -> int:
        return int(sum(self.gaps.values()))

    def report(self) -> dict:
        return {"received": dict(self.received), "gaps": dict(self.gaps), "restarts": dict(self.restarts),
                "superseded": dict(self.superseded),
                "total_gaps": self.total_gaps(), "messages": int(sum(self.received.values()))}
