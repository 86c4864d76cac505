"""Real time at the design rate: the simulator keeps its own clock and late is not dead.

N = 10 at 100 Hz (the rate the gains are designed for), bag on, on whatever load the machine
carries: what must hold under load is asserted (ticks on absolute deadlines, the loop goes on,
every step accounted for as on time, late or overrun, no false death, the run is the plant driven
by the commands it applied); the rates reached are benchmarks (scripts/bench/realtime.py,
BENCHMARKS.md), not tests.
"""

import os
import signal
import time

import numpy as np
import pytest

from graph_fixtures import plant_replay_dev, spawned_arm, synthesized_gains

pytestmark = [pytest.mark.ros, pytest.mark.quiet, pytest.mark.timeout(150)]

DT = 0.01
N = 10


@pytest.fixture(scope="module")
def gains():
    return synthesized_gains(N)


def _check_clock(z, s, steps, processes=N):
    assert z["u"].shape[0] == steps
    over = z["overrun"]
    assert over.shape == (steps,)
    pub, res = z["pub_wall"], z["res_wall"]
    # Absolute deadlines: step k is resolved no earlier than its tick t0 + (k+1) dt, never ahead of
    # the wall clock (behind it only when starved: then late periods or overruns say so).
    ticks = pub[0] + DT * np.arange(1, steps + 1)
    assert np.all(res[~over] >= ticks[~over] - 1e-3)
    # An overrun step serves no tick (its sensors never went out): stepped at the nearest tick.
    assert np.all(res[over] >= ticks[over] - DT / 2 - 1e-3)
    # Overrun steps publish no sensors (pub_wall nan), every other step does once.
    assert np.array_equal(np.isnan(pub[:steps]), over)
    # The counters as docs/GRAPH.md defines them.
    assert s["late_periods"] == int(np.count_nonzero(z["late"][~over]))
    assert s["overruns"] == int(over.sum())
    assert s["late_commands"] == int(z["late"].sum()) and s["missing_commands"] == int(z["missing"].sum())
    assert plant_replay_dev(z, N, DT) <= 1e-9                     # nothing lost between commands and the beam
    cpu = s["cpu_ms_per_step"]
    assert cpu["simulator"] > 0 and cpu["segments_median"] > 0 and cpu["segment_processes"] == processes


def test_realtime_at_100_hz_keeps_its_clock_and_declares_no_false_death(tmp_path, gains):
    with spawned_arm(n=N, mode="realtime", duration=4.0, out_dir=tmp_path / "run",
                     gains_dir=gains, extra_args=("--no-plot",)) as arm:
        rc = arm.wait(100)
    out, err = arm.output()
    assert rc == 0, err[-3000:]
    z = np.load(arm.out_dir / "run.npz")
    s = arm.summary()
    _check_clock(z, s, 400)
    # 4 s of sim time took 4 s of wall, less the half period an overrun last step may be early.
    assert z["res_wall"][-1] - z["pub_wall"][0] >= 4.0 - DT / 2 - 1e-3
    # Load makes steps late, never a segment dead: no fault was injected.
    assert s["segments_declared_dead"] == [] and s["missing_commands"] == 0 and s["mode_switches"] == 0
    assert s["status"] == "completed" and "summary: N=10 realtime" in out
    assert "overruns" in out and "late neighbour steps" in out
    # Each command acts from its arrival: the switch times of the commands taken are in (0, dt],
    # the held and overrun ones have none; the replay of the run's own plant under its commands
    # and switch times is exact, and differs from the zero-latency loop.
    sw, arr = z["switch"], z["arrival"]
    assert sw.shape == arr.shape == (400, N) and np.all(np.isfinite(sw))
    taken = np.isfinite(arr)
    # Taken: every command neither held (rows 5, overrun steps too) nor zero (4).
    assert np.array_equal(taken, ~np.isin(z["rows"], (4, 5))) and taken.any()
    assert np.all((sw[taken] > 0) & (sw[taken] <= DT)) and np.all(sw[~taken] == 0)
    assert np.all(sw[taken] >= np.minimum(arr[taken], DT))
    assert s["command_latency_ms_median"] > 0 and s["command_latency_ms_p99"] >= s["command_latency_ms_median"]
    assert s["rel_dev_offline"] <= 1e-9 and s["rel_dev_ideal"] > s["rel_dev_offline"]
    assert "command latency (arrival after the tick) median" in out
    assert s["command_latency_tolerated_ms"] == pytest.approx(DT * 1e3)       # this design holds the period
    # Whether this machine held 100 Hz is the benchmark's question; what it printed must match: the
    # warning (when the run was not real time) on stderr, where a person sees it with stdout piped.
    from spawner.realtime import realtime_warning
    want = realtime_warning(n=N, layout="process-per-segment", rate_hz=100.0, steps=400,
                            steps_per_s=s["steps_per_s"], late_periods=s["late_periods"])
    assert s["realtime_warning"] == want
    # This design holds a whole period of command latency: a latency warning only if the median
    # command came later than that (a loaded machine: commands held into later periods), then on
    # stderr and in the summary, in the same words; never on stdout.
    from spawner.realtime import latency_warning
    lw = latency_warning(median_ms=s["command_latency_ms_median"], p99_ms=s["command_latency_ms_p99"],
                         tolerated_ms=s["command_latency_tolerated_ms"], rate_hz=100.0)
    assert (lw is None) == (s["command_latency_ms_median"] <= DT * 1e3 + 1e-9)
    assert s["latency_warning"] == lw and "commands arrived later" not in out
    assert (lw is None and "commands arrived later" not in err) or (lw is not None and lw in err.splitlines()), err
    assert "not real time" not in out
    assert (want is not None and want in err.splitlines()) or (want is None and "not real time" not in err), err


