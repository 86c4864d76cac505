"""Fuzzing of the gain directory reader (synthesis.gains) and of ``python -m synthesis check``.

Property: a corrupt ``segment_NN.yaml``, ``K.npz`` or ``report.json`` makes the reader raise a
:class:`common.errors.SoftArmError` (a :class:`common.errors.GainFileError` naming the file) with a
one-line message -- never a KeyError, TypeError, zipfile.BadZipFile, a yaml or a decoding error --
and the command line exits 2 with one line on stderr. Deterministic: ``derandomize=True`` and a
fixed example count; failures found once are pinned with ``@example``.
"""

import copy
import io
import json
import math
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from fuzz_budget import examples

from common.errors import GainFileError, SoftArmError
from synthesis.__main__ import main
from synthesis.check import check
from synthesis.gains import PARAM_DESCRIPTIONS, SegmentGains, read_gain_dir, read_segment_file, segment_from_params

FUZZ = dict(derandomize=True, deadline=None, database=None, suppress_health_check=list(HealthCheck))

ROOT = Path(__file__).resolve().parents[1]
N = 4
SEG = "segment_02.yaml"


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A genuine N = 4 gain directory (a short design, no figures) that passes the check."""
    out = tmp_path_factory.mktemp("fuzz") / "g4"
    assert main(["--n", str(N), "--out", str(out), "--quiet", "--maxiter", "20", "--starts", "0",
                 "--no-figures"]) == 0
    check(out)
    return out


class _Copy:
    """A fresh copy of the base directory per example (hypothesis reuses a function's fixtures)."""

    def __init__(self, src):
        self.src = src

    def __enter__(self) -> Path:
        self._tmp = tempfile.TemporaryDirectory(prefix="fuzz_gains_")
        d = Path(self._tmp.name) / "g"
        shutil.copytree(self.src, d)
        return d

    def __exit__(self, *exc):
        self._tmp.cleanup()


def _one_line(e: SoftArmError, short=True):
    """One line; and, for what synthesis.gains quotes from a file, abridged."""
    text = str(e)
    assert text and "\n" not in text and "\r" not in text, repr(text)
    assert not short or len(text) < 2000, len(text)


def _params(base):
    return yaml.safe_load((base / SEG).read_text())["/arm/segment_02"]["ros__parameters"]


def _huge_int(sign: int) -> int:
    """A 5001-digit int, built on demand: hypothesis prints a strategy's constants when a test fails,
    and a literal of more than 4300 digits cannot be printed."""
    return sign * 10**5000


# -- values a hand-edited file can hold --------------------------------------------------------

# (``dumpable``: what yaml.safe_dump can write, i.e. no int of more than 4300 digits.)
dumpable_leaves = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70),
    st.floats(), st.sampled_from([0, 1, 2, 3, 4, 5, -1, 10**400, 1.0, 100.0, -0.0, 5e-324]),
    st.text(max_size=10), st.sampled_from(["paper", "clamped", "settle", "sha256:" + "0" * 64,
                                            "sha256:" + "g" * 64, "a\nb", "\u00e9\u4e2d\U0001f600"]),
)
leaves = st.one_of(dumpable_leaves, st.sampled_from([1, -1]).map(_huge_int))


def _nest(leaf):
    return st.recursive(leaf, lambda kids: st.one_of(st.lists(kids, max_size=4),
                                                     st.dictionaries(st.text(max_size=5), kids, max_size=3)),
                        max_leaves=8)


values, dumpable_values = _nest(leaves), _nest(dumpable_leaves)
keys = st.one_of(st.sampled_from(sorted(PARAM_DESCRIPTIONS) + ["use_sim_time"]), st.text(max_size=8),
                 st.integers(-3, 3), st.booleans(), st.none())


@st.composite
def param_edits(draw, dumpable=False):
    """A list of edits of a parameter mapping: delete, set or add a key, or edit one band entry."""
    vals, leafs = (dumpable_values, dumpable_leaves) if dumpable else (values, leaves)
    edits = []
    for _ in range(draw(st.integers(1, 3))):
        what = draw(st.sampled_from(["del", "set", "set", "band", "band"]))
        if what == "del":
            edits.append(("del", draw(st.sampled_from(sorted(PARAM_DESCRIPTIONS))), None))
        elif what == "set":
            edits.append(("set", draw(keys), draw(vals)))
        else:
            edits.append(("band", (draw(st.sampled_from(["k_w", "k_v"])), draw(st.integers(0, 2))), draw(leafs)))
    return edits


