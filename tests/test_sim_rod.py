"""The Cosserat rod plant (sim.rod) against the exact cantilever, the linear loop and the elastica.

numba compiles PyElastica's kernels once per session (fixture ``rod_compiled``, persistent cache).
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from common.errors import ParameterError
from sim.environment import Environment
from sim.params import ModelSpec
from sim.plant import LinearPlant, closed_loop, initial_state, make_plant
from sim.rod import elastica_tip_load
from sim.rod_check import plant_frequencies, timoshenko_factor

pytestmark = pytest.mark.timeout(300)


_VACUUM = {}


def _vacuum_frequencies(n):
    """The default rod at N = n released from a 1 mm tip load in vacuum: omega_k fitted over 70 s
    (``plant_frequencies``) and its largest |z|; run once per module (the added-mass test reuses N = 20)."""
    if n not in _VACUUM:
        spec = ModelSpec(n=n, bc="clamped")
        rod = make_plant("cosserat", spec, 0.1, initial_condition="tip-load", amplitude=1e-3)
        _VACUUM[n] = plant_frequencies(rod, spec, 70.0), rod.out_of_plane()
    return _VACUUM[n]


@pytest.mark.parametrize("n", [20, 40])
def test_small_amplitude_frequencies_match_the_exact_cantilever(rod_compiled, n):
    # Released from a 1 mm tip load; omega_k fitted to the modal coordinates over 70 s.
    spec = ModelSpec(n=n, bc="clamped")
    f, out_of_plane = _vacuum_frequencies(n)
    (w1, e1), (w2, e2) = f[1], f[2]
    assert abs(w1 / e1 - 1) <= 0.01, w1 / e1 - 1
    # omega_2 is NOT within 1 % of the exact Euler-Bernoulli cantilever: it is 1.04-1.07 % below
    # it (measured at N = 20 and 40), because the hydrogel rod is thick and soft in shear
    # (D/L = 0.05, G = E/3): shear and rotary inertia, which Euler-Bernoulli leaves out, not
    # discretisation (the result does not change with the resolution, docs/NONLINEAR.md).
    assert -0.015 <= w2 / e2 - 1 <= -0.005, w2 / e2 - 1
    # Rayleigh's quotient on the cantilever's own modes with rotary inertia and shear predicts
    # -0.150 % and -1.044 %: the rod is within 0.03 % of it (measured -0.026 % at 80 elements,
    # +0.003 % at 160; the sinusoidal-mode textbook factor, -0.71 % for mode 2, is 0.35 % off).
    for k, (w, e) in f.items():
        assert abs(w / (e * timoshenko_factor(spec.params, k)) - 1) <= 0.002, (k, w / e - 1)
    assert out_of_plane == 0.0


def test_a_shear_stiff_rod_is_euler_bernoulli_but_for_its_rotary_inertia(rod_compiled):
    # G = 50 E at the default resolution (80 elements at N = 20; 240 internal steps per 0.1 s), fitted
    # over 35 s (half of the 70 s of the other fits: the run costs ~4.5 s less; against Rayleigh's
    # factor mode 1 / mode 2 measured -0.003 % / -0.021 % over 35 s, -0.003 % / -0.028 % over 70 s).
    spec = ModelSpec(n=20, bc="clamped")
    p = spec.params
    G = 50 * p.E
    rod = make_plant("cosserat", spec, 0.1, initial_condition="tip-load", amplitude=1e-3,
                     rod={"shear_modulus": G})
    f = plant_frequencies(rod, spec, 35.0)
    for k, (w, e) in f.items():
        # within 1 % of the exact Euler-Bernoulli cantilever (measured -0.040 % and -0.280 %) ...
        assert abs(w / e - 1) <= 0.01, (k, w / e - 1)
        # ... and what is left is the rotary inertia: Rayleigh's factor (rotary -0.036 % / -0.254 %,
        # shear at G = 50 E -0.001 % / -0.005 %) accounts for it to 0.03 % (measured -0.003 % /
        # -0.028 %); without it mode 2 is 0.29 % low, outside the tolerance.
        rot = timoshenko_factor(p, k, G)
        assert abs(w / (e * rot) - 1) <= 0.001, (k, w / (e * rot) - 1)
    # at G = E/3 the shear softening is 3 x the rotary inertia for mode 2 (-0.79 % against -0.25 %)
    assert timoshenko_factor(p, 2) < timoshenko_factor(p, 2, G) - 0.007


def test_closed_loop_on_the_rod_follows_the_linear_loop_at_small_amplitude(rod_compiled):
    n = 20
    spec = ModelSpec(n=n, bc="clamped")
    K = np.hstack([-10.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1),
                   -10.0 * np.eye(n) - 0.5 * (np.eye(n, k=1) + np.eye(n, k=-1))])
    X = {}
    for kind in ("linear", "cosserat"):
        X[kind], U, status = closed_loop(make_plant(kind, spec, 0.01, initial_condition="tip-load",
                                                    amplitude=1e-3), K, 500)
        assert status == "completed"
    peak = np.max(np.abs(X["linear"][:, :n]))
    assert abs(np.max(np.abs(X["cosserat"][:, :n])) / peak - 1) <= 0.05
    assert np.max(np.abs(X["cosserat"][:, :n] - X["linear"][:, :n])) <= 0.05 * peak


def test_closed_loop_with_the_synthesized_clamped_gains_follows_the_linear_loop(rod_compiled):
    # The N = 20 design on the clamped-free stencil (tests/data/gains_n20_clamped, made by
    # `python -m synthesis --n 20 --bc clamped --no-figures --out tests/data/gains_n20_clamped`;
    # settling 0.72 s on its model), from a 1 mm tip load, 5 s. Its gains act hard near the tip,
    # where the rod's resolution shows: the largest difference (at the tip, t ~ 0.8 s) is 8.9 % of
    # the peak at 2 elements per segment, 6.0 % at the default 4, 4.3 % at 8 (docs/NONLINEAR.md):
    # the test runs at 8.
    from synthesis.gains import read_gain_dir
    n = 20
    spec = ModelSpec(n=n, bc="clamped")
    gs = read_gain_dir(os.path.join(os.path.dirname(__file__), "data", "gains_n20_clamped"))
    assert gs.model_hash == spec.hash
    X = {}
    for name, kind, rod in (("linear", "linear", None), ("cosserat", "cosserat", {"elements_per_segment": 8}),
                            ("default rod", "cosserat", None)):
        X[name], U, status = closed_loop(make_plant(kind, spec, 0.01, initial_condition="tip-load", amplitude=1e-3,
                                                    rod=rod), gs.K, 500)
        assert status == "completed"
    t = 0.01 * np.arange(501)
    late = t >= 0.5                      # max |w| from t = 0 is the initial load on both
    lin_late = np.max(np.abs(X["linear"][late, :n]))
    assert lin_late < 0.3e-3             # the loop has acted: the deflection is down to < 30 %
    # measured -3.3 % (default resolution -4.6 %)
    assert abs(np.max(np.abs(X["cosserat"][late, :n])) / lin_late - 1) <= 0.05
    peak = np.max(np.abs(X["linear"][:, :n]))
    assert np.max(np.abs(X["cosserat"][:, :n] - X["linear"][:, :n])) <= 0.05 * peak     # measured 4.3 %
    # The rod at its default resolution (4 elements per segment) meets the 5 % on max |w| too
    # (measured -4.6 %); its trajectory differs by 6.0 % of the peak (the resolution near the tip).
    assert abs(np.max(np.abs(X["default rod"][late, :n])) / lin_late - 1) <= 0.05
    assert np.max(np.abs(X["default rod"][:, :n] - X["linear"][:, :n])) <= 0.07 * peak


def test_static_large_deflection_matches_the_elastica(rod_compiled):
    # A held tip force from the exact elastica for |w(L)| = 0.3 L; the damped rod settles on it.
    spec = ModelSpec(n=10, bc="clamped", damping=1.0, damping_model="modal")
    p = spec.params
    s, x, y, th, F = elastica_tip_load(p.L, p.E * p.I, 0.3)
    assert F > 3 * p.E * p.I * 0.3 / p.L ** 3          # stiffer than linear
    rod = make_plant("cosserat", spec, 0.1, initial_condition="zero")
    rod.tip_force = F
    for _ in range(1000):
        rod.step(np.zeros(spec.n))
    tip = rod.rod.position_collection[:2, -1]
    assert tip[1] == pytest.approx(y[-1], rel=0.01)
    assert tip[0] == pytest.approx(x[-1], rel=0.01)
    assert abs(rod.x[spec.n - 1] - 0.3) <= 0.003


def test_elastica_reference_against_the_classical_table():
    # Bisshopp-Drucker: alpha = F L^2 / EI = 1 gives a tip deflection of 0.3017 L.
    EI = 1.0
    lo = elastica_tip_load(1.0, EI, 0.3017)[4]
    assert lo == pytest.approx(1.0, rel=2e-3)
    with pytest.raises(ParameterError, match="amplitude"):
        elastica_tip_load(1.0, EI, 1.0)


@pytest.mark.parametrize("tip", [1e-3, 0.3, 0.8, 0.9, -0.95])
def test_elastica_closed_form_solves_the_shooting_problem(tip):
    # The closed form against the boundary-value problem it solves, integrated from the root with
    # the root moment F x(L) (the force's lever arm): theta'(L) = 0 and the same tip, up to large
    # loads (0.9 L: F L^2 / EI = 34, where a shooting bracket from theta'(0) = 0 meets the swinging
    # pendulum solutions and fails).
    import scipy.integrate
    EI, L = 5000 * 3.07e-7, 1.0
    s, x, y, th, F = elastica_tip_load(L, EI, tip)
    assert y[-1] == pytest.approx(tip, abs=1e-12 * L)
    sol = scipy.integrate.solve_ivp(lambda _s, v: [v[1], -(F / EI) * math.cos(v[0]), math.cos(v[0]), math.sin(v[0])],
                                    (0.0, L), [0.0, F * x[-1] / EI, 0.0, 0.0], rtol=1e-12, atol=1e-14,
                                    method="DOP853", t_eval=s)
    k0 = F * x[-1] / EI
    assert abs(sol.y[1, -1]) <= 1e-6 * abs(k0)                     # no moment at the free end
    np.testing.assert_allclose(sol.y[0], th, rtol=0, atol=1e-7)
    np.testing.assert_allclose(sol.y[3], y, rtol=0, atol=1e-8 * L)
    np.testing.assert_allclose(sol.y[2], x, rtol=0, atol=1e-8 * L)


def test_tip_loads_beyond_the_computed_elastica_are_refused_in_one_line(tmp_path):
    from sim.rod import elastica_max_tip
    top = elastica_max_tip(1.0)
    assert 0.95 < top < 1.0
    with pytest.raises(ParameterError, match="computed up to"):
        make_plant("cosserat", ModelSpec(n=10), 0.01, initial_condition="tip-load", amplitude=0.97)
    _refused(tmp_path, "amplitude", "--n", "10", "--plant", "cosserat", "--initial-condition", "tip-load",
             "--amplitude", "0.97")
    _refused(tmp_path, "amplitude", "--n", "10", "--plant", "cosserat", "--initial-condition", "tip-load",
             "--amplitude", "-1.0")


def test_reset_kick_and_switch_times_on_the_rod(rod_compiled):
    spec = ModelSpec(n=10)
    rod = make_plant("cosserat", spec, 0.01, initial_condition="tip-load", amplitude=1e-2)
    x0 = rod.x.copy()
    u1, u2 = np.full(10, 0.5), np.full(10, -0.5)
    a = rod.step(u1).copy()
    rod.reset()
    np.testing.assert_array_equal(rod.x, x0)
    np.testing.assert_array_equal(rod.step(u1), a)             # the reset restored everything
    b = rod.step(u2, switch=np.full(10, 0.01)).copy()          # switching at dt: u1 held all period
    rod.reset()
    rod.step(u1)
    np.testing.assert_array_equal(rod.step(u1), b)
    v = rod.x[10 + 2]
    rod.kick(3, 0.2)
    assert rod.x[10 + 2] == pytest.approx(v + 0.2, abs=1e-12)    # the whole share of segment 3 moves
    with pytest.raises(ParameterError, match="switch"):
        rod.step(u1, switch=np.full(10, 0.02))


def test_linear_switch_times_are_exact_and_zero_switch_is_bit_identical():
    import scipy.integrate
    spec = ModelSpec(n=6)
    x0 = initial_state(spec, "tip-load", 1e-2)
    a, b = LinearPlant(spec, 0.01, x0), LinearPlant(spec, 0.01, x0)
    u0, u = np.linspace(-1, 1, 6), np.linspace(2, -3, 6)
    a.step(u0)
    b.step(u0)
    np.testing.assert_array_equal(a.step(u), b.step(u, switch=np.zeros(6)))
    sw = np.array([0.0, 0.001, 0.004, 0.004, 0.0099, 0.01])
    b.step(u0)                                                 # hold u0 as the previous command
    x_start = b.x.copy()
    got = b.step(u, switch=sw)
    A, B = b.A, b.B
    ref = x_start
    cuts = [0.0, 0.001, 0.004, 0.0099, 0.01]
    for t0, t1 in zip(cuts[:-1], cuts[1:]):
        ref = scipy.integrate.solve_ivp(lambda t, x: A @ x + B @ np.where(sw <= t0, u, u0), (t0, t1), ref,
                                        rtol=1e-12, atol=1e-15, method="DOP853").y[:, -1]
    assert np.max(np.abs(got - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_diverging_rod_run_stops_at_w_max_is_written_and_exits_1(tmp_path, rod_compiled):
    n = 10
    K = np.hstack([50.0 * np.eye(n), np.zeros((n, n))])     # positive feedback: the arm runs away
    np.savez(tmp_path / "K.npz", K=K)
    out = tmp_path / "run.npz"
    r = subprocess.run([sys.executable, "-m", "sim", "simulate", "--n", str(n), "--K", str(tmp_path / "K.npz"),
                        "--plant", "cosserat", "--initial-condition", "tip-load", "--T", "5", "--w-max", "0.05",
                        "--out", str(out)], capture_output=True, text=True, timeout=200)
    assert r.returncode == 1, r.stderr
    z = np.load(out)
    st = str(z["status"])
    assert st.startswith("diverged at step ") and json.loads(str(z["plant"]))["status"] == st
    k = int(st.rsplit(" ", 1)[1])
    assert z["x"].shape[0] == k + 1 < 501
    assert np.max(np.abs(z["x"][-1, :n])) > 0.05 >= np.max(np.abs(z["x"][-2, :n]))
    assert "unstable" in r.stdout and "diverged" in r.stderr


def test_rod_refuses_what_it_cannot_take(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim", "simulate", "--n", "10", "--plant", "cosserat",
                        "--out", str(tmp_path / "r.npz")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "amplitude" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r.npz").exists()
    r = subprocess.run([sys.executable, "-m", "sim", "simulate", "--n", "10", "--gravity", "0,-9.81",
                        "--out", str(tmp_path / "r.npz")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "cosserat" in r.stderr
    with pytest.raises(ParameterError, match="tip deflection"):
        make_plant("cosserat", ModelSpec(n=10), 0.01, initial_condition="tip-load", amplitude=1.2)
    assert math.isfinite(make_plant("linear", ModelSpec(n=10), 0.01).x[0])


def test_warm_cache_command_reports_the_cache_and_its_kernels(rod_compiled, capsys):
    from sim.__main__ import main
    from sim.rod import cache_files, numba_cache_dir
    assert main(["warm-cache"]) == 0
    out = capsys.readouterr().out
    assert "numba cache of the Cosserat rod" in out and "rod kernels ready in" in out
    assert cache_files() > 0 and f"{cache_files()} kernels cached (0 new)" in out     # warm: nothing recompiled
    assert str(os.environ.get("NUMBA_CACHE_DIR") or numba_cache_dir()) in out


# -- the environment (docs/NONLINEAR.md "Environment") ------------------------------------------

@pytest.mark.parametrize("rho_f, c_a, zeta, T", [(1000.0, 0.0, 1.0, 100.0), (1050.0, 1.0, 0.72, 150.0)])
def test_buoyant_net_weight_sags_the_rod_as_the_static_cantilever(rod_compiled, rho_f, c_a, zeta, T):
    # Net weight q = (rho - rho_f) A g per length, g = 1e-3 m/s^2 so that the sag is small (1.6 cm
    # and 0.8 cm: linear statics hold); modal damping near critical (zeta 0.72 with the added mass
    # C_a = 1, which must add no weight) brings the rod to rest by T.
    spec = ModelSpec(n=20, bc="clamped", damping=zeta, damping_model="modal")
    p = spec.params
    g = -1e-3
    rod = make_plant("cosserat", spec, 0.1, initial_condition="zero",
                     environment=Environment(gravity=(0.0, g), fluid_density=rho_f, added_mass=c_a))
    for _ in range(int(round(T / 0.1))):
        x = rod.step(np.zeros(spec.n))
    q = (p.rho - rho_f) * p.A_c * g
    xs = spec.h * np.arange(1, spec.n + 1)
    static = q * xs ** 2 * (6 * p.L ** 2 - 4 * p.L * xs + xs ** 2) / (24 * p.E * p.I)    # q L^4 / 8EI at the tip
    # measured: tip +0.08 % / +0.12 %, shape within 0.11 % / 0.14 % of the tip sag
    assert abs(x[spec.n - 1] / static[-1] - 1) <= 0.01, x[spec.n - 1] / static[-1]
    assert np.max(np.abs(x[:spec.n] - static)) <= 0.01 * abs(static[-1])
    assert np.max(np.abs(x[spec.n:])) <= 1e-3 * abs(static[-1])          # at rest


def test_added_mass_lowers_the_frequency_by_the_mass_ratio(rod_compiled):
    # omega_1 in a fluid of density rho_f with added mass C_a rho_f A: sqrt(rho / (rho + C_a rho_f))
    # times omega_1 in vacuum (no gravity, no drag; each fitted over one period).
    spec = ModelSpec(n=20, bc="clamped")
    p = spec.params
    vac = _vacuum_frequencies(spec.n)[0][1][0]                              # the same rod in vacuum
    rho_f, c_a = 1000.0, 1.0
    factor = math.sqrt(p.rho / (p.rho + c_a * rho_f))                     # 0.724
    rod = make_plant("cosserat", spec, 0.1, initial_condition="tip-load", amplitude=1e-3,
                     environment=Environment(fluid_density=rho_f, added_mass=c_a))
    w = plant_frequencies(rod, spec, 70.0 / factor, modes=(1,), expect=factor)[1][0]
    assert abs(w / (factor * vac) - 1) <= 0.01, w / (factor * vac) - 1       # measured < 1e-6


def _energy(rod):
    r = rod.rod
    r.compute_internal_forces_and_torques(0.0)          # strains of the current state
    return float(r.compute_translational_energy() + r.compute_rotational_energy() + r.compute_bending_energy()
                 + r.compute_shear_energy())


def test_drag_takes_energy_out_of_the_rod_and_none_is_lost_without_it(rod_compiled):
    # Density-matched fluid with added mass (no net weight), 10 cm tip load, 30 s; energy of the
    # rod with its added mass (kinetic, rotational, bending, shear) every second.
    spec = ModelSpec(n=20, bc="clamped")
    E = {}
    for cd in (0.0, 1.2):
        rod = make_plant("cosserat", spec, 0.1, initial_condition="tip-load", amplitude=0.1,
                         environment=Environment(fluid_density=1100.0, added_mass=1.0, drag=cd))
        e = [_energy(rod)]
        for k in range(300):
            rod.step(np.zeros(spec.n))
            if (k + 1) % 10 == 0:
                e.append(_energy(rod))
        E[cd] = np.array(e) / e[0]
    assert np.max(np.abs(E[0.0] - 1)) <= 1e-3                 # conserved (measured 7e-5)
    assert E[1.2][-1] <= 0.6                                   # measured 0.43
    assert np.all(np.diff(E[1.2]) <= 1e-4)                    # never gains (to the integrator's 7e-5)


def test_morison_drag_force_on_a_known_velocity_field(rod_compiled):
    # A bent rod (0.3 L tip load) with a prescribed velocity field; the drag forcing's nodal force
    # is -1/2 rho_f C_d D |v_n| v_n times the node's length, v_n normal to the mean tangent of the
    # node's two elements (recomputed here from the positions).
    from sim.rod import _forcing_classes
    spec = ModelSpec(n=10, bc="clamped")
    p = spec.params
    env = Environment(fluid_density=1000.0, added_mass=1.0, drag=1.2)
    plant = make_plant("cosserat", spec, 0.01, initial_condition="tip-load", amplitude=0.3, environment=env)
    r = plant.rod
    r.compute_internal_forces_and_torques(0.0)
    pos = r.position_collection
    s = plant.s_nodes
    v = np.zeros_like(pos)
    v[0] = 0.02 * np.cos(3 * s)
    v[1] = 0.05 * np.sin(2 * s + 0.3) - 0.01
    r.velocity_collection[...] = v
    forcing = _forcing_classes()[1](plant, gravity=np.zeros(3))
    r.external_forces[...] = 0.0
    forcing.apply_forces(r)
    t = np.diff(pos, axis=1)
    t /= np.linalg.norm(t, axis=0)
    tn = np.zeros_like(pos)
    tn[:, :-1] += t
    tn[:, 1:] += t
    tn /= np.linalg.norm(tn, axis=0)
    vn = v - np.sum(v * tn, axis=0) * tn
    length = np.full(pos.shape[1], plant.dl)
    length[[0, -1]] = plant.dl / 2
    expected = -0.5 * env.fluid_density * env.drag * p.D * np.linalg.norm(vn, axis=0) * vn * length
    np.testing.assert_allclose(r.external_forces, expected, rtol=1e-9, atol=1e-15)
    assert np.max(np.abs(expected[1])) > 1e-5                 # the field is not trivially zero


def test_kelvin_voigt_damping_on_the_rod_equals_the_linear_model_s(rod_compiled):
    # Small amplitude (the rod's clamped part of eq. (14), 1 mm: modes 2-4), tau = 0.05 s, 10 s,
    # N = 20; the linear clamped model starts from the rod's own N-point state. Damping rate of
    # mode k: tau omega_k^2 / 2 (mode 2: 0.0086 /s, mode 3: 0.064 /s).
    import scipy.optimize
    from sim.rod_check import modal_coordinates
    tau, T, dt = 0.05, 10.0, 0.1
    spec = ModelSpec(n=20, bc="clamped", damping=tau, damping_model="kelvin_voigt")
    n = spec.n
    rod = make_plant("cosserat", spec, dt, initial_condition="paper", amplitude=1e-3)
    lin = LinearPlant(spec, dt, rod.x0)
    lin0 = LinearPlant(ModelSpec(n=n, bc="clamped"), dt, rod.x0)        # the same, undamped
    W = {"rod": [rod.x[:n]], "lin": [lin.x[:n]], "lin0": [lin0.x[:n]]}
    for _ in range(int(round(T / dt))):
        for name, pl in (("rod", rod), ("lin", lin), ("lin0", lin0)):
            W[name].append(pl.step(np.zeros(n))[:n].copy())
    W = {k: np.array(v) for k, v in W.items()}
    peak = np.max(np.abs(W["lin"]))
    # The damping matters (21 % of the peak by 10 s) and the rod follows the damped linear model
    # to 1.1 % of the peak (measured; undamped the two plants differ by 1.6 %: their own
    # frequencies), so a rod without (or with twice) the damping would fail here.
    assert np.max(np.abs(W["lin"] - W["lin0"])) >= 0.15 * peak
    assert np.max(np.abs(W["rod"] - W["lin"])) <= 0.03 * peak
    t = dt * np.arange(W["rod"].shape[0])

    def rate(Wx, k):
        q = modal_coordinates(Wx, spec)[:, k - 1]

        def res(c):
            return np.exp(-c[0] * t) * (c[2] * np.cos(c[1] * t) + c[3] * np.sin(c[1] * t)) + c[4] - q
        return scipy.optimize.least_squares(res, [1e-3, rod_w[k - 1], q[0], 0.0, 0.0]).x[0]
    from sim.modes import cantilever_frequencies
    rod_w = cantilever_frequencies(spec.params, 3)
    for k in (2, 3):
        # The fitted decay rates agree to 5 %: measured rod / linear 0.966 (mode 2), 0.963 (mode 3);
        # the fit itself is biased by up to 4.4 % of the rate (an apparent decay fitted to the
        # undamped linear model's mode 2, whose modes are not exactly the cantilever's).
        assert abs(rate(W["rod"], k) / rate(W["lin"], k) - 1) <= 0.05, k


def test_a_cold_cache_is_announced_before_the_first_compile(monkeypatch, capsys):
    # The notice comes when the plant is built, before PyElastica (and so numba) is touched: the
    # build and the first step then compile for up to ~80 s, and a start must not look hung.
    import sim.rod as rodmod

    class Touched(Exception):
        pass

    seen = []

    def first_touch():
        seen.append(capsys.readouterr().err)
        raise Touched
    monkeypatch.setattr(rodmod, "_ANNOUNCED", [])
    monkeypatch.setattr(rodmod, "_cache_is_warm", lambda: False)
    monkeypatch.setattr(rodmod, "_import_elastica", first_touch)
    with pytest.raises(Touched):
        rodmod.CosseratPlant(ModelSpec(n=10), 0.01)
    assert "compiling the Cosserat rod's numba kernels" in seen[0] and len(seen[0].strip().splitlines()) == 1
    with pytest.raises(Touched):
        rodmod.CosseratPlant(ModelSpec(n=10), 0.01)
    assert seen[1] == ""                                           # once per process
    monkeypatch.setattr(rodmod, "_ANNOUNCED", [])
    monkeypatch.setattr(rodmod, "_cache_is_warm", lambda: True)
    with pytest.raises(Touched):
        rodmod.CosseratPlant(ModelSpec(n=10), 0.01)
    assert seen[2] == ""                                           # a warm cache: silent


def _simulate(tmp_path, *args, name="r.npz"):
    """``python -m sim simulate --out tmp_path/name ARGS`` in this process: (exit status, stdout, stderr), path."""
    import contextlib
    import io
    from sim.__main__ import main
    out = tmp_path / name
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se):
        rc = main(["simulate", "--out", str(out), *args])
    return subprocess.CompletedProcess(args, rc, so.getvalue(), se.getvalue()), out


def test_shear_modulus_flag_reaches_the_rod_and_its_record(tmp_path, rod_compiled):
    r, out = _simulate(tmp_path, "--n", "10", "--plant", "cosserat", "--initial-condition", "tip-load", "--T", "0.05",
                       "--shear-modulus", "2500")
    assert r.returncode == 0, r.stderr
    rec = json.loads(str(np.load(out)["plant"]))
    assert rec["shear_modulus"] == 2500.0
    r, out = _simulate(tmp_path, "--n", "10", "--plant", "cosserat", "--initial-condition", "tip-load", "--T", "0.05",
                       name="d.npz")
    assert json.loads(str(np.load(out)["plant"]))["shear_modulus"] == pytest.approx(5000.0 / 3)    # E/3
    r, out = _simulate(tmp_path, "--n", "10", "--shear-modulus", "2500", name="lin.npz")       # linear plant
    assert r.returncode == 2 and "cosserat" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    for bad in ("0", "-5", "nan", "inf"):
        _refused(tmp_path, "shear-modulus", "--n", "10", "--plant", "cosserat", "--initial-condition", "tip-load",
                 "--shear-modulus", bad)


def _refused(tmp_path, name, *args):
    """``python -m sim simulate ARGS`` (in this process) exits 2 with one line naming ``name``, writes nothing."""
    r, out = _simulate(tmp_path, *args, name="refused.npz")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and name in lines[0], (args, r.stderr)
    assert not out.exists() and not out.with_suffix(".csv").exists()


@pytest.mark.parametrize("plant", ["linear", "cosserat"])
def test_u_max_saturates_the_commands_of_sim_simulate(tmp_path, rod_compiled, plant):
    # 1 cm tip load under the hand-made tridiagonal gain: |K x| reaches 0.1 m/s^2 at the start;
    # u_max = 0.03 clips it, and the saturated run is the closed loop with clipped commands.
    n = 10
    K = np.hstack([-10.0 * np.eye(n) - np.eye(n, k=1) - np.eye(n, k=-1),
                   -10.0 * np.eye(n) - 0.5 * (np.eye(n, k=1) + np.eye(n, k=-1))])
    np.savez(tmp_path / "K.npz", K=K)
    flags = ["--n", str(n), "--bc", "clamped", "--K", str(tmp_path / "K.npz"), "--plant", plant,
             "--initial-condition", "tip-load", "--amplitude", "0.01", "--T", "0.5"]
    r, free = _simulate(tmp_path, *flags, name="free.npz")
    assert r.returncode == 0, r.stderr
    r, sat = _simulate(tmp_path, *flags, "--u-max", "0.03", name="sat.npz")
    assert r.returncode == 0, r.stderr
    assert "|u| <= 0.03 m/s^2" in r.stdout
    zf, zs = np.load(free), np.load(sat)
    assert np.max(np.abs(zf["u"])) > 0.05
    assert np.max(np.abs(zs["u"])) == pytest.approx(0.03)
    assert json.loads(str(zs["plant"]))["u_max"] == 0.03 and json.loads(str(zf["plant"]))["u_max"] is None
    X, U, _ = closed_loop(make_plant(plant, ModelSpec(n=n, bc="clamped"), 0.01, initial_condition="tip-load",
                                     amplitude=0.01), K, 50, u_max=0.03)
    np.testing.assert_allclose(zs["x"], X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(zs["u"], U, rtol=0, atol=1e-12)
    assert not np.allclose(zs["x"], zf["x"], rtol=0, atol=1e-9)
    for bad in ("0", "-1", "nan"):
        _refused(tmp_path, "u-max", *flags, "--u-max", bad)