def test_realtime_a_stopped_segment_is_late_and_a_killed_one_is_dead(tmp_path, gains):
    STOPPED, KILLED = 3, 7
    with spawned_arm(n=N, mode="realtime", duration=5.0, out_dir=tmp_path / "run",
                     gains_dir=gains, extra_args=("--no-plot", "--no-bag")) as arm:
        pids = arm.spawn_state()["pids"]
        time.sleep(1.0)
        os.kill(pids[f"segment_{STOPPED:02d}"], signal.SIGSTOP)        # 0.2 s: late, not dead
        time.sleep(0.2)
        os.kill(pids[f"segment_{STOPPED:02d}"], signal.SIGCONT)
        time.sleep(1.0)
        os.kill(pids[f"segment_{KILLED:02d}"], signal.SIGKILL)         # dead within the silence S
        rc = arm.wait(100)
    out, err = arm.output()
    assert rc == 1, err[-3000:]                                       # a node failed: the killed one only
    assert f"segment_{KILLED:02d} died" in err and f"segment_{STOPPED:02d} died" not in err
    z = np.load(arm.out_dir / "run.npz")
    s = arm.summary()
    _check_clock(z, s, 500, processes=N - 1)                          # the killed one wrote no stats
    # The stopped segment made >= 10 of the 500 periods late (asserted below): more than the 1 %
    # a real-time run may have, so the run says it was not real time, on stderr (not in the summary
    # on stdout), in the words of summary.json.
    assert s["late_periods"] > 5 and s["realtime_warning"].startswith("warning: not real time: ")
    assert s["realtime_warning"] in err.splitlines() and "not real time" not in out, (out[-2000:], err[-2000:])
    assert s["segments_declared_dead"] == [KILLED], s["segments_declared_dead"]
    late = z["rows"][:, STOPPED - 1] == 5
    assert late.sum() >= 10                                           # its commands were held while stopped
    assert s["late_neighbour_steps"] >= 10                            # its neighbours used its newest state
    rows = z["rows"]
    k_dead = int(np.argmax(rows[:, KILLED - 1] == 4))
    assert k_dead > 0 and np.all(rows[k_dead:, KILLED - 1] == 4)     # zero from its death on
    # Its neighbours: fallback rows (code 5: a late command of theirs held, computed with that row;
    # how many of their commands come late is the machine's load, 56 % once at load 23).
    end = rows[-50:]
    assert np.all(np.isin(end[:, KILLED - 2], (2, 5))) and np.any(end[:, KILLED - 2] == 2)
    assert np.all(np.isin(end[:, KILLED], (1, 5))) and np.any(end[:, KILLED] == 1)
    # The stopped segment's neighbours never switched rows: only the killed one's did.
    assert np.all(np.isin(rows[:, STOPPED - 2], (0, 5))) and np.all(np.isin(rows[:, STOPPED], (0, 5)))
    assert s["mode_switches"] == 2
