"""What the synthesis tool prints and records says what it is: the history's fields, converged, the radii."""

import json

import numpy as np
import pytest

from sim.params import ModelSpec
from synthesis.__main__ import main
from synthesis.nonsmooth import GainMap, HinfObjective, minimise
from synthesis.plant import paper_plant
from synthesis.result import HISTORY_QUANTITIES, HistoryEntry
from synthesis.sampled import SettlingObjective, spectral_radius_one_dead
from synthesis.scenarios import RADIUS_LOOPS, ScenarioModels, scenario_set

N = 6


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab") / "g6"
    assert main(["--n", str(N), "--out", str(out), "--quiet", "--maxiter", "40", "--starts", "1"]) == 0
    return out, json.loads((out / "report.json").read_text())


def test_history_fields_are_named_after_their_content(design):
    _, rep = design
    h = rep["history"]
    assert h and all("gamma_certified" not in e and "gamma_lmi" not in e for e in h)   # the settle stage has no gamma
    assert all({"settling_cost", "settling_cost_ratio", "start"} <= set(e) for e in h)
    assert set(rep["history_fields"]) - {"note"} == {"settling_cost", "settling_cost_ratio"}
    # the ratio is J / J(start of that start): J over the ratio is one constant per start
    for st in {e["start"] for e in h}:
        scale = [e["settling_cost"] / e["settling_cost_ratio"] for e in h if e["start"] == st]
        assert np.ptp(scale) <= 1e-9 * scale[0]


def test_converged_only_when_the_optimiser_says_so(design):
    _, rep = design
    # 40 iterations per start is far below what L-BFGS-B needs here: the limit stopped it
    assert rep["converged"] is False
    assert "ITERATIONS REACHED LIMIT" in rep["message"] and "start 0" in rep["message"]
    assert all(s["converged"] is False for s in rep["options"]["starts_stopped"])


def test_converged_true_when_the_test_passes():
    obj = HinfObjective.from_plant(paper_plant(ModelSpec(n=4)), GainMap(4))
    res = minimise(obj, 10.0, n_random=0, maxiter=2000)
    stops = res.options["starts_stopped"]
    assert res.converged == all(s["converged"] for s in stops)
    assert res.converged, res.message            # a small problem converges well before 2000 iterations
    assert all("gamma_search" in h.to_dict() and "gamma_certified" not in h.to_dict() for h in res.history)


def test_history_entry_round_trips_and_drops_nan():
    e = HistoryEntry(3, "P", 1.5, 1.2, 0.1)
    assert e.to_dict() == {"iteration": 3, "step": "P", "gamma_lmi": 1.5, "gamma_certified": 1.2,
                           "wall_time_s": 0.1}
    assert HistoryEntry(**e.to_dict()) == e
    s = HistoryEntry(1, "settle-cost-start0", wall_time_s=0.2, start=0, settling_cost=4.0, settling_cost_ratio=0.5)
    assert set(s.to_dict()) == {"iteration", "step", "start", "settling_cost", "settling_cost_ratio", "wall_time_s"}
    assert set(HISTORY_QUANTITIES) >= {"gamma_lmi", "gamma_certified", "gamma_search", "settling_cost"}


def test_settling_history_values():
    spec = ModelSpec(n=4)
    obj = SettlingObjective(spec, 0.01, GainMap(4))
    res = minimise(obj, 10.0, n_random=0, maxiter=5)
    for h in res.history:
        assert h.settling_cost == pytest.approx(h.settling_cost_ratio * obj.scale, rel=1e-12)


def test_report_radii_say_which_loop(design):
    out, rep = design
    r = rep["radii"]
    assert set(r) == set(RADIUS_LOOPS)
    assert r["nominal"]["rho"] == rep["spectral_radius_zoh"]
    assert r["delay"]["rho"] == rep["spectral_radius_zoh_delay"]
    with np.load(out / "K.npz") as z:
        K = z["K"]
        fb = {k: z[k] for k in ("fallback_left", "fallback_right", "fallback_both")}
    spec = ModelSpec(n=N)
    worst, seg = spectral_radius_one_dead(spec, K, 0.01)
    assert r["one_dead_no_fallback_rows"] == {"rho": worst, "scenario": f"dead {seg}",
                                              "loop": RADIUS_LOOPS["one_dead_no_fallback_rows"]}
    m = ScenarioModels(spec, 0.01)
    dead1 = {s.name: m.rho(s, K, fb) for s in scenario_set(N) if s.kind == "dead" and s.e_factor == 1.0}
    name = max(dead1, key=dead1.get)
    assert r["one_dead_fallback_rows"]["scenario"] == name
    assert r["one_dead_fallback_rows"]["rho"] == pytest.approx(dead1[name], abs=1e-12)
    assert r["worst_required"]["rho"] == rep["fault_tolerance"]["worst_required"]["rho"]


