"""The gain file format: the one module that reads, validates and writes it.

A gain directory holds

* ``K.npz`` -- array ``K``, shape (N, 2N): the source of truth; format 2 adds the fallback
  rows ``fallback_left``, ``fallback_right``, ``fallback_both`` (each (N, 2N), see
  :mod:`arm.degraded`);
* ``segment_NN.yaml`` -- one ROS 2 parameter file per segment (node key
  ``/arm/segment_NN``), the segment's row band of K1 and K2 (format 2: and of each fallback
  matrix, ``k_w_left_lost`` ... ``k_v_both_lost``);
* ``report.json`` -- the synthesis report (see ``docs/FORMATS.md``);
* figures (PNG).

It is written atomically: a sibling temporary directory is filled and renamed
into place, so a reader never sees a partial set. numpy and yaml only (no scipy,
no cvxpy): the segment nodes validate their parameters with
:func:`segment_from_params`.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import reprlib
import zipfile
import zlib
from pathlib import Path

import numpy as np
import yaml

from arm.names import gain_file_name, segment_label, segment_node_fqn
from common.atomic import atomic_dir
from common.outputs import check_dir_target
from common.errors import GainFileError, StructureError
from sim.params import BC_CHOICES
from synthesis.structure import check_fallback, check_gain, row_band

__all__ = ["FORMAT_VERSION", "SegmentGains", "segment_from_params", "read_segment_file",
           "segment_yaml", "write_gain_dir", "read_gain_dir", "GainSet", "PARAM_DESCRIPTIONS",
           "SUPPORTED_VERSIONS", "FALLBACK_PARAMS"]

FORMAT_VERSION = 2
#: Versions this reader accepts: 1 (no fallback rows) and 2 (fallback rows).
SUPPORTED_VERSIONS = (1, 2)
#: YAML parameter of each fallback matrix: (k_w key, k_v key).
FALLBACK_PARAMS = {"fallback_left": ("k_w_left_lost", "k_v_left_lost"),
                   "fallback_right": ("k_w_right_lost", "k_v_right_lost"),
                   "fallback_both": ("k_w_both_lost", "k_v_both_lost")}

#: The tool named in a gain directory's output marker (``common.outputs``).
GAIN_DIR_TOOL = "python -m synthesis"

#: Parameter names and descriptions, in file order; the segment node declares exactly these.
PARAM_DESCRIPTIONS = {
    "format_version": "gain file format version (integer)",
    "segment_index": "1-based index i of this segment",
    "n_segments": "number of segments N of the arm",
    "k_w": "row i of K1 at columns [i-1, i, i+1], u per m of displacement (1/s^2); 0.0 where there is no neighbour",
    "k_v": "row i of K2 at columns [i-1, i, i+1], u per m/s of velocity (1/s); 0.0 where there is no neighbour",
    "k_w_left_lost": "format 2: k_w when the left neighbour i-1 is lost (its entry 0.0), 1/s^2",
    "k_v_left_lost": "format 2: k_v when the left neighbour i-1 is lost (its entry 0.0), 1/s",
    "k_w_right_lost": "format 2: k_w when the right neighbour i+1 is lost (its entry 0.0), 1/s^2",
    "k_v_right_lost": "format 2: k_v when the right neighbour i+1 is lost (its entry 0.0), 1/s",
    "k_w_both_lost": "format 2: k_w when both neighbours are lost (only the own entry), 1/s^2",
    "k_v_both_lost": "format 2: k_v when both neighbours are lost (only the own entry), 1/s",
    "control_rate_hz": "control rate the gains were checked at, Hz",
    "bc": "boundary-condition variant of the model: paper | clamped",
    "method": "synthesis method that produced the gains",
    "gamma_objective": "certified H-infinity norm of the objective the method used",
    "gamma_paper_plant": "certified H-infinity norm of the paper's plant (8) with this K",
    "model_hash": "sha256 of the canonical model serialisation (parameters, N, bc, damping)",
}


@dataclasses.dataclass(frozen=True)
class SegmentGains:
    """One segment's parameters, validated. See :data:`PARAM_DESCRIPTIONS` for fields and units."""

    segment_index: int
    n_segments: int
    k_w: tuple
    k_v: tuple
    control_rate_hz: float
    bc: str
    method: str
    gamma_objective: float
    gamma_paper_plant: float
    model_hash: str
    format_version: int = FORMAT_VERSION
    #: Format 2: fallback bands, (k_w, k_v) per kind ``left_lost``, ``right_lost``, ``both_lost``;
    #: None in format 1.
    fallback: dict | None = None

    @property
    def label(self) -> str:
        return segment_label(self.segment_index, self.n_segments)

    def bands(self) -> dict:
        """``"nominal"`` and (format 2) the fallback kinds -> (k_w, k_v), the input of
        :func:`arm.degraded.row_band_in_force`."""
        out = {"nominal": (self.k_w, self.k_v)}
        out.update(self.fallback or {})
        return out

    def to_params(self) -> dict:
        """Mapping in :data:`PARAM_DESCRIPTIONS` order, plain Python types (format 1: without the
        fallback keys)."""
        d = dataclasses.asdict(self)
        d["k_w"] = [float(v) for v in self.k_w]
        d["k_v"] = [float(v) for v in self.k_v]
        for kind, (kw, kv) in (self.fallback or {}).items():
            d[f"k_w_{kind}"] = [float(v) for v in kw]
            d[f"k_v_{kind}"] = [float(v) for v in kv]
        return {k: d[k] for k in PARAM_DESCRIPTIONS if k in d}


