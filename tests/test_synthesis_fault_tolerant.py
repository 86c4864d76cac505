"""Fault tolerance: the degraded-loop mapping, the fallback-row format, the design and the check."""

import json

import numpy as np
import pytest
import yaml

from arm.degraded import dropped_terms_rows, row_band_in_force, row_kind, rows_in_force
from common.errors import GainFileError, StructureError
from sim.params import ModelSpec
from synthesis.__main__ import main
from synthesis.fault_tolerant import fallback_entries, scenario_excess
from synthesis.gains import read_gain_dir, segment_from_params, write_gain_dir
from synthesis.sampled import spectral_radius_delay, spectral_radius_one_dead
from synthesis.scenarios import TARGET_RHO, Scenario, ScenarioModels, scenario_set
from synthesis.structure import check_fallback, structure_mask

N = 6
FAST = ["--maxiter", "60", "--starts", "0"]


def _random_set(n, seed=0):
    rng = np.random.default_rng(seed)
    K = np.where(structure_mask(n), -rng.uniform(0.5, 3.0, (n, 2 * n)), 0.0)
    fb = dropped_terms_rows(K)
    for key in ("fallback_left", "fallback_right", "fallback_both"):
        for i in range(2, n):
            cols = fallback_entries(n, key, i)
            fb[key][i - 1, cols] = -rng.uniform(0.5, 3.0, len(cols))
    fb["fallback_right"][0] = -rng.uniform(0.5, 3.0, 2 * n) * structure_mask(n)[0]
    fb["fallback_right"][0, [1, n + 1]] = 0.0
    fb["fallback_left"][n - 1] = -rng.uniform(0.5, 3.0, 2 * n) * structure_mask(n)[n - 1]
    fb["fallback_left"][n - 1, [n - 2, 2 * n - 2]] = 0.0
    fb["fallback_both"][0] = fb["fallback_right"][0]
    fb["fallback_both"][n - 1] = fb["fallback_left"][n - 1]
    fb["fallback_left"][0] = K[0]
    fb["fallback_right"][n - 1] = K[n - 1]
    return K, fb


def test_degraded_mapping_ends_and_pairs():
    n = 5
    K, fb = _random_set(n)
    check_fallback(K, fb, 10.0)
    assert row_kind(1, n, {2}) == "right_lost" and row_kind(3, n, {2}) == "left_lost"
    assert row_kind(3, n, {2, 4}) == "both_lost" and row_kind(1, n, {1}) == "dead"
    Ks = rows_in_force(K, {1}, fb)                # first segment dead: only segment 2 changes
    assert np.all(Ks[0] == 0) and np.all(Ks[1] == fb["fallback_left"][1]) and np.all(Ks[2:] == K[2:])
    Ks = rows_in_force(K, {n}, fb)                # last segment dead: only segment N-1 changes
    assert np.all(Ks[n - 1] == 0) and np.all(Ks[n - 2] == fb["fallback_right"][n - 2])
    assert np.all(Ks[: n - 2] == K[: n - 2])
    Ks = rows_in_force(K, {2, 4}, fb)
    assert np.all(Ks[2] == fb["fallback_both"][2]) and np.all(Ks[0] == fb["fallback_right"][0])
    assert np.all(Ks[4] == fb["fallback_left"][4])
    assert np.all(rows_in_force(K, (), fb) == K)
    # format 1 (no fallback rows): the loop of spectral_radius_one_dead
    spec = ModelSpec(n=n)
    m = ScenarioModels(spec, 0.01)
    worst = max(m.rho(Scenario(f"dead {j}", "dead", (j,)), K, None) for j in range(1, n + 1))
    assert worst == pytest.approx(spectral_radius_one_dead(m.ab(), K, 0.01)[0], abs=1e-12)
    assert m.rho(Scenario("delay", "delay"), K) == pytest.approx(spectral_radius_delay(m.ab(), K, 0.01), abs=1e-12)
    # one segment's view, ends included
    bands = {"nominal": ([0.0, -1.0, -2.0], [0.0, -3.0, -4.0]), "right_lost": ([0.0, -5.0, 0.0], [0.0, -6.0, 0.0])}
    assert row_band_in_force(bands, True, False) == ([0.0, -5.0, 0.0], [0.0, -6.0, 0.0])
    assert row_band_in_force({"nominal": bands["nominal"]}, True, False) == ([0.0, -1.0, 0.0], [0.0, -3.0, 0.0])


