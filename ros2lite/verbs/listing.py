"""``list`` and ``type`` of ``ros2 topic`` and ``ros2 service``: one implementation for both kinds.

A kind is ``"topic"`` or ``"service"``; its flags (``--count-topics``, ``--include-hidden-services``),
the daemon's keys (``topics``, ``services_all``) and the graph lookups
(``ros2lite.discovery.topic_names_and_types``) are named after it.
"""

from __future__ import annotations

from ros2lite import cliargs, daemon

discovery = cliargs.lazy_module("ros2lite.discovery")

__all__ = ["add_list_verb", "add_type_verb", "find_types", "list_names", "print_types"]


def add_list_verb(verbs, kind: str) -> None:
    """``list`` with ``-t``, ``-c`` and ``--include-hidden-KINDs``."""
    what = f"Output a list of available {kind}s"
    v = verbs.add_parser("list", help=what, description=what)
    cliargs.add_strategy_arguments(v)
    v.add_argument("-t", "--show-types", action="store_true",
                   help=f"Additionally show the {kind} type")
    v.add_argument("-c", f"--count-{kind}s", action="store_true",
                   help=f"Only display the number of {kind}s discovered")
    v.add_argument(f"--include-hidden-{kind}s", action="store_true",
                   help=f"Consider hidden {kind}s as well")
    v.set_defaults(func=lambda args: list_names(args, kind))


def add_type_verb(verbs, kind: str, what: str, example: str) -> None:
    """``type KIND_NAME`` with ``--include-hidden-KINDs``; ``what`` is the verb's help line."""
    v = verbs.add_parser("type", help=what, description=what)
    cliargs.add_strategy_arguments(v)
    v.add_argument(f"{kind}_name", help=f"Name of the ROS {kind} to get type (e.g. '{example}')")
    v.add_argument(f"--include-hidden-{kind}s", action="store_true",
                   help=f"Consider hidden {kind}s as well")
    v.set_defaults(func=lambda args: print_types(args, kind))


def _names_and_types(cli, kind: str, include_hidden: bool):
    return getattr(discovery, f"{kind}_names_and_types")(cli.node, include_hidden)


def find_types(cli, kind: str, name: str, include_hidden: bool = True):
    """The types of ``name`` once the graph shows it, or None if it does not within the discovery wait."""
    def lookup():
        for n, t in _names_and_types(cli, kind, include_hidden):
            if n == name:
                return t
        return None

    discovery.wait_for_graph(cli, until=lambda: lookup() is not None)
    return lookup()


def _snapshot_names(args, kind: str):
    """The daemon's list of ``[name, [types]]`` for the kind, or None when no daemon answers."""
    snap = daemon.graph_snapshot(args)
    if snap is None:
        return None
    return snap[f"{kind}s_all" if getattr(args, f"include_hidden_{kind}s") else f"{kind}s"]


def list_names(args, kind: str) -> int:
    """``ros2 KIND list``: one name a line (``-t``: with its types; ``-c``: only the count)."""
    items = _snapshot_names(args, kind)
    if items is None:
        with discovery.CliNode(args) as cli:
            discovery.wait_for_graph(cli)
            items = _names_and_types(cli, kind, getattr(args, f"include_hidden_{kind}s"))
    if getattr(args, f"count_{kind}s"):
        print(len(items))
        return 0
    for name, types in items:
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def print_types(args, kind: str) -> int:
    """``ros2 KIND type NAME``: its types, one a line; 1 when the graph does not show it."""
    name = getattr(args, f"{kind}_name")
    items = _snapshot_names(args, kind)
    if items is not None:
        types = dict(items).get(name)
    else:
        with discovery.CliNode(args) as cli:
            types = find_types(cli, kind, name, getattr(args, f"include_hidden_{kind}s"))
    if types is None:
        return 1
    for t in types:
        print(t)
    return 0
