"""Validation of the messages on the graph (sensor, state, command), ROS-free.

Every topic carries a ``sensor_msgs/JointState`` with ``name = ["segment_NN"]`` and
``header.stamp`` = t_k = k * dt_ns (integer nanoseconds), so the step index is exact:

=========  ===========================  =========================
kind       required arrays (length 1)   must be empty
=========  ===========================  =========================
sensor     position (m), velocity (m/s)  effort
state      position (m), velocity (m/s)  effort
command    effort (u, m/s^2)            position, velocity
=========  ===========================  =========================

A command with ``header.frame_id == READY_FRAME`` and all arrays empty is the start handshake:
the segment's subscriptions and publications have all matched.

The node adapters pass plain Python sequences and integers; this module raises
:class:`common.errors.MessageError` with a short ``reason`` the nodes count drops by. Stale and
far-future stamps are judged by the lockstep bookkeeping (:mod:`arm.lockstep`), which knows the
current step.
"""

from __future__ import annotations

import math
import numbers
import operator
from dataclasses import dataclass

from arm.names import parse_segment_label
from common.errors import MessageError, ParameterError

__all__ = ["Reading", "parse", "is_ready", "stamp_to_ns", "step_of", "stamp_of_step", "dt_ns_of_rate",
           "READY_FRAME", "ready_frame", "ready_digest", "parse_ready", "GID_KINDS",
           "RUN_PHASES", "run_state_text", "parse_run_state", "KINDS",
           "DROP_REASONS"]

READY_FRAME = "ready"
KINDS = ("sensor", "state", "command")
#: Every reason a message can be dropped for (malformed here, or by the lockstep bookkeeping).
DROP_REASONS = ("name", "length", "nonfinite", "stamp", "stale", "future", "duplicate")

_REQUIRED = {"sensor": ("position", "velocity"), "state": ("position", "velocity"), "command": ("effort",)}


@dataclass(frozen=True)
class Reading:
    """A validated message.

    Attributes
    ----------
    segment : int
        1-based segment index named in the message.
    step : int
        k such that the stamp is t_k = k dt.
    w : float or None
        Displacement, m (sensor, state).
    v : float or None
        Velocity, m/s (sensor, state).
    u : float or None
        Command, m/s^2 (command).
    """

    segment: int
    step: int
    w: float | None = None
    v: float | None = None
    u: float | None = None


def dt_ns_of_rate(rate_hz: float) -> int:
    """Control period in integer nanoseconds, ``round(1e9 / rate_hz)``."""
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ParameterError("control_rate_hz", rate_hz, "must be a finite number > 0 (Hz)")
    return int(round(1e9 / rate_hz))


def stamp_to_ns(sec: int, nanosec: int) -> int:
    """builtin_interfaces/Time as integer nanoseconds."""
    return int(sec) * 1_000_000_000 + int(nanosec)


def stamp_of_step(k: int, dt_ns: int) -> tuple:
    """(sec, nanosec) of t_k = k dt_ns."""
    return divmod(int(k) * int(dt_ns), 1_000_000_000)


def _show(x, limit: int = 40) -> str:
    """``repr(x)`` cut to ``limit`` characters: a message's content is quoted in drop notices, and a
    flood of megabyte-long names must not become megabyte-long log lines."""
    r = repr(x)
    return r if len(r) <= limit else f"{r[:limit]}... ({len(r)} characters)"


def step_of(stamp_ns: int, dt_ns: int) -> int:
    """Step index of a stamp; raises MessageError if the stamp is not an integer on the step grid."""
    # An integer type only (numpy's too): a float stamp would give a float step index, and None or
    # a string would fail in the comparison below with a TypeError.
    if isinstance(stamp_ns, bool):
        raise MessageError("stamp", f"{stamp_ns!r} is not an integer number of ns")
    try:
        stamp_ns = operator.index(stamp_ns)
    except TypeError:
        raise MessageError("stamp", f"{_show(stamp_ns)} is not an integer number of ns") from None
    if not -2**63 <= stamp_ns < 2**63:
        # A ROS time fits in int64 ns; the bound also keeps the message below printable (str() of
        # an int of more than 4300 digits raises ValueError).
        raise MessageError("stamp", f"a {stamp_ns.bit_length()}-bit stamp is outside the int64 range of a ROS time")
    if stamp_ns < 0:
        raise MessageError("stamp", f"{stamp_ns} ns is negative")
    k, r = divmod(stamp_ns, dt_ns)
    if r:
        raise MessageError("stamp", f"{stamp_ns} ns is not a multiple of dt = {dt_ns} ns")
    return k