def test_eigenvalue_gradient_matches_finite_differences():
    n = 5
    spec = ModelSpec(n=n)
    m = ScenarioModels(spec, 0.01)
    K, fb = _random_set(n, seed=3)
    for scn in (Scenario("dead 3 E x2", "dead", (3,), 2.0), Scenario("delay", "delay")):
        v, G, rho = scenario_excess(m, scn, K, fb, target=0.5)
        assert v > 0
        if scn.dead:
            entries = [("fallback_right", 1, c) for c in fallback_entries(n, "fallback_right", 2)]
            entries += [("fallback_left", 3, c) for c in fallback_entries(n, "fallback_left", 4)]
        else:
            entries = [(None, r, c) for r, c in zip(*np.nonzero(structure_mask(n)))][::3]
        for key, r, c in entries:
            h = 1e-6
            vals = []
            for d in (h, -h):
                K2, fb2 = K.copy(), {k: x.copy() for k, x in fb.items()}
                (K2 if key is None else fb2[key])[r, c] += d
                vals.append(scenario_excess(m, scn, K2, fb2, target=0.5)[0])
            fd = (vals[0] - vals[1]) / (2 * h)
            assert G[r, c] == pytest.approx(fd, rel=1e-4, abs=1e-8), (scn.name, key, r, c)


def test_validator_refuses_nonzero_entry_for_the_lost_neighbour(tmp_path):
    n = 5
    K, fb = _random_set(n)
    bad = {k: v.copy() for k, v in fb.items()}
    bad["fallback_left"][2, 1] = -0.5                        # segment 3 without segment 2 uses w_2
    with pytest.raises(StructureError, match=r"fallback_left\[3,2\].*lost neighbour 2"):
        check_fallback(K, bad)
    bad = {k: v.copy() for k, v in fb.items()}
    bad["fallback_both"][0] = K[0]                         # end convention
    with pytest.raises(StructureError, match="fallback_both"):
        check_fallback(K, bad)
    with pytest.raises(StructureError, match="k_max"):
        check_fallback(K, fb, k_max=1.0)
    with pytest.raises(GainFileError):
        write_gain_dir(tmp_path / "g", K, model_hash="sha256:" + "0" * 64, bc="paper", rate_hz=100.0,
                       method="x", gamma_objective=1.0, gamma_paper_plant=1.0, report={}, fallback=bad)
    out = write_gain_dir(tmp_path / "g", K, model_hash="sha256:" + "0" * 64, bc="paper", rate_hz=100.0,
                         method="x", gamma_objective=1.0, gamma_paper_plant=1.0, report={"k_max": 10.0},
                         fallback=fb, k_max=10.0)
    doc = yaml.safe_load((out / "segment_03.yaml").read_text())
    p = doc["/arm/segment_03"]["ros__parameters"]
    assert p["format_version"] == 2 and p["k_w_left_lost"][0] == 0.0 and p["k_v_both_lost"][2] == 0.0
    p = dict(p)
    p["k_v_right_lost"] = [p["k_v_right_lost"][0], p["k_v_right_lost"][1], 0.25]
    with pytest.raises(GainFileError, match=r"k_v_right_lost\[2\]"):
        segment_from_params(p, "segment_3")
    p1 = {k: v for k, v in doc["/arm/segment_03"]["ros__parameters"].items() if "lost" not in k}
    p1["format_version"] = 1
    assert segment_from_params(p1, "fmt1").fallback is None          # format 1 still loads
    gs = read_gain_dir(out, n=n)
    assert gs.format_version == 2 and np.array_equal(gs.fallback["fallback_both"], fb["fallback_both"])


@pytest.fixture(scope="module")
def ft_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ft") / "g6"
    assert main(["--n", str(N), "--method", "fault_tolerant", "--out", str(out), "--quiet", "--no-figures"]
                + FAST) == 0
    return out


def test_design_n6_meets_every_required_scenario(ft_dir):
    with np.load(ft_dir / "K.npz") as z:
        K = z["K"]
        fb = {k: z[k] for k in ("fallback_left", "fallback_right", "fallback_both")}
    check_fallback(K, fb, 10.0)
    spec = ModelSpec(n=N)
    m = ScenarioModels(spec, 0.01)
    scns = scenario_set(N)
    assert len(scns) == 3 + 1 + 3 * N
    rhos = {s.name: m.rho(s, K, fb) for s in scns}              # recomputed from the written K.npz
    assert max(rhos.values()) <= TARGET_RHO
    rep = json.loads((ft_dir / "report.json").read_text())
    assert rep["format_version"] == 2 and rep["method"] == "fault_tolerant"
    assert rep["fault_tolerance"]["required_ok"] and rep["e_range"] == [0.5, 2.0]
    for row in rep["scenarios"]:
        assert row["rho"] == pytest.approx(rhos[row["name"]], abs=1e-12)
    # the benefit: without reconfiguration some single failure is unstable at this N
    assert rep["fault_tolerance"]["worst_required_no_reconfig"]["rho"] > 1.0
    assert rep["fault_tolerance"]["tip_settling_vs_reference"] <= 1.2


