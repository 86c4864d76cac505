"""Lockstep bookkeeping of the node graph: which step each side is at, what it holds, what it drops.

Two small state machines, pure Python (the nodes feed them messages and the time):

* :class:`SegmentSteps` -- a segment's view: its own sensor for the current step k, its
  neighbours' states for k and, one step ahead, for k+1 (a neighbour can be a step ahead of our
  own sensor); older or further-ahead data is dropped and counted. A neighbour silent past the
  segment's timeout is declared dead: its terms leave the row until it speaks again.
* :class:`CommandSteps` -- the simulator's view: the N commands for step k; past the command
  timeout a silent segment is declared dead (zero command, reported) and no longer waited for
  until it announces itself again. In real-time mode a command that is late (not there at the
  tick) is replaced by the segment's last one while that is younger than the timeout.

Times are seconds on a monotonic wall clock (never sim time: sim time stops while lockstep waits).
"""

from __future__ import annotations

from collections import Counter

__all__ = ["SegmentSteps", "CommandSteps", "StepOutcome"]


class SegmentSteps:
    """Buffers of one segment.

    Parameters
    ----------
    neighbours : tuple of int
        1-based indices of the neighbours (one or two).
    """

    def __init__(self, neighbours):
        self.neighbours = tuple(neighbours)
        self.current = None          # step of the newest own sensor
        self.sensor = None           # (w, v) at the current step
        self.sensor_time = None      # wall time the current sensor arrived
        self.done = False            # command for the current step sent
        self._nb = {j: {} for j in self.neighbours}   # j -> {step: (w, v)}
        self.dead = set()
        self.wait_since = {}         # j -> wall time since its state has been awaited without a break
        self.drops = Counter()       # reason -> count
        self.deaths = Counter()      # neighbour -> times declared dead
        self.revivals = Counter()
        self.heard = {}              # j -> wall time of its newest sample of any kind (real time)
        self.newest = {}             # j -> (step, w, v) of the newest state it sent (real time: held)
        self.started_at = None       # wall time of the first own sensor

    def on_sensor(self, step: int, w: float, v: float, now: float) -> bool:
        """Own sensor for ``step``; True if it starts a new step (then publish the state)."""
        if self.current is not None and step <= self.current:
            self.drops["duplicate" if step == self.current else "stale"] += 1
            return False
        # A neighbour still awaited when the next sensor comes keeps its waiting time: in real time
        # a sensor comes every period, shorter than the timeout, which must still be able to fire.
        if self.started_at is None:
            self.started_at = now
        carry = set(self.waiting_for())
        self.wait_since = {j: (self.wait_since.get(j, now) if j in carry else now) for j in self.neighbours}
        self.current = step
        self.sensor = (w, v)
        self.sensor_time = now
        self.done = False
        for buf in self._nb.values():
            for s in [s for s in buf if s < step]:
                del buf[s]
        return True

    def on_neighbour(self, j: int, step: int, w: float, v: float, now: float | None = None) -> bool:
        """Neighbour j's state for ``step`` (received at wall time ``now``, s); True if kept."""
        if j not in self._nb:
            self.drops["name"] += 1
            return False
        if now is not None:
            self.heard[j] = now
        old = self.newest.get(j)
        if old is None or step > old[0]:
            self.newest[j] = (step, w, v)
        buf = self._nb[j]
        if self.current is None:
            # Not started (or just respawned mid-run): keep the two newest steps.
            buf[step] = (w, v)
            for s in sorted(buf)[:-2]:
                del buf[s]
            self._revive(j)
            return True
        if step < self.current or (step == self.current and self.done):
            self.drops["stale"] += 1
            if j in self.dead and step >= self.current - 1:
                # Too late for this step but caught up: wait for it again from the next step on
                # (a dead neighbour is not waited for, so it could otherwise never catch up).
                self._revive(j)
            return False
        if step > self.current + 1:
            self.drops["future"] += 1
            return False
        if step in buf:
            self.drops["duplicate"] += 1
            return False
        buf[step] = (w, v)
        self._revive(j)
        return True

    def _revive(self, j):
        if j in self.dead:
            self.dead.discard(j)
            self.revivals[j] += 1

    def silence(self, j: int) -> None:
        """Stop waiting for neighbour j and forget what it sent (its topic is not to be trusted now);
        it is waited for again once it has caught up, as a dead neighbour is."""
        self._nb[j].clear()
        self.dead.add(j)

    def waiting_for(self) -> tuple:
        """Live neighbours whose state for the current step has not arrived."""
        if self.current is None or self.done:
            return ()
        return tuple(j for j in self.neighbours if j not in self.dead and self.current not in self._nb[j])

    def ready(self) -> bool:
        """The command for the current step can be computed now."""
        return self.current is not None and not self.done and not self.waiting_for()

    def expire(self, now: float, timeout: float) -> tuple:
        """Declare dead the live neighbours awaited for ``timeout`` s or more without a break."""
        late = self.overdue(now, timeout)
        for j in late:
            self.dead.add(j)
            self.deaths[j] += 1
        return late

    def overdue(self, now: float, timeout: float) -> tuple:
        """Live neighbours awaited for ``timeout`` s or more without a break (no side effect)."""
        if self.current is None or self.done:
            return ()
        return tuple(j for j in self.waiting_for() if now - self.wait_since.get(j, self.sensor_time) >= timeout)

    def inputs(self):
        """(own (w, v), {neighbour: (w, v) or None}) for the current step."""
        return self.sensor, {j: self._nb[j].get(self.current) for j in self.neighbours}

    def held(self, j: int):
        """Neighbour j's newest state for a step before the current one, (w, v), or None (real time:
        what a late neighbour's terms use)."""
        old = self.newest.get(j)
        if old is None or self.current is None or old[0] > self.current:
            return None
        return old[1], old[2]

    def silent(self, j: int, now: float, timeout: float) -> bool:
        """Real time: nothing came from neighbour j for ``timeout`` s (counted from the first own
        sensor when it never spoke)."""
        since = self.heard.get(j)
        if since is None or (self.started_at is not None and since < self.started_at):
            since = self.started_at
        return since is not None and now - since >= timeout

    def declare_dead(self, j: int) -> bool:
        """Neighbour j is lost (not waited for until it catches up); True if it was live."""
        if j in self.dead:
            return False
        self.dead.add(j)
        self.deaths[j] += 1
        return True

    def complete(self):
        """The command for the current step was sent."""
        self.done = True


