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
from arm.degraded import mode_kind, row_band_in_force
from arm.lockstep import SegmentSteps
from arm.messages import parse
from arm.names import NAMESPACE, sensor_topic, state_topic
from arm.rogue import RogueWatch, parse_roster
from common.errors import MessageError, ParameterError

__all__ = ["SegmentCore", "Notice", "Throttle", "StateOut", "CommandOut", "RESULT_KEYS", "result_of_stats",
           "result_of_status", "rogue_notices"]

#: A segment's results as ``summary.json`` ``segment_results`` holds them (one entry per segment).
RESULT_KEYS = ("commands", "saturated", "malformed", "dropped", "mode", "switches", "lost_neighbours")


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
    """The command for ``step`` to publish: ``u`` in m/s^2 (after saturation), computed with the
    row ``mode`` (``arm.degraded.ROW_KINDS``: ``nominal`` or a fallback row)."""

    step: int
    u: float
    mode: str = "nominal"


def rogue_notices(new, left, effects: dict) -> list:
    """One notice (kind ``rogue``, never throttled) per rogue found or gone; ``effects`` maps an
    action to the words that say what it does."""
    notes = []
    for r in new:
        t = "?" if r.first_seen_s is None else f"{r.first_seen_s:.2f}"
        notes.append(Notice("rogue", f"rogue publisher on {r.topic}: gid {r.gid}, node {r.node} (on the graph "
                                     f"since sim time {t} s; {effects.get(r.action, 'logged only')})"))
    for r in left:
        t = "?" if r.left_s is None else f"{r.left_s:.2f}"
        notes.append(Notice("rogue", f"rogue publisher on {r.topic} (gid {r.gid}) has left at sim time {t} s"
                                     + ("" if r.action == "logged" else ": the topic is used again")))
    return notes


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
    """Segment i's side of the lockstep protocol, with its reconfiguration.

    A neighbour whose timeout fires is *lost*: the segment switches to the matching fallback row
    (``arm.degraded.row_band_in_force``), and back to its nominal row only after the neighbour's
    state has been on time for ``recover_steps`` consecutive steps, so that one late message in
    real time does not flip the row every step. Without fallback rows, or with
    ``reconfigure=False``, the lost neighbour's terms are dropped from the nominal row while it
    is silent and used again as soon as it speaks (the behaviour of a format-1 set).

    Parameters
    ----------
    law : SegmentLaw
        Row i of K with the actuator limit; gives i, N and the neighbours.
    dt_ns : int
        Control period, ns (the step grid of every stamp).
    bands : dict, optional
        ``SegmentGains.bands()``: ``"nominal"`` and the fallback kinds -> (k_w, k_v).
    reconfigure : bool
        Switch to the fallback rows (True) or only drop the lost terms (False).
    recover_steps : int
        On-time steps of a lost neighbour before the nominal row is used again (>= 1).
    on_rogue : {"fault", "log"}
        A rogue publisher on the own sensor topic (stop commanding) or a neighbour's state topic
        (that neighbour is lost) is acted on, or only logged (docs/GRAPH.md "Who may publish").
    """

    def __init__(self, law: SegmentLaw, dt_ns: int, *, bands: dict | None = None, reconfigure: bool = True,
                 recover_steps: int = 3, on_rogue: str = "fault", realtime: bool = False,
                 neighbour_deadline_periods: float = 0.6):
        self.law = law
        self.index, self.n = law.index, law.n
        self.dt_ns = int(dt_ns)
        self.steps = SegmentSteps(law.neighbours())
        self.malformed = Counter()   # reason -> count
        self.saturated = 0
        self.commands = 0
        self.max_abs_u = 0.0
        self.terms_dropped = 0
        self.bands = dict(bands) if bands else {"nominal": (law.k_w, law.k_v)}
        self.has_fallback = len(self.bands) > 1
        self.reconfigure = bool(reconfigure) and self.has_fallback
        if int(recover_steps) < 1:
            raise ParameterError("recover_steps", recover_steps, "must be an integer >= 1")
        self.recover_steps = int(recover_steps)
        self.lost = {j: False for j in law.neighbours()}
        self.streak = {j: 0 for j in law.neighbours()}
        self.mode = "nominal"
        self.switches = 0
        self.mode_steps = Counter()  # kind -> commands computed with it
        self._laws = {"nominal": law}
        n = self.n
        self._watched = {f"{NAMESPACE}/{sensor_topic(self.index, n)}": None,
                         **{f"{NAMESPACE}/{state_topic(j, n)}": j for j in law.neighbours()}}
        self.rogue_watch = RogueWatch(self._watched, on_rogue)
        self.blocked = set()         # neighbours whose state topic has a rogue on it (fault)
        self.sensor_blocked = False  # the own sensor topic has a rogue on it (fault): no commands
        self.rogue_dropped = 0       # states ignored while a rogue was on their topic
        self.rogue_skipped = 0       # steps without a command because of a rogue on the sensor topic
        # Real time (docs/GRAPH.md, "late is not dead"): the neighbour deadline is relative to
        # the own sensor's arrival; a late neighbour's newest state is used, it is not lost.
        self.realtime = bool(realtime)
        if not 0.0 < float(neighbour_deadline_periods) <= 1.0:
            raise ParameterError("neighbour_deadline_periods", neighbour_deadline_periods, "must be in (0, 1]")
        self.deadline_s = float(neighbour_deadline_periods) * self.dt_ns / 1e9
        self.late_neighbour_steps = 0   # commands sent at the deadline with a neighbour's state not in
        self._late = ()

    def _malformed(self, where: str, e: MessageError) -> Notice:
        self.malformed[e.reason] += 1
        return Notice("malformed", f"dropped malformed message on {where}: {e.detail} "
                                   f"(malformed so far: {dict(self.malformed)})")

    def undecodable(self, where: str, error) -> Notice:
        """A payload on ``where`` (the sensor or a neighbour's state topic) that does not decode as a
        JointState: counted as malformed (reason ``decode``, as the simulator counts one), never fatal."""
        self.malformed["decode"] += 1
        return Notice("malformed", f"undecodable message on {where}: {str(error)[:80]} "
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

    def on_neighbour(self, j: int, names, position, velocity, effort, stamp_ns: int, now: float | None = None):
        """Neighbour j's state message (received at ``now``, s); returns the notices (one if it was
        dropped, else none)."""
        try:
            r = parse("state", names, position, velocity, effort, stamp_ns, n=self.n, dt_ns=self.dt_ns,
                      expected=j)
        except MessageError as e:
            return (self._malformed(f"segment {j} state", e),)
        if j in self.blocked:
            self.rogue_dropped += 1
            return ()
        if not self.steps.on_neighbour(j, r.step, r.w, r.v, now):
            if self.realtime and r.step == self.steps.current:
                return ()       # in after the deadline: late, used as the held state of the next step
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
        if self.sensor_blocked:
            # A stranger writes on our sensor topic: any reading may be its, so no command at all
            # (the simulator applies zero once its timeout has passed).
            st.complete()
            self.rogue_skipped += 1
            return None, ()
        (w, v), nb = st.inputs()
        return self._command(w, v, nb)

    def _command(self, w, v, nb):
        st = self.steps
        i = self.index
        notes = list(self._update_mode(nb))
        law = self._law(self.mode)
        left = nb.get(i - 1) if not self.lost.get(i - 1, False) else None
        right = nb.get(i + 1) if not self.lost.get(i + 1, False) else None
        c = law.command(w, v, left, right)
        st.complete()
        self.commands += 1
        self.mode_steps[self.mode] += 1
        self.max_abs_u = max(self.max_abs_u, abs(c.u))
        if c.dropped or self.mode != "nominal":   # the nominal row could not be applied in full
            self.terms_dropped += 1
        if c.saturated:
            self.saturated += 1
            notes.append(Notice("saturated", f"|u| = {abs(c.u_raw):.3g} m/s^2 > u_max = {self.law.u_max:g}: "
                                             f"saturated ({self.saturated} steps so far)"))
        return CommandOut(st.current, c.u, self.mode), tuple(notes)

    # -- real time ----------------------------------------------------------------------------
    def deadline(self):
        """Real time: wall time (s) by which the current step's command goes out, or None."""
        st = self.steps
        if not self.realtime or st.current is None or st.done:
            return None
        return st.sensor_time + self.deadline_s

    def at_deadline(self, now: float):
        """Real time: the deadline has passed; the command goes out with the late neighbours' newest
        states (their terms stay in the nominal row: one sample late is the certified ``delay``).

        Returns
        -------
        (CommandOut or None, tuple of Notice)
        """
        d = self.deadline()
        if d is None or now < d:
            return None, ()
        st = self.steps
        late = st.waiting_for()
        if not late:
            return self.try_command()
        if self.sensor_blocked:
            return self.try_command()
        (w, v), nb = st.inputs()
        for j in late:
            nb[j] = st.held(j)
        self.late_neighbour_steps += 1
        self._late = late
        try:
            out, notes = self._command(w, v, nb)
        finally:
            self._late = ()
        return out, (Notice("late_neighbour", f"step {st.current}: state of neighbour(s) {list(late)} not in "
                                               f"{self.deadline_s * 1e3:.1f} ms after the own sensor: their newest "
                                               f"one used ({self.late_neighbour_steps} steps so far)"),) + notes

    def check_silence(self, now: float, timeout: float, gone=()):
        """Real time: a neighbour is lost only when its writer left the graph (``gone``: lease expired)
        or nothing came from it for ``timeout`` s; then the fallback row (a mode switch).

        Returns
        -------
        (CommandOut or None, tuple of Notice)
        """
        st = self.steps
        if not self.realtime or st.current is None:
            return None, ()
        lost = tuple(j for j in st.neighbours if j not in st.dead and j not in self.blocked
                     and (j in gone or st.silent(j, now, timeout)))
        if not lost:
            return None, ()
        for j in lost:
            st.declare_dead(j)
        what = "switching to the fallback row" if self.reconfigure else "dropping their terms until they speak again"
        note = Notice("silent", f"neighbour(s) {list(lost)} silent for {timeout} s or gone from the graph at step "
                                f"{st.current}: {what}")
        switch = self._lose(lost)
        out, more = self.try_command()
        return out, (note,) + switch + more

    # -- reconfiguration ----------------------------------------------------------------------
    def _law(self, kind: str) -> SegmentLaw:
        law = self._laws.get(kind)
        if law is None:
            bands = self.bands if self.reconfigure else {"nominal": self.bands["nominal"]}
            k_w, k_v = row_band_in_force(bands, kind not in ("left_lost", "both_lost"),
                                         kind not in ("right_lost", "both_lost"))
            law = self._laws[kind] = SegmentLaw(k_w, k_v, self.index, self.n, self.law.u_max)
        return law

    def _set_mode(self, why: str) -> tuple:
        i = self.index
        kind = mode_kind(not self.lost.get(i - 1, False), not self.lost.get(i + 1, False))
        if kind == self.mode:
            return ()
        old, self.mode = self.mode, kind
        self.switches += 1
        what = ("fallback row " + kind if self.reconfigure else
                "nominal row without the lost terms" if kind != "nominal" else "nominal row")
        return (Notice("mode", f"segment {i}: {why}: {old} -> {kind} ({what}; {self.switches} switches so far)"),)

    def _update_mode(self, nb: dict) -> tuple:
        """Before a command: count on-time neighbours; a lost one returns after ``recover_steps``."""
        back = []
        for j, data in nb.items():
            if j in self._late:
                self.streak[j] = 0       # late: not on time, not lost either
                continue
            if data is None:
                self.streak[j] = 0
                if not self.reconfigure:
                    self.lost[j] = True
                continue
            self.streak[j] += 1
            if self.lost[j] and (not self.reconfigure or self.streak[j] >= self.recover_steps):
                self.lost[j] = False
                back.append(j)
        if not back:
            return self._set_mode("neighbour lost") if not self.reconfigure else ()
        return self._set_mode(f"neighbour(s) {back} on time for {self.recover_steps if self.reconfigure else 1} "
                              "step(s)")

    def _lose(self, late) -> tuple:
        for j in late:
            self.lost[j] = True
            self.streak[j] = 0
        return self._set_mode(f"neighbour(s) {list(late)} lost")

    # -- who may publish ----------------------------------------------------------------------
    def watched_topics(self) -> list:
        """Topics whose publishers the node lists at each look (own sensor, neighbours' states)."""
        return list(self._watched)

    def on_roster(self, text) -> tuple:
        """A ``/arm/roster`` message; returns notices (one for a malformed roster, which is ignored)."""
        try:
            allowed, retired = parse_roster(text)
        except ValueError as e:
            return (Notice("roster", f"ignored roster: {e}"),)
        self.rogue_watch.set_roster(allowed, retired)
        return ()

    def on_graph(self, listings: dict, now: float) -> tuple:
        """A look at the graph (topic -> [(gid, node)]); returns notices. A rogue on a neighbour's
        state topic makes it lost; on the own sensor topic the segment stops commanding (``fault``)."""
        sim_s = None if self.steps.current is None else self.steps.current * self.dt_ns / 1e9
        new, left = self.rogue_watch.observe(listings, now, sim_s)
        if not new and not left:
            return ()
        faulted = self.rogue_watch.faulted_topics()
        notes = rogue_notices(new, left, {"neighbour_lost": "that neighbour is treated as lost",
                                          "stopped_commanding": "this segment stops commanding"})
        for topic, j in self._watched.items():
            if j is None:
                self.sensor_blocked = topic in faulted
            elif topic in faulted and j not in self.blocked:
                self.blocked.add(j)
                self.steps.silence(j)
                notes.extend(self._lose((j,)))
            elif topic not in faulted and j in self.blocked:
                # Trusted again: it is waited for once it has caught up, and the nominal row comes
                # back after recover_steps on-time steps, as for any lost neighbour.
                self.blocked.discard(j)
        return tuple(notes)

    def timeout_due(self, now: float, timeout: float) -> bool:
        """A neighbour timeout of ``timeout`` s would fire at ``now`` (before queued messages are read)."""
        return bool(self.steps.overdue(now, timeout))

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
        what = ("switching to the fallback row" if self.reconfigure else
                "dropping their terms until they speak again")
        note = Notice("silent", f"neighbour(s) {list(late)} silent for > {timeout} s at step "
                                f"{self.steps.current}: {what}")
        switch = self._lose(late)
        out, more = self.try_command()
        return out, (note,) + switch + more

    def diagnostic(self) -> tuple:
        """The segment's status for ``/diagnostics``: ``(level, message, values)``.

        ``level`` is 0 (OK: nominal row) or 1 (WARN: a neighbour is lost); ``values`` a list of
        (key, str) pairs: the mode, switches and counters (diagnostic_msgs/KeyValue).
        """
        lost = [j for j, v in self.lost.items() if v]
        rogue_on = sorted(self.rogue_watch.active_topics())
        if rogue_on:
            level, msg = 1, f"rogue publisher on {', '.join(rogue_on)}"
        elif not lost:
            level, msg = 0, "nominal row"
        elif self.reconfigure:
            level, msg = 1, f"neighbour(s) {lost} lost: fallback row {self.mode}"
        else:
            level, msg = 1, f"neighbour(s) {lost} lost: their terms dropped"
        st = self.steps
        values = [("mode", self.mode), ("switches", str(self.switches)),
                  ("lost_neighbours", ",".join(map(str, lost))),
                  ("fallback_rows", str(self.has_fallback).lower()), ("reconfigure", str(self.reconfigure).lower()),
                  ("last_step", "" if st.current is None else str(st.current)), ("commands", str(self.commands)),
                  ("saturated", str(self.saturated)), ("malformed", str(sum(self.malformed.values()))),
                  ("dropped", str(sum(st.drops.values()))), ("rogues", str(len(self.rogue_watch.rogues)))]
        return level, msg, values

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
            "mode": self.mode, "switches": self.switches, "mode_steps": dict(self.mode_steps),
            "fallback_rows": self.has_fallback, "reconfigure": self.reconfigure,
            "lost_neighbours": sorted(j for j, v in self.lost.items() if v),
            "rogues": self.rogue_watch.records(), "rogue_dropped": self.rogue_dropped,
            "rogue_skipped_steps": self.rogue_skipped, "late_neighbour_steps": self.late_neighbour_steps,
        }


