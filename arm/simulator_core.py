"""The simulator's side of the protocol, ROS-free: commands in, steps and notices out.

:class:`SimulatorCore` joins what the beam simulator node needs between its subscriptions and
its publishers -- command validation (:mod:`arm.messages`), the collection of the N commands
(:class:`arm.lockstep.CommandSteps`), the beam itself (:class:`sim.stepper.BeamStepper` around
the plant the node builds with ``sim.plant.make_plant``), the timeouts, the reset/kick events, the
divergence bound and the end of the run -- so the node only converts messages and publishes.
Methods return :class:`arm.segment.Notice` tuples to log through one
:class:`arm.segment.Throttle`, as the segment's core does.

Times are seconds on a monotonic wall clock (timeouts), stamps integer nanoseconds of sim time.
numpy only.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from arm.degraded import MODE_FRAMES, ROW_CODES
from arm.lockstep import CommandSteps
from arm.messages import is_ready, parse, parse_ready
from arm.names import NAMESPACE, command_topic, state_topic
from arm.rogue import Roster, RogueWatch
from arm.segment import Notice, rogue_notices
from common.errors import MessageError, ParameterError
from sim.stepper import BeamStepper, MatrixPlant

__all__ = ["SimulatorCore", "MODES", "Advance"]

MODES = ("lockstep", "realtime")
_FRAME_CODES = {frame: ROW_CODES[kind] for kind, frame in MODE_FRAMES.items()}


class Advance:
    """What :meth:`SimulatorCore.advance` did: ``events`` applied, ``notes`` to log, and whether
    the run is over (``finished``: the duration was reached; ``diverged``: the bound was crossed)."""

    __slots__ = ("events", "notes", "finished", "diverged")

    def __init__(self, events, notes, finished, diverged):
        self.events, self.notes, self.finished, self.diverged = events, notes, finished, diverged


class SimulatorCore:
    """The beam, the N commands of each step and the run's bookkeeping.

    Parameters
    ----------
    plant : a plant of the protocol in :mod:`sim.stepper`, or ndarray Ad (2N, 2N)
        The simulated arm (``sim.plant.make_plant``: linear or Cosserat rod); or the ZOH
        matrices ``Ad, Bd`` of one control period and ``x0`` (the linear beam as matrices).
    Bd, x0 : ndarray, shapes (2N, N), (2N,), optional
        With ``plant`` = Ad only.
    dt_ns : int
        Control period, ns.
    mode : {"lockstep", "realtime"}
    timeout : float
        Command timeout, s: past it a silent segment gets zero and is declared dead.
    total_steps : int or None
        Steps to run (None: until stopped).
    kick_segment : int
        1-based segment of the kick event.
    kick_amplitude : float
        Velocity the kick adds, m/s.
    w_max : float
        Divergence bound on every |w_i|, m.
    gain_digest : str
        ``sha256:<hex>`` of the run's K.npz: a handshake carrying another digest is refused
        (``refused``: segment -> the digest it carried); '' checks nothing.
    on_rogue : {"fault", "log"}
        A rogue publisher on a command topic: ignore that topic while it is there (the segment
        gets zero), or only log it (docs/GRAPH.md "Who may publish").
    actuator_period : float
        Real time: the actuators' sampling period h, s, in (0, dt]. A command that arrives
        ``a`` s after the tick of its step takes over at the first actuator sample after it,
        ``s = min(dt, (floor(a / h) + 1) h)`` into the period (the previous command is held
        until then; docs/GRAPH.md "Real time"). The plant's switch table is built for it
        (``prepare_switch_grid``, the linear plant). Unused in lockstep.
    """

    def __init__(self, plant, Bd=None, x0=None, *, dt_ns: int, mode: str, timeout: float, total_steps: int | None,
                 kick_segment: int, kick_amplitude: float, w_max: float, gain_digest: str = "",
                 on_rogue: str = "fault", actuator_period: float = 1e-4):
        if mode not in MODES:
            raise ParameterError("mode", mode, f"must be one of {', '.join(MODES)}")
        if not timeout > 0:
            raise ParameterError("command_timeout_s", timeout, "must be > 0 (s)")
        self.beam = BeamStepper(plant, Bd, x0, kick_segment, kick_amplitude, w_max=w_max)
        self.n = self.beam.n
        self.dt_ns = int(dt_ns)
        self.mode = mode
        self.timeout = float(timeout)
        self.total_steps = total_steps
        self.command_steps = CommandSteps(self.n)
        self.malformed = Counter()
        self.pending_revive = set()
        self.started = False
        self.gain_digest = str(gain_digest)
        self.refused = {}
        self._mode = {}                  # i -> row code of the command kept for the current step
        self.rec_rows = []               # per step: the N row codes (arm.degraded.ROW_CODES)
        n = self.n
        self._cmd_topics = {f"{NAMESPACE}/{command_topic(i, n)}": i for i in range(1, n + 1)}
        self.roster = Roster(n)
        self.roster_changed = False      # the roster differs from the one last published
        self.watch = RogueWatch(self._cmd_topics, on_rogue)
        self.rogue_dropped = 0           # commands ignored while a rogue was on their topic
        self.rec_overrun = []            # per step: stepped by the real-time overrun policy (no sensors out)
        self.fallback_steps = 0          # steps with some segment's command computed with a fallback row
        self.late_ticks = 0              # late periods: ticks with a held command (overruns excluded)
        self.overrun_steps = 0
        # Real time: each command's arrival after the tick of its step and its switch time.
        self.t0 = None                   # wall time of the tick of step 0 (its sensors went out), s
        self._arrival = {}               # i -> arrival offset of the command kept for the current step, s
        self.rec_switch = []             # per step: (N,) switch times applied, s
        self.rec_arrival = []            # per step: (N,) raw arrival offsets, s (nan: none taken)
        self.actuator_period = h = float(actuator_period)
        # The period the real-time loop ticks at (the plant's, 1 / rate; dt_ns is its stamp grid).
        pdt = getattr(self.beam.plant, "dt", math.nan)
        self.dt = dt = float(pdt) if math.isfinite(pdt) else self.dt_ns / 1e9
        if mode == "realtime":
            if not (math.isfinite(h) and 0.0 < h <= dt):
                raise ParameterError("actuator_period_s", actuator_period, f"must be in (0, dt = {dt:g}] s")
            plant = self.beam.plant
            if type(plant) is MatrixPlant:
                raise ParameterError("mode", mode, "real time applies each command from its arrival: the plant "
                                     "must take switch times (sim.plant.LinearPlant or the rod), not bare ZOH "
                                     "matrices")
            if hasattr(plant, "prepare_switch_grid"):
                plant.prepare_switch_grid(h)

    @property
    def k(self) -> int:
        """Current step (sim time t_k = k dt)."""
        return self.beam.k

    # -- messages in --------------------------------------------------------------------------
    def on_command(self, i: int, names, position, velocity, effort, frame_id: str, stamp_ns: int,
                   now: float) -> tuple:
        """A command message from segment i's topic (decoded fields); returns notices.

        ``frame_id`` names the row the command was computed with (``arm.degraded.MODE_FRAMES``;
        recorded per step, for the offline replay); anything else is malformed (reason ``mode``).

        The start handshake (``frame_id = "ready"``, empty arrays) marks the segment ready; a
        malformed command is dropped and counted by reason; a command out of step order is
        dropped, and a dead segment that has caught up to within one step is waited for again
        from the next step on.
        """
        self.command_steps.heard_from(i, now)
        if is_ready("command", frame_id, position, velocity, effort):
            digest, gids = parse_ready(frame_id)
            if self.gain_digest and digest != self.gain_digest:
                # A segment running other gains would make the run some other loop than the one
                # certified and replayed: refused (the node aborts the run).
                if i not in self.refused:
                    self.refused[i] = digest or "none"
                    return (Notice("refused", f"segment {i} runs gains {digest or '(no digest)'}, this run's are "
                                              f"{self.gain_digest}: refused"),)
                return ()
            if not self.started:
                self.command_steps.on_ready(i)
            return self._announce(i, gids)
        if i in self.command_steps.blocked:
            self.rogue_dropped += 1
            return ()
        try:
            r = parse("command", names, position, velocity, effort, stamp_ns, n=self.n, dt_ns=self.dt_ns,
                      expected=i)
            code = _FRAME_CODES.get(frame_id)
            if code is None:
                raise MessageError("mode", f"frame_id {str(frame_id)[:40]!r} is not a row of the gain set")
        except MessageError as e:
            self.malformed[e.reason] += 1
            return (Notice("malformed", f"dropped malformed command on segment {i}: {e.detail} "
                                        f"(malformed so far: {dict(self.malformed)})"),)
        steps = self.command_steps
        was_dead = i in steps.dead
        if not steps.on_command(i, r.step, r.u, now):
            if was_dead and steps.step is not None and r.step >= steps.step - 1:
                self.pending_revive.add(i)
            return (Notice("order", f"dropped command of segment {i} for step {r.step} (current {steps.step})"),)
        self._mode[i] = code
        if self.mode == "realtime" and self.t0 is not None:
            self._arrival[i] = now - (self.t0 + steps.step * self.dt)
        if was_dead:
            return (Notice("revived", f"segment {i} is back at step {r.step}"),)
        return ()

    # -- who may publish ------------------------------------------------------------------------
    def set_own_publishers(self, gids: dict) -> None:
        """The simulator's own sensor publishers (``{topic: gid}``) go into the roster."""
        self.roster.announce(gids)
        self.roster_changed = True

    def _announce(self, i: int, gids: dict) -> tuple:
        n = self.n
        topics = {"state": f"{NAMESPACE}/{state_topic(i, n)}", "command": f"{NAMESPACE}/{command_topic(i, n)}"}
        changes = self.roster.announce({topics[k]: g for k, g in gids.items()})
        if not changes:
            return ()
        self.roster_changed = True
        self._roster_to_watch()
        if not self.started:
            return ()
        what = "; ".join(f"{t}: {old or '(none)'} -> {new}" for t, old, new in changes)
        return (Notice("roster", f"segment {i} announced new publishers (respawned?): {what}; the old ones are "
                                 "retired until they leave the graph"),)

    def _roster_to_watch(self) -> None:
        if self.started:
            self.watch.set_roster(self.roster.allowed, self.roster.retired)

    def start_watch(self) -> None:
        """Step 0: the roster is complete (every handshake is in); judge the command topics from now on."""
        self.started = True
        self._roster_to_watch()

    def watched_topics(self) -> list:
        """Topics whose publishers the node lists at each look: the command topics, and those with
        retired GIDs (to see them leave)."""
        return sorted(set(self._cmd_topics) | set(self.roster.retired_topics()))

    def on_graph(self, listings: dict, now: float) -> tuple:
        """A look at the graph (topic -> [(gid, node)], every ``arm.rogue.POLL_S``); returns notices.

        Retired GIDs that have left are forgotten (the roster changes); rogues on a command topic
        block it (``fault``) until they leave.
        """
        notes = []
        if self.roster.prune(listings):
            self.roster_changed = True
            self._roster_to_watch()
        new, left = self.watch.observe(listings, now, self.k * self.dt_ns / 1e9)
        faulted = self.watch.faulted_topics()
        for r in new + left:
            i = self._cmd_topics[r.topic]
            if r.topic in faulted:
                self.command_steps.blocked.add(i)
            else:
                self.command_steps.blocked.discard(i)
        notes.extend(rogue_notices(new, left, {"ignored_command": "its commands are ignored: u = 0"}))
        return tuple(notes)

    def undecodable(self, i: int, error) -> tuple:
        """A payload on segment i's command topic that did not decode; counted, never fatal."""
        self.malformed["decode"] += 1
        return (Notice("malformed", f"undecodable command on segment {i}: {error}"),)

    # -- the start ------------------------------------------------------------------------------
    def all_ready(self) -> bool:
        """Every segment has sent the handshake."""
        return len(self.command_steps.ready) == self.n

    def not_ready(self) -> list:
        """Segments that have not sent the handshake."""
        return [i for i in range(1, self.n + 1) if i not in self.command_steps.ready]

    def begin(self, now: float) -> None:
        """The sensors of the current step were published; collect its commands.

        The first call fixes the tick of step 0 (``t0 = now``): step k's tick is ``t0 + k dt``,
        the deadlines the real-time loop keeps and the origin of its commands' arrival offsets.
        """
        if self.t0 is None:
            self.t0 = float(now)
        self.command_steps.begin(self.k, now)
        self._mode = {}
        self._arrival = {}

    def switch_of(self, arrival: float) -> float:
        """The switch time (s) of a command that arrived ``arrival`` s after its step's tick: the
        first actuator sample after it, at most dt (a command taken after its period ended acts
        from the next period on)."""
        h, dt = self.actuator_period, self.dt
        # An arrival within 1e-9 h of a sample misses it (the sample reads before the command lands).
        j = math.floor(max(arrival, 0.0) / h + 1e-9) + 1
        return dt if j * h >= dt - 1e-12 else j * h

    # -- stepping -------------------------------------------------------------------------------
    def due(self, now: float) -> bool:
        """Lockstep: the step can be applied (all live commands in, or the timeout has passed)."""
        return self.command_steps.complete() or now - self.command_steps.step_started >= self.timeout

    def timed_out(self, now: float) -> bool:
        """Lockstep: the current step is past its timeout with commands still missing."""
        return not self.command_steps.complete() and now - self.command_steps.step_started >= self.timeout

    def advance(self, now: float, gone=()) -> Advance:
        """Apply the resolved commands of step k, the queued events, and move to k+1.

        Lockstep: the live commands are in, or the timeout has passed (the silent ones get zero and
        are declared dead). Real time, at the tick: a command not in is held (late); ``gone``
        (segments whose command writer left the graph: lease expired) and segments silent for the
        timeout are declared dead (docs/GRAPH.md, "late is not dead").
        """
        steps = self.command_steps
        if self.mode == "realtime":
            dead_before = set(steps.dead)
            out = steps.hold(now, self.timeout, gone)
            newly = sorted(set(out.missing) & (steps.dead - dead_before))
        else:
            out = steps.resolve()
            newly = list(out.missing)
        return self._step(out, now, newly, overrun=False)

    def overrun(self, now: float) -> Advance:
        """Real time: one step past its tick stepped with the held commands (no sensors published)."""
        return self._step(self.command_steps.held(), now, (), overrun=True)

    def _step(self, out, now, newly, overrun) -> Advance:
        notes = []
        if newly:
            why = ("silent for " + f"{self.timeout} s or left the graph" if self.mode == "realtime"
                   else f"no command within {self.timeout} s")
            notes.append(Notice("missing", f"step {self.k}: segment(s) {list(newly)} declared dead ({why}): "
                                           "applying zero"))
        late, missing = set(out.late), set(out.missing)
        zero, reused = ROW_CODES["zero"], ROW_CODES["reused"]
        if overrun:
            self.rec_rows.append([zero if i in missing else reused for i in range(1, self.n + 1)])
        else:
            self.rec_rows.append([zero if i in missing else reused if i in late
                                  else self._mode.get(i, 0) for i in range(1, self.n + 1)])
        self.rec_overrun.append(bool(overrun))
        self.overrun_steps += bool(overrun)
        self.late_ticks += bool(out.late) and not overrun
        if any(0 < c < zero for c in self.rec_rows[-1]):
            self.fallback_steps += 1
        switch = self._switch_times(late | missing, overrun) if self.mode == "realtime" else None
        events = self.beam.step(out.u, len(out.late), len(out.missing), now, switch=switch)
        for ev in events:
            notes.append(Notice(f"event_{ev}", f"{ev} applied at step {self.k}"))
        diverged = self.beam.diverged_at is not None
        if diverged:
            notes.append(Notice("diverged", f"diverged at step {self.beam.diverged_at}: max |w_i| "
                                            f"{self.beam.max_abs_w():.3g} m exceeds w_max = {self.beam.w_max:g} m; "
                                            "stopping"))
        finished = self.total_steps is not None and self.k >= self.total_steps
        for i in sorted(self.pending_revive):
            # A revive decided on a late command is announced here, when it takes effect: the
            # command itself was dropped, so no "back" notice came with it.
            if i in self.command_steps.dead:
                self.command_steps.revive(i)
                notes.append(Notice("revived", f"segment {i} is back from step {self.k} on"))
        self.pending_revive.clear()
        return Advance(events, tuple(notes), finished, diverged)

    def _switch_times(self, not_taken, overrun):
        """Real time: record the step's arrivals and switch times; the switch times for the plant
        (None when all are 0). Held (late), zero (missing) and overrun steps have no switch: the
        whole period with that value; a command taken for this step acts from its switch time on."""
        arr = np.full(self.n, np.nan)
        if not overrun:
            for i, a in self._arrival.items():
                if i not in not_taken:
                    arr[i - 1] = a
        # switch_of for all N at once (nan: none taken, 0).
        h, dt = self.actuator_period, self.dt
        with np.errstate(invalid="ignore"):
            sw = (np.floor(np.maximum(arr, 0.0) / h + 1e-9) + 1.0) * h
            sw[sw >= dt - 1e-12] = dt
        sw[np.isnan(arr)] = 0.0
        self.rec_arrival.append(arr)
        self.rec_switch.append(sw)
        return sw if sw.max() > 0 else None

    def applied(self) -> list:
        """u_i applied over the last step [t_k-1, t_k), m/s^2, segments 1..N; nan where no command
        came in (zero was applied) and all nan before the first step (what ``/arm/applied_commands``
        carries)."""
        if not self.beam.rec_u:
            return [math.nan] * self.n
        zero = ROW_CODES["zero"]
        return [math.nan if r == zero else float(u)
                for u, r in zip(self.beam.rec_u[-1].tolist(), self.rec_rows[-1])]

    # -- results --------------------------------------------------------------------------------
    def run_status(self, rc: int) -> str:
        """``completed``, ``diverged at step k``, ``interrupted at step k``, ``segments not ready`` or
        ``failed (status rc)``."""
        if self.beam.diverged_at is not None:
            return f"diverged at step {self.beam.diverged_at}"
        if rc == 3:
            return "segments not ready"
        if rc != 0:
            return f"failed (status {rc})"
        if self.total_steps is not None and self.k < self.total_steps:
            return f"interrupted at step {self.k}"
        return "completed"

    def overruns(self):
        """Per step taken: stepped by the overrun policy, shape (K,) bool."""
        return np.array(self.rec_overrun, dtype=bool)

    def rows(self):
        """The row codes of every step taken, shape (K, N) int8 (``arm.degraded.ROW_CODES``)."""
        return np.array(self.rec_rows, dtype=np.int8).reshape(len(self.rec_rows), self.n)

    def switches(self):
        """Real time: the switch time of every segment's command in every step taken, shape (K, N), s
        (0: that value over the whole period)."""
        return np.array(self.rec_switch, dtype=float).reshape(len(self.rec_switch), self.n)

    def arrivals(self):
        """Real time: every command's arrival after the tick of its step, shape (K, N), s (nan where
        none was taken: held, zero, overrun)."""
        return np.array(self.rec_arrival, dtype=float).reshape(len(self.rec_arrival), self.n)

    def counters(self) -> dict:
        """The run's counters for ``simulator.json``."""
        steps, b = self.command_steps, self.beam
        return {
            "malformed": dict(self.malformed), "dropped": dict(steps.drops),
            "late": {str(k): v for k, v in steps.late.items()},
            "missing": {str(k): v for k, v in steps.missing.items()},
            "deaths": {str(k): v for k, v in steps.deaths.items()},
            # docs/GRAPH.md, "Counters": a late period is a tick with a held command (overrun
            # steps hold commands too, but serve no tick).
            "late_periods": self.late_ticks, "overruns": self.overrun_steps, "missing_periods": b.missing_periods(),
            "events": [list(e) for e in b.events],
            "rogues": self.watch.records(), "rogue_dropped": self.rogue_dropped,
        }
