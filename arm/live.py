"""What the live view shows, without ROS: the scene of the beam and the run's status.

The Foxglove bridge (``soft_arm.foxglove_bridge``) only converts messages; the pictures and
the counts are made here, so they are tested without a graph. Contracts (channel names, the
status schema) are in docs/GRAPH.md, "Live view". Imports nothing beyond the standard
library and ``arm.names``.
"""

from __future__ import annotations

import math
import re

__all__ = ["STATUS_SCHEMA_NAME", "STATUS_SCHEMA", "STATUS_FORMAT_VERSION", "SCENE_SCHEMA_NAME",
           "SCENE_SCHEMA", "segment_colour", "scene_update", "StatusBoard", "stamp_dict",
           "segment_of_name"]

STATUS_SCHEMA_NAME = "softarm.Status"
STATUS_FORMAT_VERSION = 1
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC = {"type": "object", "properties": {k: {"type": "number"} for k in ("x", "y", "z")}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")}}
_POSE = {"type": "object", "properties": {"position": _VEC, "orientation": _QUAT}}
_COLOUR = {"type": "object", "properties": {k: {"type": "number"} for k in ("r", "g", "b", "a")}}

#: JSON schema of the status channel (format_version 1). Extensible: readers ignore unknown keys.
STATUS_SCHEMA = {
    "title": STATUS_SCHEMA_NAME,
    "type": "object",
    "additionalProperties": True,
    "properties": {
        "format_version": {"type": "integer", "const": STATUS_FORMAT_VERSION},
        "stamp": _TIME,
        "step": {"type": ["integer", "null"], "description": "step k of the last /clock (t_k = k dt)"},
        "sim_time_s": {"type": ["number", "null"]},
        "n_segments": {"type": "integer"},
        "late": {"type": ["integer", "null"], "description": "sum of the 'late' values on /diagnostics"},
        "missing": {"type": ["integer", "null"], "description": "sum of the 'missing' values on /diagnostics"},
        "dead_segments": {"type": "array", "items": {"type": "integer"}},
        "fallback_modes": {"type": "object", "additionalProperties": {"type": "string"}},
        "diagnostics": {"type": "array", "items": {"type": "object", "properties": {
            "name": {"type": "string"}, "level": {"type": "integer"}, "message": {"type": "string"},
            "values": {"type": "object", "additionalProperties": {"type": "string"}}}}},
        "sources": {"type": "array", "items": {"type": "string"}},
    },
}

_LINE = {"type": "object", "properties": {
    "type": {"type": "integer"}, "pose": _POSE, "thickness": {"type": "number"},
    "scale_invariant": {"type": "boolean"}, "points": {"type": "array", "items": _VEC}, "color": _COLOUR,
    "colors": {"type": "array", "items": _COLOUR}, "indices": {"type": "array", "items": {"type": "integer"}}}}
_CUBE = {"type": "object", "properties": {"pose": _POSE, "size": _VEC, "color": _COLOUR}}
_TEXT = {"type": "object", "properties": {
    "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
    "scale_invariant": {"type": "boolean"}, "color": _COLOUR, "text": {"type": "string"}}}

#: JSON schema of ``foxglove.SceneUpdate`` as far as the scene uses it (Foxglove's 3D panel
#: recognises the type by its schema name; the JSON field names are those of its schema).
SCENE_SCHEMA = {
    "title": SCENE_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "deletions": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "type": {"type": "integer"}, "id": {"type": "string"}}}},
        "entities": {"type": "array", "items": {"type": "object", "properties": {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _TIME, "frame_locked": {"type": "boolean"},
            "metadata": {"type": "array", "items": {"type": "object", "properties": {
                "key": {"type": "string"}, "value": {"type": "string"}}}},
            "arrows": {"type": "array"}, "cubes": {"type": "array", "items": _CUBE},
            "spheres": {"type": "array"}, "cylinders": {"type": "array"},
            "lines": {"type": "array", "items": _LINE}, "triangles": {"type": "array"},
            "texts": {"type": "array", "items": _TEXT}, "models": {"type": "array"}}}},
    },
}

