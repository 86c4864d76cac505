"""The node parameter schema, the three states of a settling figure, the divergence bound and the hint."""

import math

import numpy as np
import pytest

from arm.node_params import SEGMENT_PARAMS, SIMULATOR_PARAMS, defaults, validate, validate_all
from common.errors import ParameterError, UnstableLoopError
from sim.params import ModelSpec
from sim.simulate import settling, settling_text
from sim.stepper import BeamStepper

BAD = [
    (SEGMENT_PARAMS, "neighbour_timeout_s", -1.0), (SEGMENT_PARAMS, "neighbour_timeout_s", 0.0),
    (SEGMENT_PARAMS, "ready_resend_s", 0.0), (SEGMENT_PARAMS, "log_throttle_s", -3.0),
    (SEGMENT_PARAMS, "u_max", 0.0), (SEGMENT_PARAMS, "u_max", math.nan), (SEGMENT_PARAMS, "u_max", -math.inf),
    (SEGMENT_PARAMS, "stats_file", 3), (SIMULATOR_PARAMS, "command_timeout_s", 0.0),
    (SIMULATOR_PARAMS, "command_timeout_s", math.inf), (SIMULATOR_PARAMS, "start_timeout_s", -1.0),
    (SIMULATOR_PARAMS, "marker_every", -1), (SIMULATOR_PARAMS, "marker_every", 2.5),
    (SIMULATOR_PARAMS, "kick_amplitude", math.nan), (SIMULATOR_PARAMS, "kick_amplitude", 1e9),
    (SIMULATOR_PARAMS, "mode", "fast"), (SIMULATOR_PARAMS, "bc", "hinged"), (SIMULATOR_PARAMS, "w_max", 0.0),
    (SIMULATOR_PARAMS, "expect_recorder", 1), (SIMULATOR_PARAMS, "n_segments", True),
    (SIMULATOR_PARAMS, "x0", ["a"]), (SIMULATOR_PARAMS, "x0", [math.inf]), (SIMULATOR_PARAMS, "E", 0.0),
]


@pytest.mark.parametrize("schema,name,value", BAD)
def test_a_bad_value_is_one_line_naming_it(schema, name, value):
    with pytest.raises(ParameterError) as e:
        validate(schema, name, value, "/arm/x: ")
    msg = str(e.value)
    assert msg.startswith(f"/arm/x: {name}=") and "\n" not in msg


def test_defaults_validate_and_types_convert():
    for schema in (SEGMENT_PARAMS, SIMULATOR_PARAMS):
        assert validate_all(schema, {}) == defaults(schema)
        for p in schema:
            assert p.description and (p.kind in ("str", "bool", "float_array") or p.constraint())
    v = validate_all(SEGMENT_PARAMS, {"neighbour_timeout_s": 1, "u_max": math.inf})
    assert isinstance(v["neighbour_timeout_s"], float) and v["u_max"] == math.inf
    assert validate(SIMULATOR_PARAMS, "marker_every", 4.0) == 4
    with pytest.raises(ParameterError, match="not a parameter"):
        validate_all(SEGMENT_PARAMS, {"neighbor_timeout_s": 1.0})


def test_settling_has_three_states():
    t = np.linspace(0, 10, 1001)
    d = settling(t, np.exp(-t) * np.cos(5 * t))
    assert d["settling_status"] == "settled" and 0 < d["tip_settling_s"] < 4
    assert settling_text(d) == f"{d['tip_settling_s']:.2f} s"
    d = settling(t, np.cos(t))
    assert d == {"settling_status": "not settled", "tip_settling_s": None, "horizon_s": 10.0}
    assert settling_text(d) == "not settled within 10 s"
    d = settling(t, np.exp(t))
    assert d["settling_status"] == "not settled"
    w = np.exp(t)
    w[-1] = np.inf
    assert settling(t, w)["settling_status"] == "unstable"
    d = settling(t, np.exp(-t), unstable=True)
    assert d["tip_settling_s"] is None and settling_text(d) == "unstable"


def test_stepper_flags_divergence_past_w_max():
    n = 3
    Ad = 1.5 * np.eye(2 * n)              # every step multiplies the state by 1.5
    Bd = np.zeros((2 * n, n))
    x0 = np.r_[np.ones(n), np.zeros(n)]
    b = BeamStepper(Ad, Bd, x0, 1, 0.0, w_max=10.0)
    k_cross = int(np.ceil(np.log(10.0) / np.log(1.5)))    # 1.5^k > 10 first at k = 6
    for _ in range(10):
        b.step(np.zeros(n))
    assert b.diverged_at == k_cross and b.max_abs_w() > 10.0
    b2 = BeamStepper(np.eye(2 * n), Bd, x0, 1, 0.0, w_max=10.0)
    for _ in range(10):
        b2.step(np.zeros(n))
    assert b2.diverged_at is None
    with pytest.raises(ParameterError, match="w_max"):
        BeamStepper(Ad, Bd, x0, 1, 0.0, w_max=0.0)


def test_evaluate_reports_an_unstable_loop_without_nan():
    from synthesis.evaluation import loop_response
    spec = ModelSpec(n=4)
    K = -4000.0 * np.hstack([np.eye(4), np.eye(4)])        # far beyond what 100 Hz allows
    r = loop_response(spec, K, 0.01)
    assert r["settling_status"] == "unstable" and r["tip_settling_s"] is None and r["max_abs_u"] is None
    r = loop_response(spec, -np.hstack([np.eye(4), np.eye(4)]), 0.01)
    assert r["settling_status"] in ("settled", "not settled") and math.isfinite(r["max_abs_u"])


def test_unstable_refusal_names_a_setting_it_designed_and_checked(tmp_path):
    """alg1 at N = 4 is unstable at 100 Hz; the default method at the same rate is not, and the
    message says so with the figures of the design it made."""
    from synthesis.defaults import DEFAULT_METHOD
    from synthesis.run import run
    with pytest.raises(UnstableLoopError) as e:
        run(ModelSpec(n=4), tmp_path / "g", method="alg1", figures=False)
    msg = str(e.value)
    assert "\n" not in msg and f"--method {DEFAULT_METHOD} --rate 100 " in msg and "designed and checked" in msg
    rho = float(msg.split("designed and checked: ")[1].split(" at 100 Hz")[0].split()[-1])
    assert rho < 1.0
    assert not (tmp_path / "g").exists()