class StepOutcome:
    """What :meth:`CommandSteps.resolve` decided for one step.

    Attributes
    ----------
    u : list of float, length N
        Commands applied over [t_k, t_k+1), m/s^2.
    late : tuple of int
        Segments whose last command was reused (real-time mode).
    missing : tuple of int
        Segments given zero (dead or past the timeout).
    """

    __slots__ = ("u", "late", "missing")

    def __init__(self, u, late, missing):
        self.u, self.late, self.missing = u, late, missing


class CommandSteps:
    """The simulator's collection of commands.

    Parameters
    ----------
    n : int
        Number of segments.
    """

    def __init__(self, n: int):
        self.n = n
        self.step = None
        self.got = {}                # i -> u for the current step
        self.last = {}               # i -> (u, wall time received, step) of the newest command
        self.dead = set()
        self.ready = set()           # segments that sent the handshake
        self.drops = Counter()
        self.late = Counter()        # i -> periods with a reused command
        self.missing = Counter()     # i -> periods with zero command
        self.deaths = Counter()
        self.step_started = None
        self.blocked = set()         # segments whose command topic is not trusted now: zero, not waited for
        self.started_at = None       # wall time step 0's sensors went out
        self.heard = {}              # i -> wall time of the newest sample of any kind on its command topic

    def on_ready(self, i: int):
        """Segment i announced that its subscriptions and publications have matched."""
        self.ready.add(i)

    def begin(self, step: int, now: float):
        """The sensors for ``step`` were published; collect its commands."""
        if self.step is None:
            self.started_at = now
        self.step = step
        self.got = {}
        self.step_started = now

    def on_command(self, i: int, step: int, u: float, now: float) -> bool:
        """Command of segment i for ``step``; True if kept for the current step.

        A command for an earlier step is dropped as stale, but it still counts as the segment's
        newest command for real-time reuse (it is the latest u the segment computed).
        """
        self.heard[i] = now
        if self.step is None or step < self.step:
            self.drops["stale"] += 1
            last = self.last.get(i)
            if self.step is not None and (last is None or step > last[2]):
                self.last[i] = (u, now, step)
            return False
        if step > self.step:
            self.drops["future"] += 1
            return False
        if i in self.got:
            self.drops["duplicate"] += 1
            return False
        self.got[i] = u
        self.last[i] = (u, now, step)
        self.dead.discard(i)
        return True

    def heard_from(self, i: int, now: float) -> None:
        """A sample of any kind (the handshake, a malformed one) came on segment i's command topic."""
        self.heard[i] = now

    def silent(self, i: int, now: float, timeout: float) -> bool:
        """Real time: nothing came on segment i's topic for ``timeout`` s (counted from step 0's start
        when nothing ever came)."""
        since = self.heard.get(i)
        if since is None or (self.started_at is not None and since < self.started_at):
            since = self.started_at if self.started_at is not None else now
        return now - since >= timeout

    def declare_dead(self, i: int) -> bool:
        """Segment i is dead (lease expired, or silent): zero until it speaks again; True if it was live."""
        if i in self.dead:
            return False
        self.dead.add(i)
        self.deaths[i] += 1
        return True

    def hold(self, now: float, timeout: float, gone=()) -> StepOutcome:
        """Real time: the N commands of the current step at its tick.

        A live segment whose command is not in gets its newest command held (0 before its first:
        late); a segment is declared dead (zero, missing) only when its participant left or its
        lease expired (``gone``) or nothing came on its topic for ``timeout`` s
        (docs/GRAPH.md, "late is not dead").
        """
        u, late, missing = [0.0] * self.n, [], []
        for i in range(1, self.n + 1):
            if i in self.blocked:
                missing.append(i)
                self.missing[i] += 1
                continue
            if i in self.got:
                u[i - 1] = self.got[i]
                continue
            if i not in self.dead and (i in gone or self.silent(i, now, timeout)):
                self.declare_dead(i)
            if i in self.dead:
                missing.append(i)
                self.missing[i] += 1
                continue
            last = self.last.get(i)
            u[i - 1] = last[0] if last is not None else 0.0
            late.append(i)
            self.late[i] += 1
        return StepOutcome(u, tuple(late), tuple(missing))

    def held(self) -> StepOutcome:
        """Real time, an overrun step: every live segment's newest command, zero for the dead and
        blocked ones (counted missing); nothing counted late (no tick was served)."""
        u, missing = [0.0] * self.n, []
        for i in range(1, self.n + 1):
            if i in self.blocked or i in self.dead:
                missing.append(i)
                self.missing[i] += 1
                continue
            last = self.last.get(i)
            u[i - 1] = last[0] if last is not None else 0.0
        return StepOutcome(u, (), tuple(missing))

    def revive(self, i: int):
        """Wait for segment i again from the next step on (it announced itself after a restart)."""
        self.dead.discard(i)

    def waiting_for(self) -> tuple:
        """Live segments whose command for the current step is missing."""
        return tuple(i for i in range(1, self.n + 1)
                     if i not in self.got and i not in self.dead and i not in self.blocked)

    def complete(self) -> bool:
        return not self.waiting_for()

    def resolve(self) -> StepOutcome:
        """Lockstep: the N commands of the current step, once it is complete or past its timeout.

        Segments still missing get zero and are declared dead (nothing is late in lockstep; real
        time holds a late command instead: :meth:`hold`).
        """
        u, missing = [0.0] * self.n, []
        for i in range(1, self.n + 1):
            if i in self.blocked:
                missing.append(i)
                self.missing[i] += 1
                continue
            if i in self.got:
                u[i - 1] = self.got[i]
                continue
            missing.append(i)
            self.missing[i] += 1
            if i not in self.dead:
                self.dead.add(i)
                self.deaths[i] += 1
        return StepOutcome(u, (), tuple(missing))