_IDENTITY = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}
NO_COMMAND = {"r": 0.6, "g": 0.6, "b": 0.6, "a": 1.0}
DEAD = {"r": 0.25, "g": 0.25, "b": 0.25, "a": 1.0}
DEAD_MARK = {"r": 0.9, "g": 0.0, "b": 0.0, "a": 0.8}
_SEGMENT_RE = re.compile(r"segment_(\d+)")


def stamp_dict(t_ns: int) -> dict:
    """``{"sec", "nsec"}`` of integer nanoseconds (Foxglove's JSON time)."""
    t_ns = int(t_ns)
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def segment_of_name(text: str) -> int | None:
    """The segment number in a name such as ``/arm/segment_07`` or ``segment_07: counters``, or None."""
    m = _SEGMENT_RE.search(text or "")
    return int(m.group(1)) if m else None


def segment_colour(u, u_scale: float) -> dict:
    """RGBA of a segment whose command is ``u``: blue for -u_scale, white for 0, red for +u_scale.

    ``None`` (no command seen) is grey; values beyond the scale saturate, a non-finite one is grey
    too (the scene never shows a colour it cannot justify).
    """
    if u is None or not math.isfinite(u):
        return dict(NO_COMMAND)
    a = min(1.0, abs(float(u)) / float(u_scale))
    if u >= 0:
        return {"r": 1.0, "g": 1.0 - a, "b": 1.0 - a, "a": 1.0}
    return {"r": 1.0 - a, "g": 1.0 - a, "b": 1.0, "a": 1.0}


def scene_update(points, commands, dead, *, thickness: float, u_scale: float, t_ns: int,
                 frame_id: str = "arm_base") -> dict:
    """The ``foxglove.SceneUpdate`` (JSON) of the beam: one line per segment, dead ones marked.

    Parameters
    ----------
    points : sequence of (x, y, z)
        The marker's points in metres: the root, then the N nodes.
    commands : sequence
        u_i of segments 1..N (None where no command was seen).
    dead : iterable of int
        1-based segments to mark dead.
    thickness : float
        Line width, m (the beam's diameter, the marker's scale.x).
    u_scale : float
        Command magnitude shown as full colour, m/s^2.
    t_ns : int
        Sim time of the marker, ns.
    """
    n = len(points) - 1
    dead = set(int(i) for i in dead)
    lines, cubes, texts = [], [], []
    for i in range(1, n + 1):
        a, b = points[i - 1], points[i]
        u = commands[i - 1] if i - 1 < len(commands) else None
        colour = DEAD if i in dead else segment_colour(u, u_scale)
        lines.append({"type": 0, "pose": _IDENTITY, "thickness": float(thickness), "scale_invariant": False,
                      "points": [{"x": float(a[0]), "y": float(a[1]), "z": float(a[2])},
                                 {"x": float(b[0]), "y": float(b[1]), "z": float(b[2])}],
                      "color": colour, "colors": [], "indices": []})
        if i in dead:
            mid = {"x": (a[0] + b[0]) / 2.0, "y": (a[1] + b[1]) / 2.0, "z": (a[2] + b[2]) / 2.0}
            pose = {"position": mid, "orientation": _IDENTITY["orientation"]}
            s = 3.0 * float(thickness)
            cubes.append({"pose": pose, "size": {"x": s, "y": s, "z": s}, "color": DEAD_MARK})
            texts.append({"pose": pose, "billboard": True, "font_size": 14.0, "scale_invariant": True,
                          "color": DEAD_MARK, "text": f"segment {i} dead"})
    stamp = stamp_dict(t_ns)
    entity = {"timestamp": stamp, "frame_id": frame_id, "id": "beam", "lifetime": {"sec": 0, "nsec": 0},
              "frame_locked": False,
              "metadata": [{"key": "segments", "value": str(n)},
                           {"key": "dead", "value": ",".join(str(i) for i in sorted(dead))}],
              "arrows": [], "cubes": cubes, "spheres": [], "cylinders": [], "lines": lines, "triangles": [],
              "texts": texts, "models": []}
    return {"deletions": [], "entities": [entity]}


def _level(v) -> int:
    # diagnostic_msgs' level is a byte: rclpy gives bytes of length 1
    if isinstance(v, (bytes, bytearray)):
        return v[0] if v else 0
    return int(v)


