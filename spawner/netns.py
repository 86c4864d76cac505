"""Test hosts on one machine: network namespaces joined by veth pairs and a bridge (ROS-free).

For a deployment plan, :class:`NetnsHosts` makes one namespace per plan host (``<prefix>-<host>``,
interface ``eth0`` with the plan address /24, ``lo`` up) and one switch namespace
(``<prefix>-sw``) holding a bridge and the other end of every veth pair. Nothing is created in
the machine's own namespace except for the moment a veth pair exists before both ends are moved
out, so traffic stays inside: no default route, no link to the machine's interfaces, addresses
that exist only there. Every namespace it made is deleted on exit (deleting a namespace deletes
its veth ends), also on an exception or a signal (the context manager and :func:`cleanup_prefix`).

Byte counters of the switch-side veth ends (``link_bytes``) prove that data crossed the links;
``set_link(host, up)`` takes a host's link down and up for the fault tests. :func:`run_plan`
runs a deployment plan across such hosts (``scripts/netns_hosts.py`` is its command).

Needs root and ``ip netns``; :func:`available` says why not otherwise (the tests skip with it).
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import string
import subprocess
import sys
import time
from pathlib import Path

from spawner import ROOT
from spawner.plan import read_plan

__all__ = ["NetnsHosts", "available", "cleanup_prefix", "random_prefix", "run_plan", "sigterm_as_interrupt"]


def _ip(*args, check=True):
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


def available() -> str:
    """'' if namespaces can be made here, else a one-line reason."""
    if os.geteuid() != 0:
        return "needs root (ip netns add)"
    if shutil.which("ip") is None:
        return "needs the ip command (iproute2)"
    probe = f"sa-probe{os.getpid()}"
    r = _ip("netns", "add", probe, check=False)
    if r.returncode != 0:
        return f"ip netns add failed: {r.stderr.strip()[:120]}"
    _ip("netns", "del", probe, check=False)
    return ""


def random_prefix() -> str:
    """``sa-`` and four random letters: names no one else on the machine uses."""
    return "sa-" + "".join(random.SystemRandom().choice(string.ascii_lowercase) for _ in range(4))


def cleanup_prefix(prefix: str) -> list:
    """Delete every namespace whose name starts with ``prefix-`` (ours only: the prefix is ours)."""
    if not prefix.startswith("sa-") or len(prefix) < 5:
        raise ValueError(f"prefix={prefix!r}: only sa-XXXX prefixes made by this module are removed")
    gone = []
    for line in _ip("netns", "list", check=False).stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        if name.startswith(prefix + "-"):
            _ip("netns", "del", name, check=False)
            gone.append(name)
    return gone


class NetnsHosts:
    """The namespaces of one plan's hosts (a context manager: made on enter, removed on exit).

    Parameters
    ----------
    hosts : list of (name, address)
        Plan host names and their IPv4 addresses (one /24 for all).
    prefix : str, optional
        Namespace prefix (default :func:`random_prefix`).
    """

    def __init__(self, hosts, prefix: str | None = None):
        self.hosts = [(str(n), str(a)) for n, a in hosts]
        self.prefix = prefix or random_prefix()
        self.sw = f"{self.prefix}-sw"
        self.made = []

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def _veth(self, i: int) -> str:
        # Interface names are at most 15 characters.
        return f"{self.prefix.replace('-', '')[:8]}v{i}"

    def __enter__(self):
        try:
            self.create()
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc):
        self.remove()

    def create(self) -> None:
        existing = _ip("netns", "list", check=False).stdout
        for name in [self.sw] + [self.ns(h) for h, _ in self.hosts]:
            if name in existing.split():
                raise RuntimeError(f"namespace {name} exists already")
        _ip("netns", "add", self.sw)
        self.made.append(self.sw)
        _ip("-n", self.sw, "link", "set", "lo", "up")
        _ip("-n", self.sw, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.sw, "link", "set", "br0", "up")
        for i, (h, addr) in enumerate(self.hosts):
            ns = self.ns(h)
            _ip("netns", "add", ns)
            self.made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            v = self._veth(i)
            # The pair is made inside the switch namespace, one end then moved to the host's:
            # it never exists in the machine's own namespace.
            _ip("-n", self.sw, "link", "add", v, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", self.sw, "link", "set", v, "master", "br0")
            _ip("-n", self.sw, "link", "set", v, "up")
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")

    def remove(self) -> None:
        for name in reversed(self.made):
            _ip("netns", "del", name, check=False)
        self.made = []

    def exec_argv(self, host: str, argv) -> list:
        """``argv`` run inside the namespace of ``host``."""
        return ["ip", "netns", "exec", self.ns(host), *map(str, argv)]

    def set_link(self, host: str, up: bool) -> None:
        """Take the link of ``host`` down or up (its switch-side veth end)."""
        i = [h for h, _ in self.hosts].index(host)
        _ip("-n", self.sw, "link", "set", self._veth(i), "up" if up else "down")

    def link_bytes(self, host: str) -> dict:
        """Bytes the switch received from and sent to ``host`` over its link."""
        i = [h for h, _ in self.hosts].index(host)
        r = subprocess.run(["ip", "netns", "exec", self.sw, "cat",
                            f"/sys/class/net/{self._veth(i)}/statistics/rx_bytes",
                            f"/sys/class/net/{self._veth(i)}/statistics/tx_bytes"],
                           capture_output=True, text=True, check=True)
        rx, tx = (int(v) for v in r.stdout.split())
        return {"from_host": rx, "to_host": tx}

    def pids(self, host: str) -> list:
        """Processes still running inside the namespace of ``host``."""
        return [int(p) for p in _ip("netns", "pids", self.ns(host), check=False).stdout.split()]

    def has_default_route(self, host: str) -> bool:
        return bool(_ip("-n", self.ns(host), "route", "show", "default", check=False).stdout.strip())


def _raise_interrupt(*_):
    raise KeyboardInterrupt()


def sigterm_as_interrupt():
    """SIGTERM raises KeyboardInterrupt from now on, as SIGINT does, so that the namespaces'
    context managers still remove them; returns the previous handler."""
    return signal.signal(signal.SIGTERM, _raise_interrupt)


def run_plan(plan_path, out, *, order=None, spawn_args=(), prefix=None, timeout=600.0, on_running=None,
             stagger_s=1.0, extra_hosts=(), on_created=None, on_finished=None) -> dict:
    """Run a plan across namespaces; returns ``{"status": {host: rc}, "bytes": {host: {...}}, ...}``.

    ``on_running(hosts, procs)`` (optional) is called once every spawner is started, inside the
    namespaces' lifetime (the fault tests take links down from there). ``extra_hosts``: more
    ``(name, address)`` namespaces on the same switch that run no spawner (strangers of the
    security tests); ``on_created(hosts)`` is called once the namespaces exist, before any spawner
    starts, and ``on_finished(hosts)`` once every spawner has ended, before the leftovers are
    counted (a capture on the links, from before the start until after the run).
    """
    spawn_script = ROOT / "scripts" / "spawn.py"
    plan = read_plan(plan_path)
    names = [h.name for h in plan.hosts]
    order = list(order or names)
    out = Path(out)
    procs = {}
    with NetnsHosts([(h.name, h.address) for h in plan.hosts] + list(extra_hosts), prefix=prefix) as hosts:
        if on_created is not None:
            on_created(hosts)
        old = sigterm_as_interrupt()
        try:
            for i, name in enumerate(order):
                if i:
                    time.sleep(stagger_s)
                argv = hosts.exec_argv(name, [sys.executable, str(spawn_script), "--plan",
                                              str(Path(plan_path).resolve()), "--host", name, "--out",
                                              str((out / name).resolve()), *spawn_args])
                (out).mkdir(parents=True, exist_ok=True)
                log = open(out / f"{name}.console.log", "wb")
                procs[name] = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                               start_new_session=True, cwd=ROOT)
                log.close()
            if on_running is not None:
                on_running(hosts, procs)
            t_end = time.monotonic() + timeout
            while any(p.poll() is None for p in procs.values()) and time.monotonic() < t_end:
                time.sleep(0.2)
            bytes_ = {name: hosts.link_bytes(name) for name in names}
            default_routes = {name: hosts.has_default_route(name) for name in names}
        finally:
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in procs.values():
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
            signal.signal(signal.SIGTERM, old)
        if on_finished is not None:
            on_finished(hosts)
        time.sleep(0.5)
        left = {name: len(hosts.pids(name)) for name in names}
        prefix = hosts.prefix
    return {"status": {n: procs[n].returncode for n in names}, "bytes": bytes_, "default_route": default_routes,
            "left_running": left,
            "prefix": prefix, "out": str(out)}
