"""The parameter schema of the graph's nodes: the one home of names, types, defaults and ranges.

In the spirit of ros2_controllers' parameter YAML (generate_parameter_library): every node
parameter is declared from one :class:`Param` entry, with its description and its constraint
(shown by ``ros2 param describe`` as ``additional_constraints``), and validated at configure
time with a one-line :class:`common.errors.ParameterError` naming it. The spawner validates its
flags against the same entries before any process starts. Imports only ``common.errors``,
``sim.params`` and ``arm.rogue`` (the ``--on-rogue`` choices).

The gain parameters of a segment (``k_w``, ``k_v``, ...) are not here: they belong to the
gain file format (``synthesis.gains``), which validates them.
"""

from __future__ import annotations

import dataclasses
import math

from arm.recorder_core import RECORD_CHOICES
from arm.rogue import ON_ROGUE
from common.errors import ParameterError
from sim.params import BC_CHOICES, DAMPING_MODELS, W_MAX, BeamParams

__all__ = ["Param", "SEGMENT_PARAMS", "SIMULATOR_PARAMS", "BRIDGE_PARAMS", "RECORDER_PARAMS", "validate",
           "validate_all", "defaults", "MODES", "EXECUTORS"]

MODES = ("lockstep", "realtime")
EXECUTORS = ("events", "single")
_NUMBER = (int, float)


@dataclasses.dataclass(frozen=True)
class Param:
    """One node parameter.

    Attributes
    ----------
    name : str
    kind : {"float", "int", "str", "bool", "float_array"}
    default
        Value declared when none is given (also fixes the ROS parameter type).
    description : str
        With the unit in SI.
    lo, hi : float, optional
        Bounds; ``lo_open`` / ``hi_open`` make them strict.
    allow_inf : bool
        Accept +inf (e.g. "no actuator limit").
    choices : tuple of str, optional
    """

    name: str
    kind: str
    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    allow_inf: bool = False
    choices: tuple | None = None

    def constraint(self) -> str:
        """Human-readable constraint (the descriptor's ``additional_constraints``)."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind in ("float", "int") and (self.lo is not None or self.hi is not None):
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            left = "(" if self.lo_open or self.lo is None else "["
            right = "]" if (self.hi is None and self.allow_inf) or (self.hi is not None and not self.hi_open) else ")"
            return f"{'integer ' if self.kind == 'int' else ''}in {left}{lo}, {hi}{right}"
        if self.kind == "float" and not self.allow_inf:
            return "finite"
        return ""

    def validate(self, value, source: str = ""):
        """The value converted to the parameter's type, or :class:`ParameterError` naming it."""
        name = f"{source}{self.name}"
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise ParameterError(name, value, "must be true or false")
            return value
        if self.kind == "str":
            if not isinstance(value, str):
                raise ParameterError(name, value, "must be a string")
            if self.choices and value not in self.choices:
                raise ParameterError(name, value, f"must be one of {', '.join(self.choices)}")
            return value
        if self.kind == "float_array":
            try:
                vals = [float(v) for v in value]
            except (TypeError, ValueError):
                raise ParameterError(name, value, "must be an array of numbers") from None
            if not all(math.isfinite(v) for v in vals):
                raise ParameterError(name, value, "must hold finite numbers")
            return vals
        if isinstance(value, bool) or not isinstance(value, _NUMBER):
            raise ParameterError(name, value, f"must be a{'n integer' if self.kind == 'int' else ' number'}")
        if self.kind == "int":
            if isinstance(value, float):
                if not value.is_integer():
                    raise ParameterError(name, value, "must be an integer")
                value = int(value)
        else:
            value = float(value)
            if math.isnan(value) or (math.isinf(value) and not (self.allow_inf and value > 0)):
                raise ParameterError(name, value, f"must be {'finite' if not self.allow_inf else 'a number or inf'}")
        bad = ((self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)))
               or (self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi))))
        if bad:
            raise ParameterError(name, value, f"must be {self.constraint()}")
        return value