def result_of_stats(stats: dict) -> dict:
    """A segment's results (:data:`RESULT_KEYS`) from its stats file (:meth:`SegmentCore.stats`).

    ``malformed`` and ``dropped`` are totals over their reasons, as its ``/diagnostics`` status
    carries them; ``lost_neighbours`` is None in a stats file written before it had that key.
    """
    def total(v):
        return int(sum(v.values())) if isinstance(v, dict) else int(v or 0)
    lost = stats.get("lost_neighbours")
    return {"commands": int(stats.get("commands", 0)), "saturated": int(stats.get("saturated", 0)),
            "malformed": total(stats.get("malformed", {})), "dropped": total(stats.get("dropped", {})),
            "mode": str(stats.get("mode", "nominal")), "switches": int(stats.get("switches", 0)),
            "lost_neighbours": None if lost is None else [int(j) for j in lost]}


def result_of_status(values: dict) -> dict:
    """A segment's results (:data:`RESULT_KEYS`) from the ``values`` of its ``/diagnostics`` status.

    ``values`` maps key -> string (diagnostic_msgs/KeyValue, :meth:`SegmentCore.diagnostic`). A
    value that is missing or not a number is None: a status is data from the network.
    """
    def integer(k):
        try:
            return int(values[k])
        except (KeyError, TypeError, ValueError):
            return None
    lost = values.get("lost_neighbours")
    try:
        lost = [int(j) for j in str(lost).split(",") if j.strip()] if lost is not None else None
    except ValueError:
        lost = None
    mode = values.get("mode")
    return {"commands": integer("commands"), "saturated": integer("saturated"), "malformed": integer("malformed"),
            "dropped": integer("dropped"), "mode": str(mode)[:40] if mode is not None else None,
            "switches": integer("switches"), "lost_neighbours": lost}