def is_ready(kind: str, frame_id: str, position, velocity, effort) -> bool:
    """True for the start handshake (a command with frame_id ``ready`` or ``ready <gain digest>`` and
    empty arrays)."""
    # len(), not truthiness: a numpy array of two or more entries has no truth value.
    return (kind == "command" and (frame_id == READY_FRAME or str(frame_id).startswith(READY_FRAME + " "))
            and len(position) == 0 and len(velocity) == 0 and len(effort) == 0)


def ready_frame(digest: str = "", gids: dict | None = None) -> str:
    """The handshake's frame_id: ``ready``, then the gain digest ``sha256:<hex>`` and the segment's
    publisher GIDs ``state=<hex> command=<hex>`` when given (docs/GRAPH.md "Who may publish").

    Parameters
    ----------
    digest : str
        ``sha256:<hex>`` of K.npz, or '' for none.
    gids : dict, optional
        ``{"state": hex, "command": hex}``: the GIDs of the segment's own publishers; an empty
        value is left out.
    """
    parts = [READY_FRAME] + ([digest] if digest else [])
    for kind in GID_KINDS:
        gid = (gids or {}).get(kind, "")
        if gid:
            if not _is_hex(gid):
                raise ValueError(f"{kind} gid {_show(gid)} is not lowercase hex")
            parts.append(f"{kind}={gid}")
    return " ".join(parts)


#: The publishers a segment announces in its handshake.
GID_KINDS = ("state", "command")


def _is_hex(text: str) -> bool:
    return bool(text) and len(text) <= 64 and all(c in "0123456789abcdef" for c in text)


def parse_ready(frame_id: str) -> tuple:
    """``(digest, gids)`` of a handshake's frame_id (the one reader of the ready grammar).

    ``digest`` is the ``sha256:<hex>`` token ('' for none), ``gids`` maps ``state`` / ``command`` to
    the announced GID (only the kinds announced). A token that is neither is ignored (a newer
    sender's); ``ready`` and ``ready sha256:<hex>`` parse with no GIDs.
    """
    text = str(frame_id)
    if text != READY_FRAME and not text.startswith(READY_FRAME + " "):
        return "", {}
    digest, gids = "", {}
    for tok in text[len(READY_FRAME):].split(" "):
        key, eq, val = tok.partition("=")
        if eq and key in GID_KINDS and _is_hex(val):
            gids[key] = val
        elif not eq and tok and not digest:
            digest = tok
    return digest, gids


def ready_digest(frame_id: str) -> str:
    """The gain digest a handshake carries ('' for a plain ``ready``)."""
    return parse_ready(frame_id)[0]


def _value(field: str, x) -> float:
    """One array entry as a finite float, or MessageError ``nonfinite``."""
    # Real numbers only: float() would also accept the string "1.5" and True, and raises
    # TypeError (None) or OverflowError (an int beyond the double range) instead of a drop.
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise MessageError("nonfinite", f"{field} = {_show(x)} is not a number")
    try:
        v = float(x)
    except OverflowError:
        raise MessageError("nonfinite", f"{field} = {_show(x)} overflows a double") from None
    if not math.isfinite(v):
        raise MessageError("nonfinite", f"{field} = {v!r}")
    return v


_LABELS = {}     # (label, n) -> segment index: the labels parse_segment_label accepted