def _f(name, default, description, **kw):
    return Param(name, "float", default, description, **kw)


def _i(name, default, description, **kw):
    return Param(name, "int", default, description, **kw)


def _s(name, default, description, **kw):
    return Param(name, "str", default, description, **kw)


#: A segment node's own parameters (its gains come from the gain file).
SEGMENT_PARAMS = (
    _f("u_max", math.inf, "actuator limit |u_i| <= u_max, m/s^2 (inf: none)", lo=0.0, lo_open=True, allow_inf=True),
    _f("neighbour_timeout_s", 0.2, "lockstep: wall time a neighbour may stay silent within a step before it "
       "is lost; real time: wall time without any sample from it before it is lost, s", lo=0.0, lo_open=True,
       hi=3600.0),
    _s("mode", "lockstep", "stepping mode of the arm (the simulator's): lockstep waits for the neighbours, "
       "realtime sends the command at the neighbour deadline", choices=MODES),
    _f("neighbour_deadline_periods", 0.6, "real time: the command goes out this many control periods after "
       "the own sensor arrived, with a late neighbour's newest state", lo=0.0, lo_open=True, hi=1.0),
    _s("stats_file", "", "JSON file the counters are written to at exit ('' for none)"),
    _f("log_throttle_s", 5.0, "minimum interval between repeated warnings of one kind, s", lo=0.0, hi=3600.0),
    _f("ready_resend_s", 1.0, "interval of the start handshake until the first sensor arrives, s",
       lo=0.0, lo_open=True, hi=60.0),
    Param("reconfigure", "bool", True, "switch to the fallback row when a neighbour is lost (false: only drop "
          "its terms, as a set without fallback rows does)"),
    _i("recover_steps", 3, "consecutive on-time steps of a lost neighbour before the nominal row is used again",
       lo=1, hi=100000),
    _f("diagnostics_period_s", 1.0, "interval of the /diagnostics status (also sent at every mode switch), s",
       lo=0.0, lo_open=True, hi=3600.0),
    _s("gain_digest", "", "sha256:<hex> of the gain set's K.npz, sent with the start handshake ('' for none)"),
    _f("host_lost_timeout_s", 10.0, "wall time without a sensor and without the run state after which the "
       "simulator host counts as lost: the node stops publishing and exits with status 5, s",
       lo=0.0, lo_open=True, hi=86400.0),
    _f("run_start_timeout_s", 0.0, "wall time to wait for the first run state or sensor before the simulator "
       "host counts as lost, s (0: wait as long as it takes)", lo=0.0, hi=86400.0),
    Param("expect_recorder", "bool", False, "wait for the recorder's subscriptions (state, command) before the "
          "start handshake, so the bag holds every step"),
    _s("on_rogue", "fault", "a stranger's publisher on the own sensor topic (stop commanding) or a neighbour's "
       "state topic (that neighbour is lost): fault acts, log only logs and counts", choices=ON_ROGUE),
)

#: The recorder's parameters (``soft_arm.recorder``: the arm's own ``ros2 bag record``).
RECORDER_PARAMS = (
    _i("n_segments", 40, "number of segments N (the topics recorded)", lo=3, hi=10000),
    _s("out_dir", "", "the bag is written to out_dir/bag, the counts to out_dir/recorder.json"),
    _s("compression", "zstd", "MCAP chunk compression", choices=("zstd", "lz4", "none")),
    _f("control_rate_hz", 0.0, "the run's control rate, for the step gaps of /arm/joint_states, Hz (0: from the "
       "stamps)", lo=0.0, hi=1e6),
    _s("record", "aggregate", "aggregate: /arm/joint_states, /clock, /diagnostics, the run state, the roster and "
       "the marker; all: also every segment's sensor, state and command and the applied commands",
       choices=RECORD_CHOICES),
    Param("count_from_start", "bool", False, "count samples sent before the first one received as gaps "
          "(the spawner's recorder, matched before step 0)"),
    _f("host_lost_timeout_s", 10.0, "wall time without the run state and /clock after which the simulator "
       "host counts as lost (the bag is closed, exit status 5), s", lo=0.0, lo_open=True, hi=86400.0),
    _f("run_start_timeout_s", 0.0, "wall time to wait for the first run state, s (0: as long as it takes)",
       lo=0.0, hi=86400.0),
    Param("stop_at_run_end", "bool", True, "close the bag and exit when /arm/run_state says finished or aborted"),
)