def test_check_labels_each_radius_and_catches_a_wrong_one(design, tmp_path, capsys):
    out, rep = design
    assert main(["check", str(out)]) == 0
    line = capsys.readouterr().out
    r = rep["radii"]
    for label, key in (("nominal", "nominal"), ("one dead with fallback rows", "one_dead_fallback_rows"),
                       ("one dead without fallback rows", "one_dead_no_fallback_rows"), ("delay", "delay"),
                       ("E range", "e_range"), ("worst required", "worst_required")):
        assert f"{label} {r[key]['rho']:.6f}" in line, (label, line)
    assert "rho_one_dead" not in line
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    rep2 = dict(rep)
    rep2["radii"] = json.loads(json.dumps(rep["radii"]))
    rep2["radii"]["one_dead_fallback_rows"]["rho"] += 1e-4
    (bad / "report.json").write_text(json.dumps(rep2))
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "radii one_dead_fallback_rows" in err and len(err.strip().splitlines()) == 1


def test_one_dead_without_fallback_rows_is_named_so(design, tmp_path, capsys):
    out, rep = design
    with np.load(out / "K.npz") as z:
        worst, seg = spectral_radius_one_dead(ModelSpec(n=N), z["K"], 0.01)
    assert rep["spectral_radius_one_dead_no_fallback_rows"] == worst
    assert rep["one_dead_no_fallback_rows_worst_segment"] == seg
    # the former names, kept one release (CHANGELOG.md), hold the same figures
    assert rep["spectral_radius_one_dead"] == worst and rep["one_dead_worst_segment"] == seg
    import shutil
    for key, variant in (("spectral_radius_one_dead_no_fallback_rows", "new"), ("spectral_radius_one_dead", "old"),
                         (None, "old key alone")):
        bad = tmp_path / variant.replace(" ", "_")
        shutil.copytree(out, bad)
        rep2 = dict(rep)
        if key is None:          # a set written before the rename: the former key alone is checked
            del rep2["spectral_radius_one_dead_no_fallback_rows"]
            rep2["spectral_radius_one_dead"] += 1e-6
            key = "spectral_radius_one_dead"
        else:
            rep2[key] += 1e-6
        (bad / "report.json").write_text(json.dumps(rep2))
        assert main(["check", str(bad)]) == 2, variant
        err = capsys.readouterr().err
        assert f"{key}: " in err and "differs from the value recomputed" in err, (variant, err)


def test_convergence_figure_is_written(design):
    out, _ = design
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_progress_is_quiet_by_default_and_the_full_log_is_kept():
    import io
    from synthesis.__main__ import PROGRESS_EVERY, Progress
    lines = [f"start 0 iteration {i}: settling cost J/J(start) {1 / i:.6g}" for i in range(1, 201)]
    lines.insert(100, "fault_tolerant: fallback rows, groups still failing [], 1.1 s")
    for tty, verbose, shown in ((False, False, 200 // PROGRESS_EVERY + 1), (False, True, 201)):
        s = io.StringIO()
        p = Progress(s, verbose=verbose, tty=tty)
        for line in lines:
            p(line)
        assert len(s.getvalue().splitlines()) == shown
        assert p.log_bytes().decode().splitlines() == lines
    s = io.StringIO()
    p = Progress(s, tty=True)
    for line in lines:
        p(line)
    p.clear()
    out = s.getvalue()
    assert out.count("\n") == 1 and out.count("\r") > 200 and out.endswith("\r\x1b[K")   # one updating line


def test_design_prints_the_result_last_and_writes_the_log(design, capsys):
    out, _ = design
    log = (out / "synthesis.log").read_text().splitlines()
    assert sum("iteration" in line for line in log) >= 80              # every iteration of both starts
    assert main(["check", str(out)]) == 0                              # the log is part of the set


def test_the_result_line_names_its_gamma_and_its_time(tmp_path, capsys):
    """The design's result line: the gamma is the objective's (as `check` prints it), the closing time the
    design's wall time, both by name."""
    out = tmp_path / "g"
    assert main(["--n", str(N), "--out", str(out), "--quiet", "--maxiter", "5", "--starts", "0",
                 "--method", "settle", "--no-figures"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    rep = json.loads((out / "report.json").read_text())
    assert f"  gamma_objective {rep['gamma_certified']:.6g} " in line and "  gamma " not in line, line
    assert line.endswith(f"  design wall time {rep['wall_time_s']:.1f} s"), line