def _apply(p, edits):
    p = copy.deepcopy(p)
    for what, key, value in edits:
        if what == "del":
            p.pop(key, None)
        elif what == "set":
            p[key] = value
        elif isinstance(p.get(key[0]), list) and len(p[key[0]]) > key[1]:
            p[key[0]][key[1]] = value
    return p


# -- segment parameters (no files: many examples) -----------------------------------------------

@settings(max_examples=examples(1500), **FUZZ)
@given(edits=param_edits())
@example(edits=[("set", "n_segments", 10**5000)])          # str() of a 5000-digit int: ValueError
@example(edits=[("band", ("k_w", 1), 10**400)])             # float(int) OverflowError
@example(edits=[("set", "control_rate_hz", 10**400)])       # the same in a scalar
@example(edits=[("set", "bogus\nkey", 1)])                  # a newline in the named entry
@example(edits=[("set", "model_hash", "sha256:" + "g" * 64)])   # 64 characters that are not hex
@example(edits=[("set", "method", ["x"] * 10**5)])          # a huge value quoted in the message
def test_segment_from_params(base, edits):
    """Edited parameters give a validated SegmentGains or a one-line GainFileError."""
    p = _apply(_params(base), edits)
    try:
        seg = segment_from_params(p, "fuzz", n=N, index=2)
    except GainFileError as e:
        _one_line(e)
        return
    assert isinstance(seg, SegmentGains) and (seg.segment_index, seg.n_segments) == (2, N)
    assert all(type(x) is float and math.isfinite(x) for x in seg.k_w + seg.k_v)
    assert type(seg.control_rate_hz) is float and seg.control_rate_hz > 0
    assert seg.model_hash[7:] == seg.model_hash[7:].lower() and int(seg.model_hash[7:], 16) >= 0


# -- segment YAML text ---------------------------------------------------------------------------

deep = "k_w: " + "[" * 5000 + "]" * 5000
BOMB = "\n".join(["a: &a [x, x, x, x, x, x, x, x, x]"]
                 + [f"{c}: &{c} [{', '.join(['*' + p] * 9)}]" for p, c in zip("abcdefgh", "bcdefghi")])


@st.composite
def yaml_texts(draw, valid):
    """YAML text of segment 2: a structural mutation of the document, a textual mutation of the
    valid text, or something that is not a parameter file at all."""
    kind = draw(st.sampled_from(["doc", "doc", "text", "text", "raw"]))
    if kind == "doc":
        doc = yaml.safe_load(valid)
        body = doc["/arm/segment_02"]
        body["ros__parameters"] = _apply(body["ros__parameters"], draw(param_edits(dumpable=True)))
        shape = draw(st.sampled_from(["same", "same", "key", "body", "top", "extra"]))
        if shape == "key":
            doc = {draw(st.one_of(st.text(max_size=16), st.sampled_from(["/arm/segment_03", "/arm/segment_2",
                                                                             "arm/segment_02"]))): body}
        elif shape == "body":
            doc = {"/arm/segment_02": draw(dumpable_values)}
        elif shape == "top":
            doc = draw(dumpable_values)
        elif shape == "extra":
            doc["/arm/segment_01"] = copy.deepcopy(body)
        return yaml.safe_dump(doc, allow_unicode=draw(st.booleans()))
    if kind == "text":
        lines = valid.splitlines(keepends=True)
        op = draw(st.sampled_from(["cut", "dup", "drop", "splice", "indent"]))
        i = draw(st.integers(0, len(lines) - 1))
        if op == "cut":
            return valid[:draw(st.integers(0, len(valid)))]
        if op == "dup":                       # a duplicated key
            return "".join(lines[:i + 1] + [lines[i]] + lines[i + 1:])
        if op == "drop":
            return "".join(lines[:i] + lines[i + 1:])
        if op == "indent":
            return "".join(lines[:i] + [" " * draw(st.integers(0, 6)) + lines[i].lstrip()] + lines[i + 1:])
        key = lines[i].split(":")[0] if ":" in lines[i] else "    k_w"
        return "".join(lines[:i] + [f"{key}: {draw(st.sampled_from(SPLICES))}\n"] + lines[i + 1:])
    return draw(st.one_of(st.sampled_from(["", " ", "~", "[]", "- a\n- b", "42", "!!binary AAAA", "{", deep,
                                           BOMB, "\t\t:", "a: !!python/object/apply:os.system ['true']"]),
                          st.text(max_size=40)))


