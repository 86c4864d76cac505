"""Entry point of the ``ros2`` console script.

If a real ``ros2`` (a full ROS 2 install) is on the PATH outside this environment, it is
executed unchanged with the same arguments: its Python modules would not import here.
Otherwise the verbs of this package answer, with ros2cli's names, options, output and exit
codes: a verb that returns a string prints it on stderr and exits 1; argparse usage errors
exit 2; Ctrl-C ends a streaming verb (echo, hz, pub) quietly with exit status 0.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from ros2lite.cliargs import Parser

__all__ = ["main", "find_real_ros2", "build_parser"]

# Set in the environment of a delegated ros2 so that two environments can never bounce a
# command back and forth; ROS2LITE_NO_DELEGATE=1 forces the built-in verbs.
_DELEGATED = "ROS2LITE_DELEGATED"
_NO_DELEGATE = "ROS2LITE_NO_DELEGATE"


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve()
    except OSError:
        return False


def _is_ours(path: Path) -> bool:
    # another environment's copy of this script: its entry point names ros2lite
    try:
        with open(path, "rb") as fh:
            return b"ros2lite" in fh.read(4096)
    except OSError:
        return False


def find_real_ros2(path_env: str | None = None) -> str | None:
    """The first executable ``ros2`` on PATH that is not this environment's (None if none).

    PATH entries equal to this environment's ``bin`` directory are skipped, as is any file that
    resolves to the running script or is another copy of it.
    """
    path_env = os.environ.get("PATH", "") if path_env is None else path_env
    venv_bin = Path(sys.prefix) / "bin"
    me = Path(sys.argv[0]) if sys.argv and sys.argv[0] else None
    for entry in path_env.split(os.pathsep):
        if not entry:
            continue
        d = Path(entry)
        if _same(d, venv_bin):
            continue
        cand = d / "ros2"
        if not (cand.is_file() and os.access(cand, os.X_OK)):
            continue
        if me is not None and _same(cand, me):
            continue
        if _is_ours(cand):
            continue
        return str(cand)
    return None


def build_parser() -> argparse.ArgumentParser:
    from ros2lite.verbs import daemon, interface, node, param, service, topic  # rcl_interfaces: with the parser only
    parser = Parser(
        prog="ros2", description="ros2 is an extensible command-line tool for ROS 2.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(title="Commands",
                                metavar="Call `ros2 <command> -h` for more detailed usage.")
    for module in (daemon, interface, node, param, service, topic):
        module.register(sub)
    parser.set_defaults(func=lambda args: parser.print_help() or 0)
    return parser


def _quiet_exit(code: int) -> int:
    # stdout may be a closed pipe (`ros2 topic echo ... | head`): drop what is still buffered
    try:
        sys.stdout.flush()
    except (BrokenPipeError, OSError, ValueError):
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):
            pass
    return code


def main(argv: list[str] | None = None) -> int:
    """Run one ``ros2`` command; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not os.environ.get(_DELEGATED) and not os.environ.get(_NO_DELEGATE):
        real = find_real_ros2()
        if real is not None:
            env = dict(os.environ, **{_DELEGATED: "1"})
            os.execve(real, [real] + argv, env)
    try:
        # line-buffered output: a piped `echo`/`hz` shows each message as it arrives
        sys.stdout.reconfigure(line_buffering=True)
    except (AttributeError, ValueError):
        pass
    try:
        args = build_parser().parse_args(argv)
        rc = args.func(args)
    except KeyboardInterrupt:  # as ros2cli's main: rc = signal.SIGINT
        return _quiet_exit(int(signal.SIGINT))
    except BrokenPipeError:
        return _quiet_exit(0)
    except Exception as exc:
        # rclpy: only after an error (ros2lite/__main__ loads no ROS)
        from rclpy.executors import ExternalShutdownException
        if isinstance(exc, ExternalShutdownException):  # SIGINT seen first by rclpy
            return _quiet_exit(int(signal.SIGINT))
        if isinstance(exc, RuntimeError):
            print(str(exc), file=sys.stderr)
            return _quiet_exit(1)
        raise
    if isinstance(rc, str):
        print(rc, file=sys.stderr)
        return _quiet_exit(1)
    return _quiet_exit(int(rc or 0))


def _entry():
    try:
        code = main()
    except KeyboardInterrupt:  # Ctrl-C during start-up or shut-down
        code = int(signal.SIGINT)
    # a second Ctrl-C while rclpy tears down must not print a traceback either
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(code)


if __name__ == "__main__":
    _entry()