def _err(source, entry, reason):
    return GainFileError(source, entry, reason)


# Values quoted in errors come from files anyone can edit: shown abridged, so that a YAML alias
# bomb or a megabyte string cannot blow up the message, and always on one line (repr escapes
# newlines).
_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxstring, _REPR.maxother, _REPR.maxlong = 3, 60, 60, 40


def _show(v) -> str:
    """Abridged one-line ``repr`` of a value read from a file."""
    try:
        return _REPR.repr(v)
    except ValueError:     # an int beyond sys.get_int_max_str_digits() has no decimal repr
        return f"<{type(v).__name__} too long to print>"


def _entry(k) -> str:
    """A mapping key as the entry of an error: as is when it is a short printable string."""
    return k if isinstance(k, str) and k.isprintable() and 0 < len(k) <= 60 else _show(k)


def _to_float(v, key, source) -> float:
    try:
        return float(v)
    except OverflowError:  # an int beyond the double range
        raise _err(source, key, f"{_show(v)} is not finite (beyond the double range)") from None


def _int(p, key, source):
    v = p.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise _err(source, key, f"{_show(v)} is not an integer")
    return int(v)


def _float(p, key, source, *, allow_inf=False, positive=False):
    v = p.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise _err(source, key, f"{_show(v)} is not a number")
    v = _to_float(v, key, source)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise _err(source, key, f"{v!r} is not finite")
    if positive and not v > 0:
        raise _err(source, key, f"{v!r} must be > 0")
    return v


def segment_from_params(p: dict, source: str = "<parameters>", *, n: int | None = None,
                        index: int | None = None) -> SegmentGains:
    """Validate one segment's parameters (as in the YAML or as ROS parameters).

    Parameters
    ----------
    p : dict
        Parameter name -> value.
    source : str
        What to name in errors (file path or node name).
    n, index : int, optional
        Expected N and segment index.

    Raises
    ------
    GainFileError
        Naming ``source`` and the first bad entry.
    """
    if not isinstance(p, dict):
        raise _err(source, "ros__parameters", "is not a mapping")
    fv, fb_keys = _check_keys(p, source)
    nn, i = _check_place(p, source, n, index)
    bands = {key: _band(p, key, source, i, nn) for key in ("k_w", "k_v") + (tuple(fb_keys) if fv >= 2 else ())}
    fallback = _fallback_rows(bands, source, i, nn) if fv >= 2 else None
    rate = _float(p, "control_rate_hz", source, positive=True)
    bc = p["bc"]
    if bc not in BC_CHOICES:
        raise _err(source, "bc", f"{_show(bc)} is not one of {', '.join(BC_CHOICES)}")
    method = p["method"]
    if not isinstance(method, str) or not method:
        raise _err(source, "method", f"{_show(method)} is not a non-empty string")
    g_obj = _float(p, "gamma_objective", source, allow_inf=True)
    g_pap = _float(p, "gamma_paper_plant", source, allow_inf=True)
    h = p["model_hash"]
    if not (isinstance(h, str) and h.startswith("sha256:") and len(h) == 71
            and all(c in "0123456789abcdef" for c in h[7:])):
        raise _err(source, "model_hash", f"{_show(h)} is not 'sha256:' followed by 64 lowercase hex digits")
    return SegmentGains(i, nn, bands["k_w"], bands["k_v"], rate, bc, method, g_obj, g_pap, h, fv, fallback)


