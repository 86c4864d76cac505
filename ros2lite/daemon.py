"""The ``ros2`` daemon: one warm node that keeps the graph, so that a listing answers at once.

A fresh ``ros2`` process has to wait for DDS discovery to settle before it may trust a listing
(3.5 s at least, docs/CLI.md "Discovery"). ros2cli avoids that wait with a daemon that holds a
node and its graph cache; this module does the same for ros2lite:

* The daemon is keyed by what decides what it can see (:func:`key_parts`): domain, RMW, DDS
  profile contents, discovery settings, network namespace, user. A command whose key differs
  starts a fresh daemon; two environments never share one.
* It serves graph snapshots over a Unix socket (one JSON line each way), answering only once
  its own view has settled by the same rules as a direct listing.
* It is started by the first command that can use it (or ``ros2 daemon start``) and ends on
  ``ros2 daemon stop``, after ``ROS2LITE_DAEMON_IDLE_S`` (600) s without a request, or when its
  socket file is removed.

The client side imports only the standard library: a listing through the daemon never loads
rclpy. Contracts (key, socket path, protocol): docs/GRAPH.md, "The ros2 daemon".
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common.atomic import atomic_file
from common.procs import process_alive
from common.pythonpath import child_pythonpath
from ros2lite.cliargs import discovery_timeout

__all__ = ["PROTOCOL_VERSION", "key_parts", "daemon_key", "daemon_dir", "socket_path", "info_path",
           "request", "is_running", "start", "ready", "stop", "graph_snapshot", "DaemonError", "main"]

PROTOCOL_VERSION = 1
_ENV_KEYS = ("ROS_DOMAIN_ID", "RMW_IMPLEMENTATION", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
             "ROS_LOCALHOST_ONLY", "ROS_DISCOVERY_SERVER", "ROS_SUPER_CLIENT")
_PROFILE_KEYS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
START_TIMEOUT_S = 15.0
SNAPSHOT_S = 0.25


class DaemonError(RuntimeError):
    """The daemon could not be reached or started (the caller falls back to its own node)."""


def idle_s() -> float:
    """Seconds without a request after which a daemon ends (``ROS2LITE_DAEMON_IDLE_S``, default 600)."""
    try:
        return max(1.0, float(os.environ.get("ROS2LITE_DAEMON_IDLE_S", "600")))
    except ValueError:
        return 600.0


def _file_hash(path: str) -> str:
    if not path:
        return ""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


def _netns() -> str:
    # A Unix socket path is reachable from every network namespace, DDS is not: a daemon
    # started in one namespace must not answer for another.
    try:
        return str(os.stat("/proc/self/ns/net").st_ino)
    except OSError:
        return ""


def key_parts(env=None) -> dict:
    """What decides what a daemon can see, as a dict (the input of :func:`daemon_key`)."""
    env = os.environ if env is None else env
    parts = {k: env.get(k, "") for k in _ENV_KEYS}
    parts.update({f"sha256({k})": _file_hash(env.get(k, "")) for k in _PROFILE_KEYS})
    parts.update({"netns": _netns(), "uid": str(os.getuid()), "protocol": str(PROTOCOL_VERSION)})
    return parts


def daemon_key(env=None) -> str:
    """First 16 hex digits of sha256 over the canonical JSON of :func:`key_parts`."""
    text = json.dumps(key_parts(env), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def daemon_dir() -> Path:
    """``$ROS2LITE_DAEMON_DIR`` or ``<tmp>/ros2lite-<uid>`` (created with mode 0700)."""
    d = Path(os.environ.get("ROS2LITE_DAEMON_DIR") or Path(tempfile.gettempdir()) / f"ros2lite-{os.getuid()}")
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    return d


def socket_path(key: str) -> Path:
    return daemon_dir() / f"daemon-{key}.sock"


def info_path(key: str) -> Path:
    return daemon_dir() / f"daemon-{key}.json"


def request(op: str, key: str | None = None, timeout: float = 5.0, **fields) -> dict:
    """Send one request to the daemon of ``key`` (default: this environment's); its JSON answer.

    Raises
    ------
    DaemonError
        If no daemon listens on the socket or it does not answer within ``timeout``.
    """
    key = key or daemon_key()
    path = socket_path(key)
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(str(path))
        s.sendall(json.dumps({"op": op, "v": PROTOCOL_VERSION, **fields}).encode() + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(1 << 16)
            if not chunk:
                break
            buf += chunk
    except OSError as e:   # no socket, refused, timed out
        raise DaemonError(f"no daemon answers on {path}: {e}") from None
    finally:
        s.close()
    try:
        return json.loads(buf)
    except ValueError:
        raise DaemonError(f"the daemon on {path} sent no answer") from None


def is_running(key: str | None = None) -> bool:
    try:
        return bool(request("status", key, timeout=2.0).get("ok"))
    except DaemonError:
        return False


def start(key: str | None = None, timeout: float = START_TIMEOUT_S) -> bool:
    """Start this environment's daemon unless one runs; True if this call started it.

    A lock file keeps two commands that start at once from starting two daemons.
    """
    key = key or daemon_key()
    with open(daemon_dir() / f"daemon-{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if is_running(key):
            return False
        env = dict(os.environ)
        # the daemon must import this package whatever the caller's working directory was
        env["PYTHONPATH"] = child_pythonpath(env.get("PYTHONPATH"))
        log = open(daemon_dir() / f"daemon-{key}.log", "ab")
        subprocess.Popen([sys.executable, "-m", "ros2lite.daemon", "serve", "--key", key], env=env, cwd="/",
                         stdin=subprocess.DEVNULL, stdout=log, stderr=log, start_new_session=True, close_fds=True)
        log.close()
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if is_running(key):
                return True
            time.sleep(0.02)
    raise DaemonError(f"the daemon did not start within {timeout} s (log: {daemon_dir() / f'daemon-{key}.log'})")


def _daemon_pid(key: str) -> int | None:
    """The pid the daemon of ``key`` wrote into its info file, or None."""
    try:
        return int(json.loads(info_path(key).read_text())["pid"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def stop(key: str | None = None) -> bool:
    """Stop this environment's daemon; False if none was running.

    Returns once the daemon's process has exited (its DDS teardown included: with TLS, Fast DDS
    may pause 5 s in it), at most 20 s after the request: whoever stops it (the spawner, at the end
    of a run) leaves no process of it behind.
    """
    key = key or daemon_key()
    pid = _daemon_pid(key)
    try:
        request("stop", key, timeout=5.0)
    except DaemonError:
        return False
    t_end = time.monotonic() + 20.0
    while time.monotonic() < t_end and (socket_path(key).exists() or (pid is not None and process_alive(pid))):
        time.sleep(0.02)
    return True


def graph_snapshot(args=None) -> dict | None:
    """The settled graph from this environment's daemon (started if need be), or None.

    None means: ``--no-daemon`` was given (or ``ROS2LITE_NO_DAEMON=1``), or the daemon could not
    answer; the caller then runs its own node, as before.
    """
    if getattr(args, "no_daemon", False) or os.environ.get("ROS2LITE_NO_DAEMON") == "1":
        return None
    key = daemon_key()
    wait = discovery_timeout() + 5.0
    try:
        try:
            r = request("graph", key, timeout=wait)
        except DaemonError:
            start(key)
            r = request("graph", key, timeout=wait)
    except DaemonError:
        return None
    return r if r.get("ok") else None


# -- the daemon process ------------------------------------------------------------------------
class _Server:
    """The daemon's loop: one rclpy node, a settled view of the graph, requests over the socket."""

    def __init__(self, key: str):
        from ros2lite import discovery  # imports rclpy: only the daemon process pays for it
        self.discovery = discovery
        self.key = key
        self.sock_path = socket_path(key)
        self.cli = discovery.CliNode(None, node_name=f"_ros2cli_daemon_{os.getpid()}")
        self.cli.__enter__()
        self.node = self.cli.node
        self.own = self.node.get_fully_qualified_name()
        self.t0 = time.monotonic()
        self.last_request = self.t0
        self.snap = None
        self.last_change = self.t0
        self.resolved_at = None    # last_change for which endpoints were found resolved
        self.pending = []          # (connection, t_received)
        if self.sock_path.exists():
            self.sock_path.unlink()   # the starter holds the lock and saw no daemon answer
        self.srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.srv.bind(str(self.sock_path))
        os.chmod(self.sock_path, 0o600)
        self.srv.listen(64)
        self.srv.setblocking(False)
        self.inode = os.stat(self.sock_path).st_ino

    def settled(self, now: float) -> bool:
        g = self.discovery
        if now - self.t0 < g.LIST_MIN_S or now - self.last_change < g.SETTLE_S:
            return False
        if all(n == self.own for n in self.snap[0]) and now - self.t0 < g.EMPTY_WAIT_S:
            return False
        if self.resolved_at != self.last_change:
            if not g.endpoints_resolved(self.node):
                return False
            self.resolved_at = self.last_change
        return True

    def answer(self, now: float) -> dict:
        g, node = self.discovery, self.node
        names = [n for n in g.live_node_names(node, True) if n != self.own]
        hidden = set(g.node_names(node, True)) - set(g.node_names(node, False))
        topics = g.topic_names_and_types(node, True)
        services = g.service_names_and_types(node, True)
        return {"ok": True, "own": self.own, "age_s": now - self.t0,
                "nodes_all": names, "nodes": [n for n in names if n not in hidden],
                "topics_all": topics, "topics": [t for t in topics if not g.is_hidden(t[0])],
                "services_all": services, "services": [s for s in services if not g.is_hidden(s[0])]}

    def _accept(self):
        while True:
            try:
                conn, _ = self.srv.accept()
            except BlockingIOError:
                return
            conn.settimeout(2.0)
            try:
                line = b""
                while not line.endswith(b"\n"):
                    chunk = conn.recv(4096)
                    if not chunk:
                        break
                    line += chunk
                req = json.loads(line or b"{}")
            except (OSError, ValueError):
                conn.close()
                continue
            self.last_request = time.monotonic()
            op = req.get("op")
            if req.get("v") != PROTOCOL_VERSION:
                self._send(conn, {"ok": False,
                                  "error": f"protocol {req.get('v')!r}, this daemon speaks {PROTOCOL_VERSION}"})
            elif op == "status":
                self._send(conn, {"ok": True, "pid": os.getpid(), "key": self.key, "age_s": time.monotonic() - self.t0,
                                  "parts": key_parts()})
            elif op == "stop":
                self._send(conn, {"ok": True, "stopping": True})
                raise SystemExit(0)
            elif op == "graph":
                self.pending.append((conn, time.monotonic()))
            else:
                self._send(conn, {"ok": False, "error": f"unknown op {op!r}"})

    @staticmethod
    def _send(conn, data):
        try:
            conn.sendall(json.dumps(data).encode() + b"\n")
        except OSError:
            pass   # the client left: nothing to answer
        finally:
            conn.close()

    def _socket_is_ours(self) -> bool:
        try:
            return os.stat(self.sock_path).st_ino == self.inode
        except OSError:
            return False

    def run(self) -> int:
        g = self.discovery
        limit = g.MAX_WAIT_S
        idle = idle_s()
        last_look = -1.0
        while True:
            self.cli.spin_once(0.02)
            now = time.monotonic()
            # Looking at the graph costs a few ms at N = 40: every SNAPSHOT_S while idle (a change
            # is then seen at most that late), at every turn while a request waits.
            if self.pending or now - last_look >= SNAPSHOT_S:
                last_look = now
                snap = g._snapshot(self.node)
                if snap != self.snap:
                    self.snap, self.last_change = snap, now
            self._accept()
            if self.pending:
                ok = self.settled(now)
                keep = []
                for conn, t in self.pending:
                    if ok or now - t >= limit:
                        self._send(conn, self.answer(now))
                    else:
                        keep.append((conn, t))
                self.pending = keep
            if now - self.last_request > idle or not self._socket_is_ours():
                return 0

    def close(self):
        try:
            if self._socket_is_ours():
                self.sock_path.unlink()
            info_path(self.key).unlink(missing_ok=True)
        except OSError:
            pass


