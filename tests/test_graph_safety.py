"""Nothing unstable runs unannounced and a refused start writes nothing: the spawner and the nodes.

Bad flags, an unstable gain set and a busy domain are refused before any process starts (one
line, exit status 2, ``--out`` not created); a node given a bad parameter refuses with one line;
a run that diverges is stopped by the simulator and reported as such (exit status 1).
"""

import json
import subprocess
import time

import pytest

from graph_fixtures import PY, ROOT, SPAWN, gains_for, node_env, spawn_in_process, spawned_arm

pytestmark = [pytest.mark.ros, pytest.mark.timeout(240)]


def _spawn(*args, timeout=120, env=None):
    return subprocess.run([PY, str(SPAWN), *map(str, args)], cwd=ROOT, env=env or node_env(), capture_output=True,
                          text=True, timeout=timeout)


def _refused(r):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


@pytest.fixture(scope="module")
def unstable_gains(tmp_path_factory):
    """A set written with --force whose 100 Hz loop is unstable (alg1 at N = 4: spectral radius ~45)."""
    out = tmp_path_factory.mktemp("unstable") / "g"
    r = subprocess.run([PY, "-m", "synthesis", "--n", "4", "--method", "alg1", "--force", "--out", str(out),
                        "--quiet", "--no-figures"], cwd=ROOT, env=node_env(), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    assert rep["spectral_radius_zoh"] > 1.0 and rep["settling_status"] == "unstable" and rep["max_abs_u"] is None
    return out


BAD_FLAGS = [(("--u-max", 0), "--u-max=0.0"), (("--neighbour-timeout", 5), "--neighbour-timeout=5.0"),
             (("--neighbour-timeout", -1), "--neighbour-timeout=-1.0"),
             (("--command-timeout", 0), "--command-timeout=0.0"),
             (("--start-timeout", -1), "--start-timeout=-1.0"), (("--kick-segment", 99), "--kick-segment=99"),
             (("--kick-amplitude", "nan"), "--kick-amplitude=nan"), (("--w-max", 0), "--w-max=0.0"),
             (("--duration", -2), "--duration=-2.0"), (("--domain-id", 300), "--domain-id=300"),
             (("--actuator-period", 0), "--actuator-period=0.0"),
             (("--mode", "realtime", "--actuator-period", 0.05), "--actuator-period=0.05")]   # > dt of the gains


@pytest.mark.parametrize("flags,needle", BAD_FLAGS)
def test_a_bad_flag_is_refused_before_anything_starts(tmp_path, capsys, flags, needle):
    r = spawn_in_process(capsys, "--n", 4, "--gains", gains_for(4), "--skip-check", "--out", tmp_path / "o", *flags)
    assert needle in _refused(r)
    assert not (tmp_path / "o").exists()


def test_a_bad_flag_is_refused_by_the_command_too(tmp_path):
    """The same refusal through scripts/spawn.py (the entry point users run)."""
    r = _spawn("--n", 4, "--gains", gains_for(4), "--skip-check", "--out", tmp_path / "o", "--u-max", 0, timeout=60)
    assert "--u-max=0.0" in _refused(r)
    assert not (tmp_path / "o").exists()


def _node(module, params_file, *params, domain_id):
    argv = [PY, "-m", module, "--ros-args", "-r", "__ns:=/arm"]
    if module.endswith("segment_node"):
        argv += ["-r", "__node:=segment_01", "--params-file", str(params_file)]
    for p in params:
        argv += ["-p", p]
    return subprocess.run(argv, cwd=ROOT, env=node_env({"ROS_DOMAIN_ID": str(domain_id)}), capture_output=True,
                          text=True, timeout=60)


@pytest.mark.parametrize("param,needle", [("neighbour_timeout_s:=-1.0", "neighbour_timeout_s=-1.0"),
                                          ("ready_resend_s:=0.0", "ready_resend_s=0.0"),
                                          ("log_throttle_s:=-3.0", "log_throttle_s=-3.0"),
                                          ("u_max:=0.0", "u_max=0.0")])
def test_segment_node_refuses_a_bad_parameter(param, needle, domain_id):
    r = _node("soft_arm.segment_node", gains_for(4) / "segment_01.yaml", param, domain_id=domain_id)
    line = _refused(r)
    assert needle in line and "/arm/segment_01" in line


@pytest.mark.parametrize("param,needle", [("command_timeout_s:=0.0", "command_timeout_s=0.0"),
                                          ("start_timeout_s:=-1.0", "start_timeout_s=-1.0"),
                                          ("marker_every:=-5", "marker_every=-5"),
                                          ("kick_amplitude:=.nan", "kick_amplitude=nan"),
                                          ("w_max:=0.0", "w_max=0.0")])
def test_simulator_refuses_a_bad_parameter(param, needle, domain_id):
    r = _node("soft_arm.beam_simulator", None, f"gains_dir:={gains_for(4)}", "n_segments:=4", param,
              domain_id=domain_id)
    line = _refused(r)
    assert needle in line and "/arm/beam_simulator" in line


def test_an_unstable_set_is_refused_before_any_process(tmp_path, unstable_gains, domain_id):
    # the gain check runs under the domain's lock: a leased domain, not 0 (another module's spawner may hold it)
    for extra in ((), ("--skip-check",)):          # the quick path still runs the stability test
        line = _refused(_spawn("--n", 4, "--gains", unstable_gains, "--out", tmp_path / "o", "--domain-id", domain_id,
                               *extra, timeout=120))
        assert "unstable at 100 Hz" in line and "--allow-unstable" in line
        assert not (tmp_path / "o").exists()


def test_a_diverging_run_is_stopped_and_reported(tmp_path, unstable_gains, domain_id):
    out = tmp_path / "run"
    r = _spawn("--n", 4, "--gains", unstable_gains, "--allow-unstable", "--duration", 20, "--domain-id", domain_id,
               "--out", out, "--no-plot", timeout=180)
    assert r.returncode == 1, r.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"].startswith("diverged at step ")
    k = int(s["status"].split()[-1])
    assert 0 < k < 200 and s["steps"] == k                 # stopped at once, not after 20 s of sim time
    assert s["settling_status"] == "unstable" and s["tip_settling_s"] is None
    assert "nan" not in (out / "summary.json").read_text().lower()
    assert "diverged at step" in r.stderr and "status diverged" in r.stdout


def test_two_arms_on_one_domain(tmp_path, domain_id):
    d = domain_id
    g = gains_for(4)
    with spawned_arm(n=4, domain_id=d, duration=0, out_dir=tmp_path / "first",
                     extra_args=("--no-bag", "--no-plot", "--layout", "one-process")) as a:
        assert a.running()
        t0 = time.monotonic()
        line = _refused(_spawn("--n", 4, "--gains", g, "--skip-check", "--domain-id", d, "--out", tmp_path / "second"))
        assert f"ROS_DOMAIN_ID {d}" in line and "another arm on this machine" in line
        assert "lowest free domain is" in line
        assert time.monotonic() - t0 < 30 and not (tmp_path / "second").exists()
        # Another machine's arm holds no lock here: the graph probe finds its nodes.
        env = node_env({"SOFTARM_LOCK_DIR": str(tmp_path / "locks_of_another_machine")})
        line = _refused(_spawn("--n", 4, "--gains", g, "--skip-check", "--domain-id", d, "--out", tmp_path / "third",
                               env=env))
        assert f"ROS_DOMAIN_ID {d}" in line and "/arm/" in line and not (tmp_path / "third").exists()
        free = int(line.split("the lowest free domain is ")[1].split()[0])
        assert free != d
        assert a.proc.poll() is None                       # the first arm was not disturbed
    assert a.proc.returncode == 0, a.output()[1][-2000:]
    s = a.summary()
    assert s["dropped_at_simulator"] == {} and s["dropped_at_segments"] == {}


def test_the_spawner_never_replaces_a_run_or_a_users_directory(tmp_path, capsys):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "notes.txt").write_text("keep")
    line = _refused(spawn_in_process(capsys, "--n", 4, "--gains", gains_for(4), "--skip-check", "--out", user))
    assert "notes.txt" in line and sorted(p.name for p in user.iterdir()) == ["notes.txt"]