def _parse_fast(kind, names, position, velocity, effort, stamp_ns, n, dt_ns, expected):
    """:func:`parse` of a well-formed message (a label seen before, float entries, a stamp on the grid),
    or None: then the general path judges it (the same checks, in its order, with its errors)."""
    if type(stamp_ns) is not int or len(names) != 1:
        return None
    label = names[0]
    if type(label) is not str:
        return None
    seg = _LABELS.get((label, n))
    if seg is None or (expected is not None and seg != expected):
        return None
    if kind == "command":
        if len(effort) != 1 or len(position) or len(velocity):
            return None
        w = v = None
        u = effort[0]
        if type(u) is not float or not math.isfinite(u):
            return None
    elif kind == "sensor" or kind == "state":
        if len(position) != 1 or len(velocity) != 1 or len(effort):
            return None
        w, v, u = position[0], velocity[0], None
        if type(w) is not float or type(v) is not float or not math.isfinite(w) or not math.isfinite(v):
            return None
    else:
        return None
    if not 0 <= stamp_ns < 2**63:
        return None
    k, rem = divmod(stamp_ns, dt_ns)
    if rem:
        return None
    return Reading(seg, k, w, v, u)


def parse(kind: str, names, position, velocity, effort, stamp_ns: int, *, n: int, dt_ns: int,
          expected: int | None = None) -> Reading:
    """Validate one message of ``kind`` and return its content.

    Parameters
    ----------
    kind : {"sensor", "state", "command"}
    names, position, velocity, effort : sequences
        The JointState arrays.
    stamp_ns : int
        ``header.stamp`` in nanoseconds.
    n : int
        Number of segments (for the label check).
    dt_ns : int
        Control period, ns.
    expected : int, optional
        The segment the topic belongs to; a message naming another one is dropped.

    Raises
    ------
    MessageError
        ``reason`` in ``name``, ``length``, ``nonfinite``, ``stamp``.
    """
    r = _parse_fast(kind, names, position, velocity, effort, stamp_ns, n, dt_ns, expected)
    if r is not None:
        return r
    if kind not in _REQUIRED:
        raise ParameterError("kind", kind, f"must be one of {', '.join(KINDS)}")
    if len(names) != 1:
        raise MessageError("length", f"name has {len(names)} entries, expected 1")
    label = names[0]
    if not isinstance(label, str):
        # bytes.removeprefix(str) raises TypeError in the label parser; only a str can be a label.
        raise MessageError("name", f"{_show(label)} is not a string")
    try:
        seg = parse_segment_label(label, n)
    except ParameterError:
        raise MessageError("name", f"{_show(label)} is not a segment label of this {n}-segment arm") from None
    if len(_LABELS) < 4096:
        _LABELS[(label, n)] = seg
    if expected is not None and seg != expected:
        raise MessageError("name", f"{_show(label)} on the topic of segment {expected}")
    arrays = {"position": position, "velocity": velocity, "effort": effort}
    vals = {}
    for field, arr in arrays.items():
        if field in _REQUIRED[kind]:
            if len(arr) != 1:
                raise MessageError("length", f"{field} has {len(arr)} entries, expected 1")
            vals[field] = _value(field, arr[0])
        elif len(arr):
            raise MessageError("length", f"{field} has {len(arr)} entries, expected none on a {kind}")
    k = step_of(stamp_ns, dt_ns)
    return Reading(seg, k, vals.get("position"), vals.get("velocity"), vals.get("effort"))


#: The phases of ``/arm/run_state`` (std_msgs/String ``data``): ``starting``, ``running``,
#: ``finished at step K``, ``aborted: REASON``.
RUN_PHASES = ("starting", "running", "finished", "aborted")


def run_state_text(phase: str, step: int | None = None, reason: str = "") -> str:
    """The ``data`` of a run-state message."""
    if phase == "finished":
        return f"finished at step {int(step)}"
    if phase == "aborted":
        return f"aborted: {reason or 'unknown reason'}"
    if phase not in RUN_PHASES:
        raise ValueError(f"phase={phase!r}: must be one of {', '.join(RUN_PHASES)}")
    return phase


def parse_run_state(text: str) -> tuple:
    """``(phase, detail)`` of a run-state ``data``; phase None for anything malformed."""
    text = str(text)
    if text in ("starting", "running"):
        return text, ""
    if text.startswith("finished at step ") and text[17:].isdigit():
        return "finished", text[17:]
    if text.startswith("aborted: "):
        return "aborted", text[9:]
    return None, text[:80]
