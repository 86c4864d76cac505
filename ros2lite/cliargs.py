"""The command-line options shared by the verbs, and lazy imports: no rclpy here.

Building the parser must stay cheap, because a listing answered by the daemon
(``ros2lite.daemon``) never needs rclpy at all; the verbs therefore reach ``ros2lite.discovery``
(which loads rclpy) through :func:`lazy_module`, on first use.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re

from common.cli_errors import see_help

__all__ = ["Parser", "add_command", "add_strategy_arguments", "add_qos_arguments", "nonnegative_int", "lazy_module",
           "discovery_timeout", "QOS_PROFILES", "QOS_RELIABILITY", "QOS_DURABILITY", "QOS_HISTORY"]

# The names of ros2cli's --qos-* choices; ros2lite.discovery maps them to rclpy's policies.
QOS_PROFILES = ("system_default", "sensor_data", "services_default", "parameters", "parameter_events",
                "action_status_default", "best_available", "unknown")
QOS_RELIABILITY = ("system_default", "reliable", "best_effort", "best_available", "unknown")
QOS_DURABILITY = ("system_default", "transient_local", "volatile", "best_available", "unknown")
QOS_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")


class Parser(argparse.ArgumentParser):
    """argparse as ros2cli uses it, with one fix to its errors: a verb argparse does not know is named
    ``command`` (the stock message names it by the help metavar, "argument Call `ros2 param
    <command> -h` for more detailed usage.: invalid choice: ..."), and the message ends as every CLI's of
    the project does, ``(see PROG --help)`` (``common.cli_errors.see_help``). Usage and exit status 2 as argparse."""

    _METAVAR = re.compile(r"argument Call `ros2 [^`]*` for more detailed usage\.: ")

    def error(self, message):
        super().error(f"{self._METAVAR.sub('argument command: ', message)} {see_help(self.prog)}")


def discovery_timeout() -> float:
    """Upper bound of every discovery wait, s (``ROS2LITE_DISCOVERY_TIMEOUT``, default 15)."""
    return float(os.environ.get("ROS2LITE_DISCOVERY_TIMEOUT", "15"))


class _LazyModule:
    def __init__(self, name):
        self._name = name
        self._mod = None

    def __getattr__(self, attr):
        if self._mod is None:
            self._mod = importlib.import_module(self._name)
        return getattr(self._mod, attr)


def lazy_module(name: str):
    """A stand-in for module ``name`` that imports it on first attribute access."""
    return _LazyModule(name)


def add_command(sub, name: str, what: str):
    """Register ``ros2 NAME`` (alone it prints its help); returns the sub-parsers of its verbs."""
    p = sub.add_parser(name, help=what, description=what)
    p.set_defaults(func=lambda args: p.print_help() or 0)
    return p.add_subparsers(title="Commands", metavar=f"Call `ros2 {name} <command> -h` for more detailed usage.")


def add_strategy_arguments(parser):
    """ros2cli's node-strategy options (``--spin-time``, ``-s``, ``--no-daemon``)."""
    parser.add_argument("--spin-time", type=float, default=0.5, metavar="SPIN_TIME",
                        help="Minimum time in seconds to wait for discovery (default: 0.5; a "
                             "query also waits until the graph has stopped changing)")
    parser.add_argument("-s", "--use-sim-time", action="store_true",
                        help="Enable ROS simulation time")
    parser.add_argument("--no-daemon", action="store_true",
                        help="Do not spawn nor use an already running daemon")


def nonnegative_int(text):
    """argparse type: an integer >= 0 (ros2cli's message for anything else)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError("value must be non-negative integer")
    return value


def add_qos_arguments(parser, entity: str, default_profile: str):
    """ros2cli's ``--qos-*`` options for a publisher or subscription."""
    parser.add_argument("--qos-profile", choices=list(QOS_PROFILES), default=default_profile,
                        help=f"Quality of service preset profile to {entity} with "
                             f"(default: {default_profile})")
    parser.add_argument("--qos-depth", metavar="N", type=nonnegative_int, default=None,
                        help=f"Queue size setting to {entity} with (overrides depth value of "
                             "--qos-profile option)")
    parser.add_argument("--qos-history", choices=list(QOS_HISTORY), default=None,
                        help=f"History of samples setting to {entity} with (overrides history "
                             "value of --qos-profile option)")
    parser.add_argument("--qos-reliability", choices=list(QOS_RELIABILITY), default=None,
                        help=f"Quality of service reliability setting to {entity} with "
                             "(overrides reliability value of --qos-profile option)")
    parser.add_argument("--qos-durability", choices=list(QOS_DURABILITY), default=None,
                        help=f"Quality of service durability setting to {entity} with "
                             "(overrides durability value of --qos-profile option)")
