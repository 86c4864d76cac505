"""Post-failure settling of the fault scenarios in the project's three states (settled, not settled
within the horizon, unstable), in the scenario table, its worst rows and the printed table."""

import json

import numpy as np
import pytest

from sim.params import ModelSpec
from sim.simulate import paper_initial_condition, tip_settling_time
from synthesis.evaluation import fault_tolerance
from synthesis.fault_tables import scenario_row
from synthesis.scenarios import (SCENARIO_HORIZON_S, ScenarioModels, scenario_set, scenario_table, settling_order,
                                 worst_settling)

N = 4
DT = 0.01


@pytest.fixture(scope="module")
def models():
    return ScenarioModels(ModelSpec(n=N), DT)


def _diag(kw, kv):
    return -np.hstack([kw * np.eye(N), kv * np.eye(N)])


def test_a_settling_loop_reports_the_time_of_the_one_definition(models):
    scn = scenario_set(N, (0.5, 2.0))[0]
    K = _diag(3.0, 3.0)
    r = models.response(scn, K)
    assert r["settling_status"] == "settled" and r["horizon_s"] == SCENARIO_HORIZON_S
    # the same number as sim.simulate.tip_settling_time of the loop's own samples
    Acl = models.closed_loop(scn, K)[0]
    X = [paper_initial_condition(models.spec)]
    for _ in range(int(round(SCENARIO_HORIZON_S / DT))):
        X.append(Acl @ X[-1])
    X = np.array(X)
    assert r["tip_settling_s"] == tip_settling_time(DT * np.arange(len(X)), X[:, N - 1])
    assert 0 < r["tip_settling_s"] < SCENARIO_HORIZON_S
    assert r["max_abs_u"] == pytest.approx(np.abs(X @ K.T).max())


def test_a_stable_loop_that_has_not_settled_is_not_given_the_horizon_as_its_time(models):
    scn = scenario_set(N, (0.5, 2.0))[0]
    r = models.response(scn, _diag(3.0, 3.0), T=0.5)
    assert r == {"settling_status": "not settled", "tip_settling_s": None, "horizon_s": 0.5,
                 "max_abs_u": pytest.approx(3.0)}


def test_an_unstable_loop_has_no_settling_time_and_no_effort(models):
    scn = scenario_set(N, (0.5, 2.0))[0]
    K = np.hstack([5.0 * np.eye(N), np.zeros((N, N))])       # positive position feedback
    assert models.rho(scn, K) > 1.0
    r = models.response(scn, K)
    assert r["settling_status"] == "unstable" and r["tip_settling_s"] is None and r["max_abs_u"] is None


def test_worst_settling_orders_settled_by_time_then_not_settled_then_unstable():
    rows = [{"name": "a", "settling_status": "settled", "tip_settling_s": 3.0, "horizon_s": 20.0},
            {"name": "b", "settling_status": "settled", "tip_settling_s": 7.0, "horizon_s": 20.0}]
    assert worst_settling(rows)["name"] == "b"
    rows.append({"name": "c", "settling_status": "not settled", "tip_settling_s": None, "horizon_s": 20.0})
    assert worst_settling(rows) == {"name": "c", "settling_status": "not settled", "tip_settling_s": None,
                                    "horizon_s": 20.0}
    rows.append({"name": "d", "settling_status": "unstable", "tip_settling_s": None, "horizon_s": 20.0})
    assert worst_settling(rows)["name"] == "d"
    assert settling_order("settled", 19.9) < settling_order("not settled", None) < settling_order("unstable", None)


def test_scenario_rows_carry_a_status_for_each_column(models):
    # no fallback rows: a dead segment's loop drops the lost terms; with the tip segment dead the tip
    # is not actuated and does not settle within the horizon
    K = _diag(1.0, 3.0)
    tab = scenario_table(models, K, None, scenario_set(N, (0.5, 2.0)))
    statuses = {r["name"]: r["settling_status"] for r in tab}
    assert statuses["dead 4"] == "not settled" and statuses["nominal"] == "settled"
    for r in tab:
        for suffix in ("", "_no_reconfig"):
            status, ts = r["settling_status" + suffix], r[f"tip_settling{suffix}_s"]
            assert status in ("settled", "not settled", "unstable")
            assert (ts is not None) == (status == "settled")
            assert (r["max_abs_u" + suffix] is None) == (status == "unstable")
            assert (status == "unstable") == (r["rho" + suffix] >= 1.0)
        assert r["horizon_s"] == SCENARIO_HORIZON_S


def test_fault_tolerance_reports_the_worst_settling_in_three_states():
    spec = ModelSpec(n=N)
    K = np.hstack([5.0 * np.eye(N), np.zeros((N, N))])
    ft = fault_tolerance(spec, K, None)
    for key in ("worst_tip_settling", "worst_tip_settling_no_reconfig"):
        assert ft[key]["settling_status"] == "unstable" and ft[key]["tip_settling_s"] is None
    ft = fault_tolerance(spec, _diag(3.0, 3.0), None)
    assert ft["worst_tip_settling"] == {"name": "dead 4", "settling_status": "not settled", "tip_settling_s": None,
                                        "horizon_s": SCENARIO_HORIZON_S}


def test_the_printed_table_says_not_settled_and_unstable_instead_of_a_number(tmp_path):
    def scn(name, kind, status, ts, status0, ts0, rho0):
        return {"name": name, "kind": kind, "e_factor": 1.0, "rho_no_reconfig": rho0, "settling_status": status,
                "tip_settling_s": ts, "settling_status_no_reconfig": status0, "tip_settling_no_reconfig_s": ts0,
                "horizon_s": 20.0}
    sc = [scn("nominal", "nominal", "settled", 0.4, "settled", 0.4, 0.97),
          scn("dead 1", "dead", "not settled", None, "unstable", None, 1.01),
          scn("dead 2", "dead", "settled", 6.0, "settled", 2.0, 0.99)]
    rep = {"n": 4, "rate_hz": 100.0, "damping": 0.0, "tip_settling_s": 0.4, "settling_status": "settled",
           "horizon_s": 20.0, "wall_time_s": 1.0, "scenarios": sc,
           "options": {"settle_design_wall_time_s": 0.5, "fault_tolerant": {"wall_time_s": 0.5}},
           "fault_tolerance": {"worst_required": {"name": "dead 1", "rho": 0.998},
                               "worst_required_no_reconfig": {"name": "dead 1", "rho": 1.01},
                               "tip_settling_reference_s": 0.4,
                               "worst_tip_settling": worst_settling(sc),
                               "worst_tip_settling_no_reconfig": worst_settling(sc, "_no_reconfig")}}
    (tmp_path / "report.json").write_text(json.dumps(rep))
    cells = [c.strip() for c in scenario_row(tmp_path).split("|")]
    assert cells[7] == "0.40 / 0.40"
    assert cells[8] == "unstable (1)"                         # before: dead 1 unstable, nothing else > 5 s
    assert cells[9] == "not settled within 20 s (2)"          # after: dead 1 not settled, dead 2 at 6 s