def serve(key: str) -> int:
    """Run the daemon of ``key`` in this process until it is stopped or idle."""
    if key != daemon_key():
        print(f"error: key {key} is not this environment's ({daemon_key()})", file=sys.stderr)
        return 2
    server = _Server(key)
    info = {"pid": os.getpid(), "key": key, "parts": key_parts(), "started": time.time()}
    text = json.dumps(info, indent=1).encode()
    atomic_file(info_path(key), lambda f: f.write(text))
    rc = 0
    try:
        rc = server.run()
    except SystemExit as e:
        rc = int(e.code or 0)
    except KeyboardInterrupt:
        rc = 0
    finally:
        server.close()
        try:
            server.cli.__exit__(None, None, None)
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            # DDS destructors at interpreter exit are the one place left to hang (soft_arm.runtime)
            os._exit(rc)
    return rc


def ready(key: str | None = None) -> bool:
    """Start this environment's daemon unless one runs, and return once it answers a listing at once.

    The daemon answers a graph request only when its view has settled (the discovery rules of a
    direct listing: :data:`ros2lite.discovery.LIST_MIN_S` after its start at least), so a caller
    that has waited here knows that the next listing will not wait. False if it did not start or
    did not answer within the discovery bound.
    """
    key = key or daemon_key()
    try:
        start(key)
        return bool(request("graph", key, timeout=discovery_timeout() + 5.0).get("ok"))
    except DaemonError:
        return False


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ros2lite.daemon", description="the ros2lite daemon process")
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("serve")
    s.add_argument("--key", required=True)
    sub.add_parser("ready", help="start the daemon if need be; exit 0 once it has a settled view of the graph")
    args = ap.parse_args(argv)
    if args.cmd == "ready":
        return 0 if ready() else 1
    return serve(args.key)


if __name__ == "__main__":
    sys.exit(main())