def test_a_segment_that_waits_for_its_peers_says_which_it_still_waits_for(domain_id):
    """A segment alone on its domain: after WAIT_LOG_S it names every endpoint not matched (a start that hangs)."""
    import select
    import signal
    from soft_arm.segment_node import WAIT_LOG_S
    argv = [PY, "-m", "soft_arm.segment_node", "--ros-args", "-r", "__ns:=/arm", "-r", "__node:=segment_02",
            "--params-file", str(gains_for(4) / "segment_02.yaml")]
    p = subprocess.Popen(argv, cwd=ROOT, env=node_env({"ROS_DOMAIN_ID": str(domain_id)}), stderr=subprocess.PIPE,
                         stdout=subprocess.DEVNULL, text=True)
    line, t_end = "", time.monotonic() + WAIT_LOG_S + 30.0
    try:
        while time.monotonic() < t_end and "waiting for matches" not in line:
            if select.select([p.stderr], [], [], 1.0)[0]:
                line = p.stderr.readline() or line
    finally:
        p.send_signal(signal.SIGINT)
        p.wait(timeout=30)
    assert "waiting for matches: " in line, line
    missing = line.split("waiting for matches: ", 1)[1]
    for what in ("sensor writers 0 of 1", "segment 1 state writers 0 of 1", "segment 3 state writers 0 of 1",
                 "state readers 0 of ", "command readers 0 of "):
        assert what in missing, line