SPLICES = [".nan", ".inf", "-.inf", "1e999", "0x10", "0o17", "true", "yes", "~", "''", "[1, 2]", "[1, [2], 3]",
           "{a: 1}", "'1.0'", "\"\\u00e9\"", "9" * 5000, "[" + "9" * 400 + ", 0.0, 0.0]", "!!float 1", "!!int 2",
           "*x", "&x [1, 2, 3]", "[.nan, -10.0, 0.0]", "[1e400, 0, 0]", "!!str 4"]


def _write(path: Path, data):
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogatepass")
    path.write_bytes(data)


@settings(max_examples=examples(300), **FUZZ)
@given(data=st.data())
@example(data=None)
def test_read_segment_file(base, data):
    """Any file content gives a SegmentGains or a one-line GainFileError naming the file.

    ``data=None`` is the pinned case: the inputs that once raised something else, in one example.
    """
    valid = (base / SEG).read_text()
    if data is None:
        texts = [b"\xff\xfe\x00garbage", "\udcff", valid.replace("k_w", "k_w: 1\n    k_w", 1), deep, BOMB,
                 valid.replace("/arm/segment_02", "\"/arm/segment_02\\nx\"", 1),
                 valid.replace("n_segments: 4", "n_segments: " + "4" * 5000),
                 valid.replace("bc: paper", "bc: 2001-13-45")]
    else:
        texts = [data.draw(st.one_of(yaml_texts(valid), st.binary(max_size=64)))]
    with tempfile.TemporaryDirectory(prefix="fuzz_yaml_") as tmp:
        f = Path(tmp) / SEG
        for text in texts:
            _write(f, text)
            try:
                seg = read_segment_file(f, n=N, index=2)
            except GainFileError as e:
                _one_line(e)
                assert SEG in str(e)
                continue
            assert (seg.segment_index, seg.n_segments) == (2, N)


def test_duplicate_keys_are_refused(base, tmp_path):
    """ROS 2's parameter parser and PyYAML would disagree on which of two equal keys wins."""
    valid = (base / SEG).read_text()
    f = tmp_path / SEG
    f.write_text(valid.replace("    k_v:", "    k_w: [0.0, 1.0, 0.0]\n    k_v:", 1))
    with pytest.raises(GainFileError, match="k_w.*duplicate"):
        read_segment_file(f, n=N, index=2)


# -- K.npz -----------------------------------------------------------------------------------------

class _Trap:
    """Unpickling this runs ``_sprung``: a K.npz object array must never be unpickled."""

    def __reduce__(self):
        return (_sprung, ())


SPRUNG = []


def _sprung():
    SPRUNG.append(True)
    return 0.0


def _npz(**arrays):
    b = io.BytesIO()
    np.savez(b, **arrays)
    return b.getvalue()


