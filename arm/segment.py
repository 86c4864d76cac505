"""The protocol of one segment, ROS-free: message in, what to publish and what to report out.

:class:`SegmentCore` joins the pieces a segment node needs between its subscriptions and its
publishers -- message validation (:mod:`arm.messages`), the lockstep buffers
(:class:`arm.lockstep.SegmentSteps`), the control law (:class:`arm.control_law.SegmentLaw`) and
the counters written at exit -- so the node only converts messages and publishes. Every method
returns what the node has to publish (or None) plus a tuple of :class:`Notice` to log; the node
passes notices through a :class:`Throttle` so a flood of bad input cannot flood the log.

Times are seconds on a monotonic wall clock (timeouts), stamps integer nanoseconds of sim time.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import NamedTuple

from arm.control_law import SegmentLaw
from arm.lockstep import SegmentSteps
from arm.messages import parse
from sim.errors import MessageError

__all__ = ["SegmentCore", "Notice", "Throttle", "StateOut", "CommandOut"]


class Notice(NamedTuple):
    """Something worth a warning: ``kind`` groups notices for throttling, ``text`` is the line."""

    kind: str
    text: str


class StateOut(NamedTuple):
    """The segment's state for ``step`` to publish: displacement ``w`` (m), velocity ``v`` (m/s)."""

    step: int
    w: float
    v: float


class CommandOut(NamedTuple):
    """The command for ``step`` to publish: ``u`` in m/s^2 (after saturation)."""

    step: int
    u: float


class Throttle:
    """At most one report per kind every ``interval_s`` seconds.

    Parameters
    ----------
    interval_s : float
        Minimum interval between two reports of one kind, s (0: every report).
    """

    def __init__(self, interval_s: float):
        self.interval_s = float(interval_s)
        self._last = {}

    def allow(self, kind: str, now: float) -> bool:
        """True if a report of ``kind`` at monotonic time ``now`` (s) may go out (and records it)."""
        if now - self._last.get(kind, -math.inf) >= self.interval_s:
            self._last[kind] = now
            return True
        return False


class SegmentCore:
    """Segment i's side of the lockstep protocol.

    Parameters
    ----------
    law : SegmentLaw
        Row i of K with the actuator limit; gives i, N and the neighbours.
    dt_ns : int
        Control period, ns (the step grid of every stamp).
    """

    def __init__(self, law: SegmentLaw, dt_ns: int):
        self.law = law
        self.index, self.n = law.index, law.n
        self.dt_ns = int(dt_ns)
        self.steps = SegmentSteps(law.neighbours())
        self.malformed = Counter()   # reason -> count
        self.saturated = 0
        self.commands = 0
        self.max_abs_u = 0.0
        self.terms_dropped = 0

    def _malformed(self, where: str, e: MessageError) -> Notice:
        self.malformed[e.reason] += 1
        return Notice("malformed", f"dropped malformed message on {where}: {e.detail} "
                                   f"(malformed so far: {dict(self.malformed)})")

    def on_sensor(self, names, position, velocity, effort, stamp_ns: int, now: float):
        """Own sensor message (JointState arrays and stamp in ns) received at ``now`` (s).

        Returns
        -------
        (StateOut or None, tuple of Notice)
            The state to publish when the message starts a new step.
        """
        try:
            r = parse("sensor", names, position, velocity, effort, stamp_ns, n=self.n, dt_ns=self.dt_ns,
                      expected=self.index)
        except MessageError as e:
            return None, (self._malformed("sensor", e),)
        if not self.steps.on_sensor(r.step, r.w, r.v, now):
            return None, (Notice("order", f"dropped sensor for step {r.step} (current {self.steps.current})"),)
        return StateOut(r.step, r.w, r.v), ()

    def on_neighbour(self, j: int, names, position, velocity, effort, stamp_ns: int):
        """Neighbour j's state message; returns the notices (one if it was dropped, else none)."""
        try:
            r = parse("state", names, position, velocity, effort, stamp_ns, n=self.n, dt_ns=self.dt_ns,
                      expected=j)
        except MessageError as e:
            return (self._malformed(f"segment {j} state", e),)
        if not self.steps.on_neighbour(j, r.step, r.w, r.v):
            return (Notice("order", f"dropped state of segment {j} for step {r.step} (current {self.steps.current})"),)
        return ()

    def try_command(self):
        """The command for the current step if all its inputs are in (then the step is done).

        Returns
        -------
        (CommandOut or None, tuple of Notice)
            A notice reports saturation.
        """
        st = self.steps
        if not st.ready():
            return None, ()
        (w, v), nb = st.inputs()
        i = self.index
        c = self.law.command(w, v, nb.get(i - 1), nb.get(i + 1))
        st.complete()
        self.commands += 1
        self.max_abs_u = max(self.max_abs_u, abs(c.u))
        if c.dropped:
            self.terms_dropped += 1
        notes = ()
        if c.saturated:
            self.saturated += 1
            notes = (Notice("saturated", f"|u| = {abs(c.u_raw):.3g} m/s^2 > u_max = {self.law.u_max:g}: saturated "
                                       f"({self.saturated} steps so far)"),)
        return CommandOut(st.current, c.u), notes

    def timeout_due(self, now: float, timeout: float) -> bool:
        """A neighbour timeout of ``timeout`` s would fire at ``now`` (before queued messages are read)."""
        st = self.steps
        return (st.current is not None and not st.done and now - st.sensor_time >= timeout
                and bool(st.waiting_for()))

    def expire(self, now: float, timeout: float):
        """Drop the terms of neighbours silent ``timeout`` s into the step.

        Returns
        -------
        (CommandOut or None, tuple of Notice)
            The command, if the remaining inputs complete the step; the first notice names the silent
            neighbours.
        """
        late = self.steps.expire(now, timeout)
        if not late:
            return None, ()
        note = Notice("silent", f"neighbour(s) {list(late)} silent for > {timeout} s at step "
                                f"{self.steps.current}: dropping their terms until they speak again")
        out, more = self.try_command()
        return out, (note,) + more

    def stats(self) -> dict:
        """The counters (JSON-ready), as written to the node's stats file."""
        st = self.steps
        return {
            "segment": self.index, "n": self.n, "commands": self.commands,
            "last_step": st.current, "saturated": self.saturated, "max_abs_u": self.max_abs_u,
            "malformed": dict(self.malformed), "dropped": dict(st.drops),
            "neighbour_deaths": {str(k): v for k, v in st.deaths.items()},
            "neighbour_revivals": {str(k): v for k, v in st.revivals.items()},
            "steps_with_dropped_terms": self.terms_dropped,
        }
