"""Who may publish on the step topics, and the strangers that do: ROS-free bookkeeping.

DDS without DDS-Security authenticates nobody, so any participant on the domain can publish on a
segment's sensor, state or command topic. The simulator knows the GIDs of its own sensor
publishers and learns the segments' state and command publishers from their handshakes
(:func:`arm.messages.parse_ready`); it keeps them in a :class:`Roster` and publishes it on
``/arm/roster`` (:func:`roster_text`, :func:`parse_roster`). A :class:`RogueWatch` is fed the
graph's listing of publishers per watched topic (the nodes poll the graph every :data:`POLL_S`)
and decides: a publisher that is neither allowed nor retired on its topic and stays for more than
:data:`PERSIST_S` is a rogue, reported once, and acted on until it leaves.

Times are seconds on a monotonic wall clock (persistence), and sim time (``first_seen_s``,
``left_s``) for the report. docs/GRAPH.md "Who may publish" is the contract.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

__all__ = ["PERSIST_S", "POLL_S", "ON_ROGUE", "ACTIONS", "ROSTER_FORMAT", "gid_hex", "Rogue", "RogueWatch",
           "Roster", "roster_text", "parse_roster", "topic_kind"]

#: A stranger must stay on the graph longer than this (wall s) to count: a respawned segment's
#: publishers appear a moment before its handshake reaches the simulator and the roster comes back.
PERSIST_S = 2.0
#: Interval at which the nodes look at the graph, wall s.
POLL_S = 0.5
#: ``--on-rogue``: act on a rogue (``fault``) or only log and count it (``log``).
ON_ROGUE = ("fault", "log")
#: What ``fault`` does, by the kind of topic the rogue is on.
ACTIONS = {"command": "ignored_command", "state": "neighbour_lost", "sensor": "stopped_commanding"}
ROSTER_FORMAT = 1


def gid_hex(gid) -> str:
    """An rmw GID (bytes or a sequence of ints 0..255, as ``TopicEndpointInfo.endpoint_gid``) as lowercase hex."""
    return bytes(int(b) & 0xFF for b in gid).hex()


def topic_kind(topic: str) -> str:
    """``sensor``, ``state`` or ``command`` for a step topic (by its last name component), else ''."""
    kind = str(topic).rsplit("/", 1)[-1]
    return kind if kind in ACTIONS else ""


@dataclass
class Rogue:
    """One stranger's publisher as reported.

    Attributes
    ----------
    topic, gid, node : str
        Fully qualified topic, GID (hex), the graph's namespace/name of its node.
    first_seen_s : float or None
        Sim time when it was first seen on the graph, s.
    left_s : float or None
        Sim time when it was no longer on the graph (None: still there), s.
    action : str
        ``ACTIONS`` value, or ``logged``.
    """

    topic: str
    gid: str
    node: str
    first_seen_s: float | None
    action: str
    left_s: float | None = None

    def record(self) -> dict:
        """JSON-ready dict (the stats files, simulator.json)."""
        return asdict(self)


class RogueWatch:
    """Persistence, roster and decisions for the topics one node watches.

    Parameters
    ----------
    topics : iterable of str
        Fully qualified topics this node watches.
    on_rogue : {"fault", "log"}
    persist_s : float
        Wall time a stranger must stay on the graph before it is a rogue, s.
    """

    def __init__(self, topics, on_rogue: str = "fault", persist_s: float = PERSIST_S):
        if on_rogue not in ON_ROGUE:
            raise ValueError(f"on_rogue={on_rogue!r}: must be one of {', '.join(ON_ROGUE)}")
        self.topics = tuple(topics)
        self.on_rogue = on_rogue
        self.persist_s = float(persist_s)
        self.allowed = None          # topic -> set of GIDs; None until a roster is known
        self.retired = {}
        self._pending = {}           # (topic, gid) -> (wall time first seen, sim time, node)
        self._active = {}            # (topic, gid) -> Rogue
        self.rogues = []             # every Rogue reported, in order

    def set_roster(self, allowed: dict, retired: dict | None = None) -> None:
        """The roster in force: topic -> GIDs that may publish there (a topic absent: not policed)."""
        self.allowed = {t: set(g) for t, g in allowed.items()}
        self.retired = {t: set(g) for t, g in (retired or {}).items()}

    def known(self) -> bool:
        """A roster has been set (nothing is judged before)."""
        return self.allowed is not None

    def _trusted(self, topic: str, gid: str) -> bool:
        return gid in self.allowed.get(topic, ()) or gid in self.retired.get(topic, ())

    def observe(self, listings: dict, now: float, sim_s: float | None) -> tuple:
        """One look at the graph.

        Parameters
        ----------
        listings : dict
            topic -> iterable of ``(gid, node)``: the publishers on it now (every watched topic
            should be listed; a topic left out counts as having none).
        now : float
            Monotonic wall time, s.
        sim_s : float or None
            Sim time now, s (for the report).

        Returns
        -------
        (list of Rogue, list of Rogue)
            The rogues found now (persisted past ``persist_s``), and those that have left (or that
            the roster now allows).
        """
        if self.allowed is None:
            return [], []
        seen = set()
        new = []
        for topic in self.topics:
            if topic not in self.allowed:
                continue         # a segment that announced no GIDs (an old handshake): not policed
            for gid, node in listings.get(topic, ()):
                key = (topic, gid)
                if self._trusted(topic, gid):
                    continue
                seen.add(key)
                if key in self._active:
                    self._active[key].node = str(node)
                    continue
                # The node's name follows its writer on the graph by a moment (another discovery
                # message): the newest listing names it best.
                first = self._pending[key] = self._pending.get(key, (now, sim_s))[:2] + (str(node),)
                if now - first[0] > self.persist_s:
                    del self._pending[key]
                    r = Rogue(topic, gid, first[2], first[1],
                              ACTIONS[topic_kind(topic)] if self.on_rogue == "fault" else "logged")
                    self._active[key] = r
                    self.rogues.append(r)
                    new.append(r)
        for key in [k for k in self._pending if k not in seen]:
            del self._pending[key]
        left = []
        for key in [k for k in self._active if k not in seen]:
            r = self._active.pop(key)
            r.left_s = sim_s
            left.append(r)
        return new, left

    def active_topics(self) -> set:
        """Topics with a rogue on them now."""
        return {t for t, _ in self._active}

    def faulted_topics(self) -> set:
        """Topics to act on now (``fault``): those with a rogue; none with ``log``."""
        return self.active_topics() if self.on_rogue == "fault" else set()

    def records(self) -> list:
        """Every rogue reported (JSON-ready)."""
        return [r.record() for r in self.rogues]


class Roster:
    """The simulator's roster: who may publish on each sensor, state and command topic.

    Parameters
    ----------
    n : int
        Number of segments.
    """

    def __init__(self, n: int):
        self.n = int(n)
        self.allowed = {}            # topic -> set of GIDs
        self.retired = {}            # topic -> set of GIDs of earlier publishers still on the graph

    def announce(self, gids: dict) -> list:
        """Publishers that now own their topics (``{topic: gid}``); returns ``(topic, old, new)`` changes.

        A GID replaced on a topic becomes retired there (a killed writer stays on the graph until
        its lease expires).
        """
        changes = []
        for topic, gid in gids.items():
            if not gid:
                continue
            old = self.allowed.get(topic, set())
            if old == {gid}:
                continue
            self.retired.setdefault(topic, set()).update(old)
            self.retired[topic].discard(gid)
            if not self.retired[topic]:
                del self.retired[topic]
            self.allowed[topic] = {gid}
            changes.append((topic, ",".join(sorted(old)), gid))
        return changes

    def retired_topics(self) -> list:
        """Topics that hold retired GIDs (the simulator looks at them until they leave)."""
        return sorted(self.retired)

    def prune(self, listings: dict) -> list:
        """Forget retired GIDs no longer on the graph (``listings``: topic -> iterable of (gid, node));
        returns the ``(topic, gid)`` forgotten. A topic not listed keeps its retired GIDs."""
        gone = []
        for topic in list(self.retired):
            if topic not in listings:
                continue
            present = {g for g, _ in listings[topic]}
            for gid in sorted(self.retired[topic] - present):
                self.retired[topic].discard(gid)
                gone.append((topic, gid))
            if not self.retired[topic]:
                del self.retired[topic]
        return gone

    def text(self) -> str:
        """The ``/arm/roster`` message data."""
        return roster_text(self.n, self.allowed, self.retired)


def roster_text(n: int, allowed: dict, retired: dict) -> str:
    """JSON of a roster (format_version 1; sorted, so equal rosters give equal text)."""
    return json.dumps({"format_version": ROSTER_FORMAT, "n": int(n),
                       "topics": {t: sorted(g) for t, g in sorted(allowed.items())},
                       "retired": {t: sorted(g) for t, g in sorted(retired.items()) if g}}, sort_keys=True)


def parse_roster(text) -> tuple:
    """``(allowed, retired)`` (topic -> set of GIDs) of a ``/arm/roster`` message.

    Raises
    ------
    ValueError
        One line naming what is wrong (not JSON, another format, a GID list that is not strings).
    """
    try:
        d = json.loads(str(text))
    except ValueError:
        raise ValueError(f"roster {str(text)[:40]!r} is not JSON") from None
    if not isinstance(d, dict) or d.get("format_version") != ROSTER_FORMAT:
        raise ValueError(f"roster format_version {d.get('format_version') if isinstance(d, dict) else None!r}: "
                         f"expected {ROSTER_FORMAT}")
    out = []
    for key in ("topics", "retired"):
        m = d.get(key, {})
        if not isinstance(m, dict) or not all(isinstance(g, list) and all(isinstance(x, str) for x in g)
                                              for g in m.values()):
            raise ValueError(f"roster {key!r} must map topics to lists of GID strings")
        out.append({str(t): set(g) for t, g in m.items()})
    return out[0], out[1]
