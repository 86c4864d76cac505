"""The QoS of every topic of the graph, chosen on purpose (see the table in docs/GRAPH.md).

* sensor, state, command: RELIABLE + VOLATILE, KEEP_LAST 1000 (``STEP_DEPTH``). Lockstep waits for every message of a
  step, so a lost sample would stall the arm until a timeout: reliable delivery is required. Only
  the current step (plus one of look-ahead) is ever useful, so history is short and nothing is
  replayed to late joiners (volatile): a restarted segment must start from the next sensor, not
  from stale data. Writers publish only after they have matched their expected readers (the
  start handshake), which is what makes volatile safe at start-up.
* sensor, state, command in real time: RELIABLE + VOLATILE, KEEP_LAST 2 (``STEP_QOS_REALTIME``) --
  only the newest sample matters; a node that fell behind takes the newest state instead of working
  through a backlog. Still RELIABLE, so every reader that matches the lockstep writers matches.
  :func:`step_qos` picks the profile of a mode.
* /arm/joint_states: RELIABLE + VOLATILE, KEEP_LAST 1000 (``JOINT_STATES_QOS``) in both modes -- the
  record of every step: a reliable reader (the recorder) gets every sample, a deep writer history
  covers a recorder starved for a while, and no segment reads it, so a slow reader never holds up
  the loop (a keep-last writer overwrites, it does not block). A live viewer that only wants the
  newest sample reads it best effort.
* /clock: RELIABLE + VOLATILE, KEEP_LAST 1 -- only the newest time matters; reliable writers also
  serve rclpy's best-effort /clock subscription (use_sim_time).
* beam marker and applied commands: RELIABLE + TRANSIENT_LOCAL, KEEP_LAST 1 -- RViz or Foxglove
  started later still gets the current shape and the commands that made it (``MARKER_QOS``).
* /diagnostics: RELIABLE + VOLATILE, KEEP_LAST 10 -- the QoS of ROS 2's diagnostic_updater, so
  its aggregator, ``ros2 topic echo`` and Foxglove read it; every status is repeated every
  ``diagnostics_period_s``, so nothing needs replaying to a late reader.
* /arm/run_state: RELIABLE + TRANSIENT_LOCAL, KEEP_LAST 1 -- a host that joins late (or a
  respawned segment) learns at once whether the run is starting, running, finished or aborted;
  it is republished every ``run_state_period_s`` as the segments' sign of a live simulator host.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Writer history of the step topics. The segments need only the current step, but the
#: recorder may fall behind by a burst of steps on a loaded machine: with depths 10 and 100
#: samples were overwritten before it took them (BENCHMARKS.md, "Measurements behind the code").
#: 1000 samples cover such stalls; they cost memory only (about 0.1 MB per writer).
STEP_DEPTH = 1000

__all__ = ["STEP_DEPTH", "STEP_QOS", "STEP_QOS_REALTIME", "step_qos", "RECORDER_STEP_QOS",
           "CLOCK_QOS", "MARKER_QOS", "DIAGNOSTICS_QOS", "RUN_STATE_QOS",
           "STATUS_READER_QOS", "ROSTER_QOS", "JOINT_STATES_QOS", "JOINT_STATES_DEPTH"]

STEP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STEP_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: Real time: the newest sample matters (docs/GRAPH.md, QoS table).
STEP_QOS_REALTIME = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
#: The recorder's readers of the step topics in either mode: a deep reader history, since it may be
#: starved for a while and every sample it was sent must stay until it takes it.
RECORDER_STEP_QOS = STEP_QOS


def step_qos(mode: str) -> QoSProfile:
    """The QoS of the sensor, state and command topics in ``mode`` (``lockstep`` or ``realtime``)."""
    return STEP_QOS_REALTIME if mode == "realtime" else STEP_QOS


CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
MARKER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
RUN_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: The simulator's reader of /diagnostics: one history for all N writers, so deep enough that the
#: final statuses of every segment, arriving together at the end, overwrite none of each other.
STATUS_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
#: /arm/roster: like the run state, a segment that starts (or restarts) later still gets the current one.
ROSTER_QOS = RUN_STATE_QOS
#: /arm/joint_states, lockstep and real time alike (docs/GRAPH.md, QoS table).
#: About 10 s of steps at 100 Hz; memory only (~0.5 MB at N = 40).
JOINT_STATES_DEPTH = 1000
JOINT_STATES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=JOINT_STATES_DEPTH,
                              reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
