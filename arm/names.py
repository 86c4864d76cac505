"""Names on the graph and in the gain directory: the one home of the padding rule.

Segment i (1-based) of an N-segment arm is labelled ``segment_NN`` with NN
zero-padded to ``max(2, digits of N)``. Nodes live in the namespace ``/arm``;
topics are relative to it.
"""

from __future__ import annotations

from common.errors import ParameterError

__all__ = ["NAMESPACE", "SIMULATOR_NODE", "pad_width", "segment_label", "segment_node_fqn",
           "sensor_topic", "state_topic", "command_topic", "gain_file_name", "MARKER_TOPIC",
           "RESET_SERVICE", "KICK_SERVICE", "parse_segment_label", "BRIDGE_NODE", "SCENE_TOPIC",
           "STATUS_TOPIC", "DIAGNOSTICS_TOPIC", "parse_segment_list", "RUN_STATE_TOPIC", "RECORDER_NODE",
           "APPLIED_TOPIC", "ROSTER_TOPIC", "JOINT_STATES_TOPIC"]

NAMESPACE = "/arm"
SIMULATOR_NODE = "beam_simulator"
MARKER_TOPIC = "beam_marker"          # relative: /arm/beam_marker
APPLIED_TOPIC = "applied_commands"   # relative: /arm/applied_commands (with the marker: u applied per segment)
JOINT_STATES_TOPIC = "joint_states"  # relative: /arm/joint_states (every step: the whole arm, the run's record)
RECORDER_NODE = "recorder"               # /arm/recorder
RUN_STATE_TOPIC = "run_state"           # relative: /arm/run_state (simulator -> every host)
ROSTER_TOPIC = "roster"                 # relative: /arm/roster (simulator -> segments: who may publish)
DIAGNOSTICS_TOPIC = "/diagnostics"     # absolute, as ROS 2's diagnostic tools expect
RESET_SERVICE = "beam_simulator/reset"  # std_srvs/Trigger, relative: /arm/beam_simulator/reset
KICK_SERVICE = "beam_simulator/kick"    # std_srvs/Trigger
BRIDGE_NODE = "foxglove_bridge"          # /arm/foxglove_bridge: the live view (docs/GRAPH.md)
SCENE_TOPIC = "/arm/scene"               # foxglove.SceneUpdate (JSON), a Foxglove channel only
STATUS_TOPIC = "/arm/status"             # softarm.Status (JSON), a Foxglove channel only


def _check(i: int, n: int):
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError("n_segments", n, "must be an integer >= 1")
    if isinstance(i, bool) or not isinstance(i, int) or not 1 <= i <= n:
        raise ParameterError("segment_index", i, f"must be an integer in [1, {n}]")


def pad_width(n: int) -> int:
    """Digits used for segment numbers of an n-segment arm: ``max(2, len(str(n)))``."""
    return max(2, len(str(int(n))))


def segment_label(i: int, n: int) -> str:
    """``segment_NN``: the node name, the topic prefix and the gain file stem."""
    _check(i, n)
    return f"segment_{i:0{pad_width(n)}d}"


def parse_segment_label(label: str, n: int) -> int:
    """Inverse of :func:`segment_label`; raises ParameterError when the label is not canonical for n."""
    try:
        i = int(label.removeprefix("segment_"))
    except (ValueError, AttributeError):
        raise ParameterError("segment", label, "not a segment label") from None
    if not label.startswith("segment_") or segment_label(i, n) != label:
        raise ParameterError("segment", label, f"not a canonical segment label for N={n}")
    return i


def segment_node_fqn(i: int, n: int) -> str:
    """Fully qualified node name, e.g. ``/arm/segment_07``: the key in the gain YAML."""
    return f"{NAMESPACE}/{segment_label(i, n)}"


def sensor_topic(i: int, n: int) -> str:
    """Relative topic of segment i's local sensor (simulator -> segment)."""
    return f"{segment_label(i, n)}/sensor"


def state_topic(i: int, n: int) -> str:
    """Relative topic of segment i's state (segment -> neighbours)."""
    return f"{segment_label(i, n)}/state"


def command_topic(i: int, n: int) -> str:
    """Relative topic of segment i's command u_i (segment -> simulator)."""
    return f"{segment_label(i, n)}/command"


def gain_file_name(i: int, n: int) -> str:
    """``segment_NN.yaml``."""
    return f"{segment_label(i, n)}.yaml"


def parse_segment_list(text) -> list:
    """The segment list grammar: ``3``, ``1-40`` or ``1,3,6-8`` -> sorted 1-based indices.

    Shared by ``segment_node --segments`` and the deployment plan's ``segments`` key.

    Raises
    ------
    ValueError
        One line naming the text, for anything else (empty parts, downward ranges, 0).
    """
    if not isinstance(text, (str, int)) or isinstance(text, bool):
        raise ValueError(f"{text!r}: expected N, A-B or a comma list of them (e.g. 1,3,6-8)")
    text = str(text)
    out = set()
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        if not (a.isascii() and a.isdigit()) or (sep and not (b.isascii() and b.isdigit())) or len(a) > 6 or len(b) > 6:
            raise ValueError(f"{text!r}: expected N, A-B or a comma list of them (e.g. 1,3,6-8)")
        lo, hi = int(a), int(b or a)
        if lo < 1 or hi < lo:
            raise ValueError(f"{text!r}: ranges run upwards from 1 (got {part.strip()!r})")
        out.update(range(lo, hi + 1))
    return sorted(out)