#: The beam simulator's parameters. Model parameters use ``sim.params`` names and SI units;
#: their physical validation is ``sim.params.BeamParams`` (positivity, L >= 20 D ...).
SIMULATOR_PARAMS = (
    _s("gains_dir", "", "gain directory (K.npz, segment_NN.yaml); its model hash must equal this model's"),
    _i("n_segments", 40, "number of segments N", lo=3, hi=10000),
    _s("bc", "paper", "boundary conditions", choices=BC_CHOICES),
    _f("damping", 0.0, "structural damping (Kelvin-Voigt tau in s, or modal zeta)", lo=0.0),
    _s("damping_model", "kelvin_voigt", "damping model", choices=DAMPING_MODELS),
    *(_f(f.name, f.default, f.metadata["help"], lo=0.0, lo_open=True) for f in dataclasses.fields(BeamParams)),
    _s("mode", "lockstep", "stepping mode", choices=MODES),
    _f("duration", 20.0, "sim time to run, s (0: until stopped)", lo=0.0, hi=1e7),
    _f("command_timeout_s", 0.5, "lockstep: wall time a command may be missing before the segment gets zero; "
       "real time: wall time without any sample on its command topic before it is declared dead, s",
       lo=0.0, lo_open=True, hi=3600.0),
    _f("start_timeout_s", 120.0, "wall time to wait for all N segments to be ready, s", lo=0.0, lo_open=True,
       hi=86400.0),
    _f("actuator_period_s", 1e-4, "real time: the actuators' sampling period h, s; a command takes over from the "
       "held one at the first sample after its arrival (at most dt, at least dt / 10000)", lo=0.0, lo_open=True,
       hi=1.0),
    _s("plant", "linear", "the simulated arm: linear (exact-ZOH beam) | cosserat (PyElastica rod, clamped-free)",
       choices=("linear", "cosserat")),
    _s("initial_condition", "paper", "paper (eq. 14; the rod: its clamped part) | tip-load (static shape under a "
       "tip force; the rod: the exact elastica) | zero; overridden by x0 (linear only)",
       choices=("paper", "tip-load", "zero")),
    _f("amplitude", 0.0, "tip deflection of the initial shape, m (0: the shape's default, paper 1, tip-load "
       "0.001)", lo=-10.0, hi=10.0),
    Param("gravity", "float_array", [0.0, 0.0], "gravity GX, GY in the arm's plane, lab frame, m/s^2 (rod only)"),
    _f("fluid_density", 0.0, "surrounding fluid's density (buoyancy, added mass), kg/m^3 (rod only)", lo=0.0,
       hi=1e5),
    _f("added_mass", 1.0, "added-mass coefficient C_a (rod only)", lo=0.0, hi=10.0),
    _f("drag", 0.0, "Morison drag coefficient C_d (rod only)", lo=0.0, hi=100.0),
    _i("elements_per_segment", 0, "rod elements per segment (0: the default resolution)", lo=0, hi=1000),
    _f("shear_modulus", 0.0, "the rod's shear modulus G, Pa (0: E/3, incompressible)", lo=0.0, hi=1e15),
    Param("x0", "float_array", [0.0], "initial state [w (m); w_dot (m/s)], 2N values; [0.0] for initial_condition"),
    _i("kick_segment", 0, "segment the kick service pushes (0: the tip, N)", lo=0, hi=10000),
    _f("kick_amplitude", 0.1, "velocity the kick service adds, m/s", lo=-100.0, hi=100.0),
    _i("marker_every", 10, "publish the beam marker every this many steps (0: never)", lo=0, hi=1000000),
    _f("w_max", W_MAX, "divergence bound: the run stops when any |w_i| exceeds it, m", lo=0.0, lo_open=True),
    _s("out_dir", "", "directory for run.npz, simulator.json and the bag ('' for none)"),
    _s("progress_file", "", "JSON file rewritten once a second with the step, late periods, overruns and "
       "fallback steps (the spawner's progress line on a terminal; '' for none)"),
    _s("executor", "events", "rclpy executor", choices=EXECUTORS),
    _s("gain_digest", "", "sha256:<hex> of K.npz that every segment's start handshake must carry ('' for "
       "no check); a mismatch aborts the run"),
    Param("expect_recorder", "bool", False, "wait for the recorder's subscriptions (/arm/joint_states, /clock; "
          "with recorder_records all also the sensors) before step 0, so the bag holds every step"),
    _s("recorder_records", "aggregate", "what the expected recorder records (its parameter record): aggregate "
       "(/arm/joint_states and the run's few topics) or all (also every sensor, state and command)",
       choices=RECORD_CHOICES),
    _f("run_state_period_s", 1.0, "interval at which /arm/run_state is published again (the segments' "
       "sign of a live simulator host), s", lo=0.0, lo_open=True, hi=3600.0),
    _f("final_status_timeout_s", 5.0, "wall time to wait after the final run state for the final /diagnostics "
       "status of every segment alive at the end, s (0: do not wait)", lo=0.0, hi=3600.0),
    _s("on_rogue", "fault", "a stranger's publisher on a command topic: fault ignores that topic while it is "
       "there (u = 0), log only logs and counts", choices=ON_ROGUE),
)