def test_check_passes_and_refuses_tampered_set(ft_dir, tmp_path, capsys):
    assert main(["check", str(ft_dir)]) == 0
    out = capsys.readouterr().out
    assert "fallback rows" in out and "worst required" in out and "one dead with fallback rows" in out
    # the same K with the fallback rows replaced by the dropped-term rows (a valid format-2 set that
    # fails a single failure), its report without the recorded scenario table
    gs = read_gain_dir(ft_dir)
    rep = dict(gs.report)
    rep.pop("scenarios")
    rep.pop("pairs", None)
    rep.pop("radii")          # recorded from the scenario table, which this report no longer has
    seg = gs.segments[0]
    bad = tmp_path / "tampered"
    write_gain_dir(bad, gs.K, model_hash=seg.model_hash, bc=seg.bc, rate_hz=seg.control_rate_hz,
                   method=seg.method, gamma_objective=seg.gamma_objective, gamma_paper_plant=seg.gamma_paper_plant,
                   report=rep, fallback=dropped_terms_rows(gs.K), k_max=10.0)
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scenario 'dead" in err[0] and "fallback rows" in err[0]
    # a format-1 set of the same K passes with one warning naming its worst scenario
    f1 = tmp_path / "format1"
    write_gain_dir(f1, gs.K, model_hash=seg.model_hash, bc=seg.bc, rate_hz=seg.control_rate_hz,
                   method=seg.method, gamma_objective=seg.gamma_objective, gamma_paper_plant=seg.gamma_paper_plant,
                   report=rep)
    assert main(["check", str(f1)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("warning:") and "worst scenario 'dead" in err[0]
    # a recorded figure that does not match is refused
    rep2 = json.loads((ft_dir / "report.json").read_text())
    rep2["scenarios"][5]["rho"] += 1e-6
    t2 = tmp_path / "t2"
    write_gain_dir(t2, gs.K, model_hash=seg.model_hash, bc=seg.bc, rate_hz=seg.control_rate_hz,
                   method=seg.method, gamma_objective=seg.gamma_objective, gamma_paper_plant=seg.gamma_paper_plant,
                   report=rep2, fallback=gs.fallback, k_max=10.0)
    assert main(["check", str(t2)]) == 2
    assert "differs from the value recomputed" in capsys.readouterr().err


def test_check_full_and_e_range_flag(ft_dir, tmp_path, capsys):
    assert main(["check", str(ft_dir), "--full"]) == 0
    out = capsys.readouterr().out
    assert "worst pair" in out and "without reconfiguration" in out
    assert main(["--n", "4", "--method", "fault_tolerant", "--E-range", "2,0.5", "--out", str(tmp_path / "x"),
                 "--quiet"]) == 2
    assert "E-range" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_refusal_hint_names_rate_and_damping():
    from synthesis.fault_tolerant import LIMITS, limit_hint
    n = min(LIMITS)
    h = limit_hint(ModelSpec(n=n), 100.0, 10.0)
    assert h.startswith("one exists with --rate ") and "--damping" in h and "\n" not in h
    assert "grid N=" in limit_hint(ModelSpec(n=n - 1), 100.0, 10.0)
    assert limit_hint(ModelSpec(n=n, bc="clamped"), 100.0, 10.0) is None      # outside the grid's model
    assert limit_hint(ModelSpec(n=n), 100.0, 5.0) is None


def test_scenario_settling_has_three_states_in_the_report_and_check_full(ft_dir, tmp_path, capsys):
    rep = json.loads((ft_dir / "report.json").read_text())
    rows = rep["scenarios"]
    for r in rows:
        for suffix in ("", "_no_reconfig"):
            status = r["settling_status" + suffix]
            assert (r[f"tip_settling{suffix}_s"] is not None) == (status == "settled")
            assert (status == "unstable") == (r["rho" + suffix] >= 1.0)
    # without reconfiguration some single failure is unstable at this N: no time, no effort
    assert any(r["settling_status_no_reconfig"] == "unstable" and r["max_abs_u_no_reconfig"] is None for r in rows)
    assert rep["fault_tolerance"]["worst_tip_settling_no_reconfig"]["settling_status"] == "unstable"
    assert main(["check", str(ft_dir), "--full"]) == 0
    assert "worst post-failure settling" in capsys.readouterr().out
    gs = read_gain_dir(ft_dir)
    seg = gs.segments[0]

    def written(name, report):
        d = tmp_path / name
        write_gain_dir(d, gs.K, model_hash=seg.model_hash, bc=seg.bc, rate_hz=seg.control_rate_hz,
                       method=seg.method, gamma_objective=seg.gamma_objective,
                       gamma_paper_plant=seg.gamma_paper_plant, report=report, fallback=gs.fallback, k_max=10.0)
        return str(d)
    # a recorded status that does not match is refused
    wrong = json.loads(json.dumps(rep))
    r = next(r for r in wrong["scenarios"] if r["settling_status_no_reconfig"] == "unstable")
    r["settling_status_no_reconfig"] = "not settled"
    assert main(["check", written("wrong", wrong), "--full"]) == 2
    assert "settling_status_no_reconfig" in capsys.readouterr().err
    # a report from before the status keys (the horizon for a loop that did not settle) still passes
    old = json.loads(json.dumps(rep))
    for r in old["scenarios"]:
        for suffix in ("", "_no_reconfig"):
            if r.pop("settling_status" + suffix) != "settled":
                r[f"tip_settling{suffix}_s"], r["max_abs_u" + suffix] = 20.0, 1e300
        r.pop("horizon_s")
    assert main(["check", written("old", old), "--full"]) == 0
