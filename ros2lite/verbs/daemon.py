"""``ros2 daemon start|stop|status``: the graph daemon of this environment (``ros2lite.daemon``)."""

from __future__ import annotations

from ros2lite import cliargs, daemon


def register(sub):
    verbs = cliargs.add_command(sub, "daemon", "Various daemon related sub-commands")
    v = verbs.add_parser("start", help="Start the daemon if it isn't running",
                         description="Start the daemon if it isn't running")
    v.set_defaults(func=start)
    v = verbs.add_parser("stop", help="Stop the daemon if it is running",
                         description="Stop the daemon if it is running")
    v.set_defaults(func=stop)
    v = verbs.add_parser("status", help="Output the status of the daemon",
                         description="Output the status of the daemon")
    v.set_defaults(func=status)


def start(args):
    try:
        started = daemon.start()
    except daemon.DaemonError as e:
        return str(e)
    print("The daemon has been started" if started else "The daemon is already running")
    return 0


def stop(args):
    print("The daemon has been stopped" if daemon.stop() else "The daemon is not running")
    return 0


def status(args):
    """Exit status 0 when this environment's daemon runs, 1 when it does not."""
    key = daemon.daemon_key()
    if daemon.is_running(key):
        print(f"The daemon is running (key {key}, socket {daemon.socket_path(key)})")
        return 0
    print("The daemon is not running")
    return 1
