"""What the recorder records and counts: its topics, received messages and gaps per topic (ROS-free).

:func:`recorded_topics` lists the topics of each ``record`` choice (docs/GRAPH.md "The
recorder"): ``aggregate`` (the default) the whole arm per step on ``/arm/joint_states`` and the
run's few other topics, ``all`` also every segment's sensor, state and command.

Gaps on ``/arm/joint_states`` come from its step stamps (:meth:`GapCounter.on_step`): message k
is stamped t_k = k dt, one per step, so a jump from step k to k + m means m - 1 steps never
arrived, and the run's final step (``finished at step K``) says how many should have followed
the last one received (:meth:`GapCounter.expect_last`). On the other topics:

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

from arm.names import (APPLIED_TOPIC, DIAGNOSTICS_TOPIC, JOINT_STATES_TOPIC, MARKER_TOPIC, NAMESPACE, ROSTER_TOPIC,
                       RUN_STATE_TOPIC, command_topic, sensor_topic, state_topic)

__all__ = ["GapCounter", "RECORD_CHOICES", "recorded_topics", "STEP_TOPIC"]

#: The recorder's ``record`` choices (spawner flag ``--record``).
RECORD_CHOICES = ("aggregate", "all")
#: The topic whose gaps are counted from its step stamps.
STEP_TOPIC = f"{NAMESPACE}/{JOINT_STATES_TOPIC}"


def recorded_topics(n: int, record: str = "aggregate") -> list:
    """The topics recorded for ``record``, as ``(topic, type name, qos kind, stamped)``.

    ``qos kind`` names the writers' profile (``joint_states``, ``clock``, ``marker``,
    ``diagnostics``, ``run_state``, ``roster``, ``step``); ``stamped``: the CDR starts with a
    Time (header stamp or the clock value), which is the message's log time.
    """
    if record not in RECORD_CHOICES:
        raise ValueError(f"record={record!r}: must be one of {', '.join(RECORD_CHOICES)}")
    js = "sensor_msgs/msg/JointState"
    topics = [(STEP_TOPIC, js, "joint_states", True),
              ("/clock", "rosgraph_msgs/msg/Clock", "clock", True),
              (f"{NAMESPACE}/{MARKER_TOPIC}", "visualization_msgs/msg/Marker", "marker", True),
              (DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray", "diagnostics", False),
              (f"{NAMESPACE}/{RUN_STATE_TOPIC}", "std_msgs/msg/String", "run_state", False),
              (f"{NAMESPACE}/{ROSTER_TOPIC}", "std_msgs/msg/String", "roster", False)]
    if record == "all":
        topics.append((f"{NAMESPACE}/{APPLIED_TOPIC}", js, "marker", True))
        for i in range(1, n + 1):
            topics += [(f"{NAMESPACE}/{t(i, n)}", js, "step", True) for t in (sensor_topic, state_topic, command_topic)]
    return topics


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
        return self._numbered(topic, int(seq))

    def _numbered(self, topic: str, seq: int) -> int:
        """The loss before sample number ``seq`` of ``topic`` (1, 2, 3, ... from its writer)."""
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

    def on_step(self, topic: str, step: int) -> int:
        """Record one sample of a topic with one message per step, by its step index (k = stamp //
        dt); returns the steps lost just before it. Step k is the (k + 1)-th sample. One writer
        by construction (the stamps number the steps), whatever ``single_writer`` says."""
        self.received[topic] = self.received.get(topic, 0) + 1
        return self._numbered(topic, int(step) + 1)

    def expect_last(self, topic: str, step: int) -> int:
        """The run ended at ``step``: the steps after the last one received up to it are lost (none
        if nothing at all was received and counting is not from the start). Returns them."""
        last = self._last.get(topic)
        if last is None:
            counts = topic in self.from_start if isinstance(self.from_start, (set, frozenset)) else self.from_start
            lost = int(step) + 1 if counts else 0
        else:
            lost = max(0, int(step) + 1 - last)
        if lost:
            self._last[topic] = int(step) + 1
            self.gaps[topic] = self.gaps.get(topic, 0) + lost
        return lost

    def total_gaps(self) -> int:
        return int(sum(self.gaps.values()))

    def report(self) -> dict:
        return {"received": dict(self.received), "gaps": dict(self.gaps), "restarts": dict(self.restarts),
                "superseded": dict(self.superseded),
                "total_gaps": self.total_gaps(), "messages": int(sum(self.received.values()))}