#: The Foxglove bridge's parameters (``soft_arm.foxglove_bridge``; docs/GRAPH.md "Live view").
BRIDGE_PARAMS = (
    _s("host", "127.0.0.1", "address the WebSocket server binds to (loopback by default: the services are "
       "open to any client that reaches the port)"),
    _i("port", 8765, "TCP port of the WebSocket server (0: a free port, written to port_file)", lo=0, hi=65535),
    _i("n_segments", 40, "number of segments N of the arm it shows", lo=3, hi=10000),
    _f("control_rate_hz", 100.0, "control rate of the arm (step = /clock time // dt), Hz", lo=0.0, lo_open=True,
       hi=1e6),
    _f("u_scale", 10.0, "command magnitude shown as full colour in the scene, m/s^2", lo=0.0, lo_open=True),
    _f("dead_after_s", 3.0, "wall time a segment's command may be missing, while others arrive, before the "
       "scene and status call it dead, s", lo=0.0, lo_open=True, hi=3600.0),
    _f("status_period_s", 0.5, "interval of the status channel while watched, s", lo=0.01, hi=3600.0),
    _f("graph_poll_s", 1.0, "interval at which the graph is looked at for topics that appear or leave, s",
       lo=0.05, hi=3600.0),
    _f("service_timeout_s", 5.0, "wall time a service call may take before it fails, s", lo=0.0, lo_open=True,
       hi=3600.0),
    _s("port_file", "", "JSON file the bound host and port are written to once listening ('' for none)"),
    _s("executor", "events", "rclpy executor", choices=EXECUTORS),
)


def defaults(schema) -> dict:
    """name -> default of a schema."""
    return {p.name: p.default for p in schema}


def validate(schema, name: str, value, source: str = ""):
    """Validate one value against the entry ``name`` of ``schema``."""
    for p in schema:
        if p.name == name:
            return p.validate(value, source)
    raise ParameterError(f"{source}{name}", value, "is not a parameter of this node")


def validate_all(schema, values: dict, source: str = "") -> dict:
    """Validate every value of ``values`` (missing ones take their defaults); returns the typed dict."""
    known = {p.name for p in schema}
    for k in values:
        if k not in known:
            raise ParameterError(f"{source}{k}", values[k], "is not a parameter of this node")
    return {p.name: p.validate(values.get(p.name, p.default), source) for p in schema}