def _check_keys(p, source):
    """The format version and the key set it asks for; returns ``(format_version, fallback keys)``."""
    if "format_version" not in p:
        raise _err(source, "format_version", "missing")
    fv = _int(p, "format_version", source)
    if fv not in SUPPORTED_VERSIONS:
        raise _err(source, "format_version", f"{_show(fv)} is not supported (this reader: "
                                             f"{', '.join(map(str, SUPPORTED_VERSIONS))})")
    fb_keys = [k for pair in FALLBACK_PARAMS.values() for k in pair]
    required = [k for k in PARAM_DESCRIPTIONS if fv >= 2 or k not in fb_keys]
    missing = [k for k in required if k not in p]
    if missing:
        raise _err(source, missing[0], "missing")
    unknown = [k for k in p if k not in required and k != "use_sim_time"]
    if unknown:
        raise _err(source, _entry(unknown[0]), "unknown parameter" if unknown[0] not in fb_keys
                   else f"a fallback row needs format_version 2 (this file: {_show(fv)})")
    return fv, fb_keys


def _check_place(p, source, n, index):
    """``(n_segments, segment_index)``, checked against each other and the expected N and index."""
    nn = _int(p, "n_segments", source)
    if nn < 4:
        raise _err(source, "n_segments", f"{_show(nn)} must be >= 4")
    if n is not None and nn != n:
        raise _err(source, "n_segments", f"{_show(nn)} does not match N={n}")
    i = _int(p, "segment_index", source)
    if not 1 <= i <= nn:
        raise _err(source, "segment_index", f"{_show(i)} is outside [1, {_show(nn)}]")
    if index is not None and i != index:
        raise _err(source, "segment_index", f"{i} does not match the expected segment {index}")
    return nn, i


def _band(p, key, source, i, nn):
    """One gain row ``(left, self, right)`` of segment i of nn: three finite numbers, zero where no neighbour is."""
    v = p[key]
    if not isinstance(v, (list, tuple, np.ndarray)) or len(v) != 3:
        raise _err(source, key, f"{_show(v)} must be a list of 3 numbers [left, self, right]")
    vals = []
    for s, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, (int, float, np.floating, np.integer)):
            raise _err(source, f"{key}[{s}]", f"{_show(x)} is not a number")
        x = _to_float(x, f"{key}[{s}]", source)
        if not math.isfinite(x):
            raise _err(source, f"{key}[{s}]", f"{x!r} is not finite")
        vals.append(x)
    if i == 1 and vals[0] != 0.0:
        raise _err(source, f"{key}[0]", f"{vals[0]!r}: segment 1 has no left neighbour, must be 0.0")
    if i == nn and vals[2] != 0.0:
        raise _err(source, f"{key}[2]", f"{vals[2]!r}: segment {nn} has no right neighbour, must be 0.0")
    if key.endswith(("_left_lost", "_both_lost")) and i > 1 and vals[0] != 0.0:
        raise _err(source, f"{key}[0]", f"{vals[0]!r}: the entry for the lost left neighbour must be 0.0")
    if key.endswith(("_right_lost", "_both_lost")) and i < nn and vals[2] != 0.0:
        raise _err(source, f"{key}[2]", f"{vals[2]!r}: the entry for the lost right neighbour must be 0.0")
    return tuple(vals)


def _fallback_rows(bands, source, i, nn):
    """The fallback rows by kind; at an end of the arm a lost missing neighbour changes nothing, so must equal."""
    fallback = {kind: (bands[f"k_w_{kind}"], bands[f"k_v_{kind}"])
                for kind in ("left_lost", "right_lost", "both_lost")}
    ends = []
    if i == 1:
        ends += [("left_lost", (bands["k_w"], bands["k_v"]), "k_w/k_v (segment 1 has no left neighbour)"),
                 ("both_lost", fallback["right_lost"], "the right_lost row")]
    if i == nn:
        ends += [("right_lost", (bands["k_w"], bands["k_v"]), f"k_w/k_v (segment {nn} has no right neighbour)"),
                 ("both_lost", fallback["left_lost"], "the left_lost row")]
    for kind, want, what in ends:
        if fallback[kind] != want:
            raise _err(source, f"k_w_{kind}", f"{list(fallback[kind][0])!r}, {list(fallback[kind][1])!r} "
                                              f"must equal {what}")
    return fallback