def _zip(members):
    b = io.BytesIO()
    with zipfile.ZipFile(b, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return b.getvalue()


def _npy(a):
    b = io.BytesIO()
    np.save(b, a)
    return b.getvalue()


def _encrypted_flag(npz: bytes) -> bytes:
    """``npz`` with the encryption bit set in its first central-directory entry (zipfile then
    raises RuntimeError: a byte flip the fuzzer found)."""
    i = npz.rfind(b"PK\x01\x02") + 8
    return npz[:i] + bytes([npz[i] | 1]) + npz[i + 1:]


def _npy_header_only(shape):
    """A .npy header announcing ``shape`` (float64) followed by almost no data."""
    b = io.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return b.getvalue() + bytes(64)


DTYPES = ["f8", "f4", "i8", "u1", "?", "c16", "U3", "S3", "M8[s]", "m8[s]", "V8", [("a", "f8"), ("b", "i4")]]


@st.composite
def npz_bytes(draw, K):
    """K.npz contents: a wrong name, shape or dtype, non-finite or off-band entries, a .npy or a
    zip that is not an npz, or the valid bytes truncated or with a flipped byte."""
    kind = draw(st.sampled_from(["array", "array", "entry", "name", "npy", "zip", "bytes", "bytes"]))
    if kind == "array":
        shape = draw(st.sampled_from([(), (0,), (0, 0), (1, 2), (2, 4), (3, 6), (4, 8), (4, 7), (8, 4),
                                      (4, 8, 1), (5, 10)]))
        dt = draw(st.sampled_from(DTYPES))
        a = np.zeros(shape, dtype=dt)
        if a.dtype.kind in "fc" and a.size:
            with np.errstate(over="ignore"):      # a double beyond float32 becomes inf: wanted
                a.flat[draw(st.integers(0, a.size - 1))] = draw(st.floats())
        return _npz(K=a)
    if kind == "entry":
        a = K.copy()
        a[draw(st.integers(0, N - 1)), draw(st.integers(0, 2 * N - 1))] = draw(st.floats())
        return _npz(K=a)
    if kind == "name":
        return _npz(**{draw(st.sampled_from(["k", "K1", "gain", "arr_0"])): K})
    if kind == "npy":
        return _npy(K)
    if kind == "zip":
        member = draw(st.sampled_from(["K.npy", "K", "other.npy"]))
        return _zip({member: draw(st.one_of(st.binary(max_size=64), st.just(_npy(K)[:60]),
                                            st.just(b"\x93NUMPY\x01\x00\xff\xff")))})
    good = _npz(K=K)
    op = draw(st.sampled_from(["cut", "flip", "random"]))
    if op == "cut":
        return good[:draw(st.integers(0, len(good) - 1))]
    if op == "flip":
        i = draw(st.integers(0, len(good) - 1))
        return good[:i] + bytes([good[i] ^ draw(st.integers(1, 255))]) + good[i + 1:]
    return draw(st.binary(max_size=200))


def _expect_gain_error(d):
    """read_gain_dir's result, or None after checking its error: one line, naming K.npz or (for a
    readable K.npz that the YAMLs disagree with) a segment file."""
    try:
        gs = read_gain_dir(d, n=N)
    except GainFileError as e:
        _one_line(e)
        assert "K.npz" in str(e) or ".yaml" in str(e), str(e)
        return None
    return gs


@settings(max_examples=examples(200), **FUZZ)
@given(data=st.data())
@example(data=None)
def test_read_gain_dir_npz(base, data):
    """Any K.npz content gives a GainSet equal to the YAMLs or a one-line GainFileError; an object
    array is never unpickled. ``data=None`` runs the pinned inputs."""
    with np.load(base / "K.npz") as z:
        K = z["K"].copy()
    if data is None:
        blobs = [b"", b"PK\x03\x04", _npz(K=np.zeros((0, 0))), _npy(K), _zip({"K.npy": b"junk"}),
                 _zip({"readme.txt": b"hi"}), _npz(K=K.astype(complex) + 1j), _npz(K=K.astype("U20")),
                 _npz(K=np.array([[_Trap()] * 8] * 4, dtype=object)), _npz(K=K.astype(bool)),
                 _npz(K=np.full((N, 2 * N), np.nan)), _npz(K=np.zeros((2, 4))),
                 _zip({"K.npy": _npy_header_only((10**6, 2 * 10**6))}), _zip({"K.npy": _npy_header_only((N, 2 * N))}),
                 _zip({"K": b"not an array"}), _encrypted_flag(_npz(K=K))]
    else:
        blobs = [data.draw(npz_bytes(K))]
    with _Copy(base) as d:
        for blob in blobs:
            (d / "K.npz").write_bytes(blob)
            gs = _expect_gain_error(d)
            if gs is not None:
                # Accepted: then the YAMLs (unchanged) agree with it bit for bit.
                assert gs.K.dtype == np.float64 and np.array_equal(gs.K, K)
    assert not SPRUNG, "an object array in K.npz was unpickled"


@settings(max_examples=examples(80), **FUZZ)
@given(i=st.integers(0, N - 1), j=st.integers(0, 2 * N - 1), x=st.floats(allow_nan=False, allow_infinity=False))
@example(i=1, j=1, x=np.nextafter(-10.0, 0.0))     # one ulp: the reader compares bit for bit
def test_yaml_inconsistent_with_npz(base, i, j, x):
    """An in-band change of K.npz that the YAML does not follow is refused, naming the YAML entry."""
    with np.load(base / "K.npz") as z:
        arrays = {k: z[k].copy() for k in z.files}   # the fallback rows of a format-2 set stay
    K = arrays["K"]
    band = abs(i - (j % N)) <= 1
    changed = float(K[i, j]) != x
    K[i, j] = x
    with _Copy(base) as d:
        (d / "K.npz").write_bytes(_npz(**arrays))
        try:
            read_gain_dir(d, n=N)
        except GainFileError as e:
            _one_line(e)
            assert changed
            names_yaml = f"segment_{i + 1:02d}.yaml" in str(e) and ("k_w[" in str(e) or "k_v[" in str(e))
            if any(k.startswith("fallback") for k in arrays):
                # Format 2: K is also held to the fallback rows (their ends equal the nominal rows,
                # every entry within k_max), and those checks of K.npz come before the YAMLs.
                assert names_yaml or ("K.npz" in str(e) and any(w in str(e) for w in (
                    "outside the tridiagonal band", "exceeds the bound", "must equal its nominal row"))), str(e)
            elif band:
                assert names_yaml, str(e)
            else:
                assert "outside the tridiagonal band" in str(e)
            return
    assert not changed


# -- report.json and the whole check ---------------------------------------------------------------

@st.composite
def report_texts(draw, valid: dict):
    kind = draw(st.sampled_from(["edit", "edit", "edit", "text"]))
    if kind == "edit":
        rep = copy.deepcopy(valid)
        for _ in range(draw(st.integers(1, 3))):
            key = draw(st.one_of(st.sampled_from(sorted(rep)), st.sampled_from(["params", "objective"])))
            if draw(st.booleans()) and key in rep and isinstance(rep[key], dict) and rep[key]:
                sub = draw(st.sampled_from(sorted(rep[key])))
                rep[key][sub] = draw(dumpable_values)
            elif draw(st.integers(0, 3)) == 0:
                rep.pop(key, None)
            else:
                rep[key] = draw(dumpable_values)
        if draw(st.integers(0, 9)) == 0:
            rep = draw(dumpable_values)
        return json.dumps(rep)
    text = json.dumps(valid)
    return draw(st.one_of(st.just(text[:draw(st.integers(0, len(text) - 1))]), st.binary(max_size=32),
                          st.sampled_from(["", "null", "[]", "NaN", "[" * 100000, "1" * 5000, "{\"n\": 4,"])))


@pytest.mark.filterwarnings("ignore::common.errors.ModelWarning")    # fuzzed beam parameters
@settings(max_examples=examples(100), **FUZZ)
@given(data=st.data())
@example(data=None)
def test_check_with_corrupt_report(base, data):
    """The whole check on a corrupt report.json raises only SoftArmError, on one line (values from
    report.json are quoted unabridged). ``data=None`` runs the pinned inputs."""
    valid = json.loads((base / "report.json").read_text())
    if data is None:
        texts = ["[" * 100000, "{}", json.dumps(dict(valid, rate_hz="fast")), json.dumps(dict(valid, params=[])),
                 json.dumps(dict(valid, n="4")), json.dumps(dict(valid, objective={"dt": "x"})),
                 json.dumps(dict(valid, objective={"weights": 5})), json.dumps(dict(valid, damping=None)),
                 json.dumps(dict(valid, params=dict(valid["params"], E="5000"))),
                 json.dumps(dict(valid, objective=dict(valid["objective"], dt=-1.0))),
                 json.dumps(dict(valid, objective=dict(valid["objective"], delay="no"))),
                 json.dumps(dict(valid, params={"\r": None}))]          # a newline in the named entry
    else:
        texts = [data.draw(report_texts(valid))]
    with _Copy(base) as d:
        for text in texts:
            _write(d / "report.json", text)
            try:
                check(d)
            except SoftArmError as e:
                _one_line(e, short=False)


# -- the command line -------------------------------------------------------------------------------

CORRUPTIONS = {
    "yaml_binary": lambda d: (d / SEG).write_bytes(b"\xff\xfe\x00\x81garbage"),
    "yaml_duplicate": lambda d: (d / SEG).write_text((d / SEG).read_text().replace(
        "    k_v:", "    k_w: [0.0, 1.0, 0.0]\n    k_v:", 1)),
    "npz_truncated": lambda d: (d / "K.npz").write_bytes((d / "K.npz").read_bytes()[:100]),
    "npz_empty_K": lambda d: (d / "K.npz").write_bytes(_npz(K=np.zeros((0, 0)))),
    "report_deep": lambda d: (d / "report.json").write_text("[" * 100000),
    "report_rate": lambda d: (d / "report.json").write_text(
        json.dumps(dict(json.loads((d / "report.json").read_text()), rate_hz="fast"))),
}


@pytest.mark.parametrize("case", sorted(CORRUPTIONS))
def test_cli_check_exits_2_with_one_line(base, tmp_path, case):
    """``python -m synthesis check`` on a corrupt directory: exit 2, one line on stderr, no traceback."""
    d = tmp_path / "g"
    shutil.copytree(base, d)
    CORRUPTIONS[case](d)
    p = subprocess.run([sys.executable, "-m", "synthesis", "check", str(d)], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in p.stderr, p.stderr
    assert str(d) in lines[0]
    assert p.stdout == ""