def _number(text):
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


class StatusBoard:
    """The run state the status channel shows, from ``/clock``, ``/diagnostics`` and the commands.

    Parameters
    ----------
    n : int
        Number of segments.
    dt_ns : int
        Control period, ns (step = clock ns // dt_ns).
    dead_after_s : float
        Wall time a segment's command may be missing, while others arrive, before it counts as dead.
    """

    ERROR = 2

    def __init__(self, n: int, dt_ns: int, dead_after_s: float):
        self.n, self.dt_ns, self.dead_after_s = int(n), int(dt_ns), float(dead_after_s)
        self.clock_ns = None
        self.diagnostics = {}         # name -> {"name", "level", "message", "values"}
        self.last_command = {}        # segment -> wall time
        self.commands = [None] * self.n
        self.watch_since = None       # wall time the commands started to be watched

    def on_clock(self, t_ns: int) -> None:
        self.clock_ns = int(t_ns)

    def watch_commands(self, now) -> None:
        """Commands are watched from ``now`` (None: no longer); dead detection needs a full window."""
        self.watch_since = now
        if now is None:
            self.last_command.clear()

    def on_command(self, i: int, u, now: float) -> None:
        """Segment i's command u (m/s^2) arrived at wall time ``now``."""
        if 1 <= i <= self.n:
            self.commands[i - 1] = u
            self.last_command[i] = now

    def on_diagnostics(self, statuses) -> None:
        """Keep the newest of each status: items (name, level, message, hardware_id, {key: value})."""
        for name, level, message, hw, values in statuses:
            self.diagnostics[str(name)] = {"name": str(name), "level": _level(level), "message": str(message),
                                           "hardware_id": str(hw),
                                           "values": {str(k): str(v) for k, v in values.items()}}

    def dead(self, now: float) -> list:
        """Segments reported dead on /diagnostics or whose command stopped while the others' arrive."""
        out = set()
        for d in self.diagnostics.values():
            i = segment_of_name(d["name"]) or segment_of_name(d["hardware_id"])
            says_dead = d["values"].get("dead", "").lower() == "true"
            if says_dead or (i is not None and d["level"] >= self.ERROR):
                if i is not None and 1 <= i <= self.n:
                    out.add(i)
            for part in d["values"].get("dead_segments", "").replace("[", "").replace("]", "").split(","):
                if part.strip().isdigit() and 1 <= int(part) <= self.n:
                    out.add(int(part))
        if self.watch_since is not None and now - self.watch_since >= self.dead_after_s and self.last_command:
            newest = max(self.last_command.values())
            if now - newest < self.dead_after_s:   # the others are alive: the arm is stepping
                for i in range(1, self.n + 1):
                    if now - self.last_command.get(i, self.watch_since) >= self.dead_after_s:
                        out.add(i)
        return sorted(out)

    def status(self, now: float) -> dict:
        """The status message (format_version 1)."""
        late = missing = None
        modes = {}
        for d in self.diagnostics.values():
            v = d["values"]
            for key in ("late", "missing"):
                x = _number(v.get(key))
                if x is not None:
                    if key == "late":
                        late = int((late or 0) + x)
                    else:
                        missing = int((missing or 0) + x)
            if "mode" in v:
                i = segment_of_name(d["name"]) or segment_of_name(d["hardware_id"])
                modes[str(i) if i is not None else d["name"]] = v["mode"]
        t = self.clock_ns
        sources = (["/clock"] if t is not None else []) + (["/diagnostics"] if self.diagnostics else []) + (
            ["commands"] if self.watch_since is not None else [])
        return {"format_version": STATUS_FORMAT_VERSION, "stamp": stamp_dict(t or 0),
                "step": None if t is None else t // self.dt_ns,
                "sim_time_s": None if t is None else t / 1e9, "n_segments": self.n,
                "late": late, "missing": missing, "dead_segments": self.dead(now), "fallback_modes": modes,
                "diagnostics": [{k: d[k] for k in ("name", "level", "message", "values")}
                                for d in sorted(self.diagnostics.values(), key=lambda d: d["name"])],
                "sources": sources}