def segment_yaml(seg: SegmentGains) -> str:
    """The ROS 2 parameter file text of one segment (``/arm/segment_NN: ros__parameters:``)."""
    doc = {segment_node_fqn(seg.segment_index, seg.n_segments): {"ros__parameters": seg.to_params()}}
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=1000)


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping.

    PyYAML keeps the last of two equal keys without a word; a file whose meaning depends on which
    one a reader keeps (ROS 2's parameter parser is another reader) is refused instead.
    """

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            self.flatten_mapping(node)
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                try:
                    dup = key in seen
                    seen.add(key)
                except TypeError:  # unhashable: the base class reports it
                    continue
                if dup:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"{_entry(key)}: duplicate key", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def _yaml_reason(e: yaml.YAMLError) -> str:
    """One line for a YAML error: the problem and where (PyYAML's own text spans several lines)."""
    problem = getattr(e, "problem", None) or getattr(e, "context", None)
    mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
    if not problem:
        return (str(e).splitlines() or [type(e).__name__])[0]
    return f"{problem}" + (f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else "")


def read_segment_file(path, *, n: int | None = None, index: int | None = None) -> SegmentGains:
    """Read and validate ``segment_NN.yaml``; the node key must match the file name."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise _err(path, "", f"cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise _err(path, "", f"cannot read: not UTF-8 text (byte {e.start})") from None
    try:
        doc = yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as e:
        raise _err(path, "", f"not valid YAML: {_yaml_reason(e)}") from None
    except RecursionError:  # PyYAML's composer recurses once per nesting level
        raise _err(path, "", "not valid YAML: nested too deeply") from None
    except (ValueError, OverflowError) as e:
        # A scalar PyYAML resolves but cannot build: an int of more than 4300 digits, a date
        # like 2001-13-45.
        raise _err(path, "",
                   f"not valid YAML: a value cannot be built ({(str(e).splitlines() or [''])[0][:120]})") from None
    if not isinstance(doc, dict) or len(doc) != 1:
        raise _err(path, "", "must hold exactly one node key '/arm/segment_NN'")
    key, body = next(iter(doc.items()))
    if not isinstance(body, dict) or "ros__parameters" not in body:
        raise _err(path, _entry(key), "missing 'ros__parameters'")
    seg = segment_from_params(body["ros__parameters"], str(path), n=n, index=index)
    want = segment_node_fqn(seg.segment_index, seg.n_segments)
    if key != want:
        raise _err(path, _entry(key), f"node key does not match segment_index (expected {want!r})")
    if path.name != gain_file_name(seg.segment_index, seg.n_segments):
        raise _err(path, "", f"file name does not match the node key {want!r}")
    return seg


@dataclasses.dataclass
class GainSet:
    """A gain directory, read and cross-checked (YAMLs equal the bands of K.npz)."""

    path: Path
    K: np.ndarray
    segments: list
    report: dict
    #: Format 2: ``arm.degraded.FALLBACK_KEYS`` -> ndarray (N, 2N); None for a format-1 set.
    fallback: dict | None = None

    @property
    def format_version(self) -> int:
        return self.segments[0].format_version

    @property
    def n(self) -> int:
        return self.K.shape[0]

    @property
    def rate_hz(self) -> float:
        return self.segments[0].control_rate_hz

    @property
    def model_hash(self) -> str:
        return self.segments[0].model_hash


def _npz_bytes(K, fallback=None):
    b = io.BytesIO()
    np.savez(b, K=K, **(fallback or {}))
    return b.getvalue()


def write_gain_dir(out, K, *, model_hash: str, bc: str, rate_hz: float, method: str,
                   gamma_objective: float, gamma_paper_plant: float, report: dict,
                   files: dict | None = None, fallback: dict | None = None,
                   k_max: float | None = None, overwrite: bool = False) -> Path:
    """Write a complete gain directory atomically.

    Parameters
    ----------
    out : path
        Target directory; replaced as a whole if it exists.
    K : ndarray, shape (N, 2N)
        Gain in S.
    report : dict
        Written as ``report.json`` (must be JSON-serialisable; inf/nan as in Python's json).
    files : dict, optional
        Extra file name -> bytes (figures).
    fallback : dict, optional
        ``fallback_left``, ``fallback_right``, ``fallback_both`` -> ndarray (N, 2N): writes
        format 2 (validated by :func:`synthesis.structure.check_fallback`); None writes format 1.
    k_max : float, optional
        Bound every entry of a format-2 set must respect.
    overwrite : bool
        Replace ``out`` even if it holds entries this tool did not write (``common.outputs``).

    Returns
    -------
    Path of the directory.
    """
    K = check_gain(K)
    n = K.shape[0]
    if fallback is not None:
        try:
            fallback = check_fallback(K, fallback, k_max)
        except StructureError as e:
            raise _err(out, "K.npz", str(e)) from None
    fv = 1 if fallback is None else 2
    out = Path(out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise _err(out, "", f"parent directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise _err(out, "", f"parent directory {str(parent)!r} is not writable")
    segs = []
    for i in range(1, n + 1):
        k_w, k_v = row_band(K, i)
        p = dict(format_version=fv, segment_index=i, n_segments=n,
                 k_w=[float(v) for v in k_w], k_v=[float(v) for v in k_v],
                 control_rate_hz=float(rate_hz), bc=bc, method=method,
                 gamma_objective=float(gamma_objective), gamma_paper_plant=float(gamma_paper_plant),
                 model_hash=model_hash)
        for key, (pw, pv) in FALLBACK_PARAMS.items():
            if fallback is not None:
                fw, fvv = row_band(fallback[key], i)
                p[pw], p[pv] = [float(v) for v in fw], [float(v) for v in fvv]
        segs.append(segment_from_params(p, f"segment {i}"))
    check_dir_target(out, GAIN_DIR_TOOL, overwrite=overwrite)
    with atomic_dir(out, tool=GAIN_DIR_TOOL) as tmp:
        for seg in segs:
            (tmp / gain_file_name(seg.segment_index, n)).write_text(segment_yaml(seg))
        (tmp / "K.npz").write_bytes(_npz_bytes(K, fallback))
        (tmp / "report.json").write_text(json.dumps(report, indent=2, sort_keys=False, default=_json_default) + "\n")
        for name, data in (files or {}).items():
            (tmp / name).write_bytes(data)
    return out


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


#: What reading a damaged or foreign K.npz can raise besides OSError: a missing array (KeyError),
#: a bad header, pickled data or a short read (ValueError, EOFError), a damaged zip
#: (BadZipFile, zlib.error, NotImplementedError for an unknown compression, RuntimeError for a
#: member flagged as encrypted) or an array header asking for more memory than there is.
_NPZ_ERRORS = (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, NotImplementedError,
               RuntimeError, MemoryError)


def _npz_reason(e) -> str:
    if isinstance(e, KeyError):
        return "no array 'K' in the archive"
    if isinstance(e, MemoryError):
        return "the array header asks for more memory than there is"
    return (str(e).splitlines() or [type(e).__name__])[0][:200] or type(e).__name__


def read_gain_dir(path, *, n: int | None = None, model_hash: str | None = None,
                  rate_hz: float | None = None, bc: str | None = None) -> GainSet:
    """Read a gain directory and verify every YAML against ``K.npz`` bit-exactly.

    Raises
    ------
    GainFileError
        Naming the first file and entry that is wrong.
    """
    path = Path(path)
    if not path.exists():
        raise _err(path, "", "no such directory")
    if not path.is_dir():
        raise _err(path, "", "is not a directory (a gain directory holds K.npz and segment_NN.yaml)")
    kfile = path / "K.npz"
    if not kfile.exists() and not any(path.glob("segment_*.yaml")):
        raise _err(path, "", "is not a gain directory (no K.npz, no segment_NN.yaml)")
    K, fallback = _read_npz(kfile, n)
    N = K.shape[0]
    try:
        report = json.loads((path / "report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as e:
        # ValueError covers malformed JSON and bytes that are not UTF-8; RecursionError deep nesting.
        reason = "nested too deeply" if isinstance(e, RecursionError) else (str(e).splitlines() or [""])[0]
        raise _err(path / "report.json", "", f"cannot read: {reason}") from None
    if fallback:
        k_max = report.get("k_max") if isinstance(report, dict) else None
        k_max = float(k_max) if isinstance(k_max, (int, float)) and not isinstance(k_max, bool) else None
        try:
            fallback = check_fallback(K, fallback, k_max)
        except StructureError as e:
            raise _err(kfile, str(e).split("[")[0].split(" ")[0], str(e)) from None
    else:
        fallback = None
    expected = {gain_file_name(i, N) for i in range(1, N + 1)}
    present = {p.name for p in path.glob("segment_*.yaml")}
    for extra in sorted(present - expected):
        raise _err(path / extra, "", f"unexpected gain file for N={N}")
    segs = []
    for i in range(1, N + 1):
        f = path / gain_file_name(i, N)
        if not f.exists():
            raise _err(f, "", "missing")
        seg = read_segment_file(f, n=N, index=i)
        _check_against_npz(f, seg, K, fallback, i)
        if model_hash is not None and seg.model_hash != model_hash:
            raise _err(f, "model_hash", f"{seg.model_hash} differs from the model's {model_hash}")
        if rate_hz is not None and seg.control_rate_hz != float(rate_hz):
            raise _err(f, "control_rate_hz", f"{seg.control_rate_hz!r} differs from {float(rate_hz)!r}")
        if bc is not None and seg.bc != bc:
            raise _err(f, "bc", f"{seg.bc!r} differs from {bc!r}")
        if segs:
            first = segs[0]
            for key in ("model_hash", "control_rate_hz", "bc", "method", "gamma_objective", "gamma_paper_plant"):
                if getattr(seg, key) != getattr(first, key):
                    raise _err(f, key, f"{_show(getattr(seg, key))} differs from segment 1's "
                                       f"{_show(getattr(first, key))}")
        segs.append(seg)
    return GainSet(path=path, K=K, segments=segs, report=report, fallback=fallback)


def _read_npz(kfile, n):
    """``K.npz`` read and checked: ``K`` (N, 2N) tridiagonal blocks, and the fallback arrays by name (unchecked)."""
    try:
        # allow_pickle=False: an object array must not run code from the file when loaded.
        z = np.load(kfile, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):
            raise ValueError("a single .npy array, not an .npz archive")
        with z:
            files = list(z.files)
            K = z["K"]
            fallback = {k: z[k] for k in FALLBACK_PARAMS if k in files}
            extra = [k for k in files if k != "K" and k not in FALLBACK_PARAMS]
    except _NPZ_ERRORS as e:
        raise _err(kfile, "K", f"cannot read: {_npz_reason(e)}") from None
    for name, arr in [("K", K), *fallback.items()]:
        if not isinstance(arr, np.ndarray):
            # NpzFile hands back the raw bytes of a member that lacks the .npy magic
            raise _err(kfile, name, f"cannot read: the member {name!r} is not a .npy array")
        if arr.dtype.kind not in "fiu":
            # complex would lose its imaginary part in the conversion, bool and strings are no gains
            raise _err(kfile, name, f"dtype {arr.dtype.str} is not a real number type")
    if extra:
        raise _err(kfile, _entry(extra[0]), "unknown array")
    fallback = {k: np.array(v, dtype=float) for k, v in fallback.items()}
    try:
        K = check_gain(np.array(K, dtype=float), n)
    except StructureError as e:
        raise _err(kfile, "K", str(e)) from None
    if K.shape[0] < 4:
        raise _err(kfile, "K", f"N={K.shape[0]}: a gain file is for N >= 4 segments")
    return K, fallback


def _check_against_npz(f, seg, K, fallback, i):
    """Segment i's YAML rows equal row i of ``K`` (N, 2N) and of each fallback gain, bit for bit."""
    if (seg.fallback is None) != (fallback is None):
        raise _err(f, "format_version", f"{seg.format_version}, but K.npz "
                                        f"{'holds' if fallback is not None else 'holds no'} fallback rows")
    k_w, k_v = row_band(K, i)
    pairs = [("k_w", k_w, seg.k_w), ("k_v", k_v, seg.k_v)]
    for key, (pw, pv) in FALLBACK_PARAMS.items():
        if fallback is not None:
            fw, fvv = row_band(fallback[key], i)
            kind = pw[len("k_w_"):]
            pairs += [(pw, fw, seg.fallback[kind][0]), (pv, fvv, seg.fallback[kind][1])]
    for key, want, got in pairs:
        for s in range(3):
            if float(want[s]) != float(got[s]):
                raise _err(f, f"{key}[{s}]", f"{got[s]!r} differs from K.npz ({float(want[s])!r})")
