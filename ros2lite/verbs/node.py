"""``ros2 node list`` and ``ros2 node info``."""

from __future__ import annotations

import sys

from ros2lite import cliargs, daemon

discovery = cliargs.lazy_module("ros2lite.discovery")

NONUNIQUE = ("WARNING: Be aware that there are nodes in the graph that share an exact name, "
             "which can have unintended side effects.")


def register(sub):
    verbs = cliargs.add_command(sub, "node", "Various node related sub-commands")

    v = verbs.add_parser("list", help="Output a list of available nodes",
                         description="Output a list of available nodes")
    cliargs.add_strategy_arguments(v)
    v.add_argument("-a", "--all", action="store_true", help="Display all nodes even hidden ones")
    v.add_argument("-c", "--count-nodes", action="store_true",
                   help="Only display the number of nodes discovered")
    v.set_defaults(func=node_list)

    v = verbs.add_parser("info", help="Output information about a node",
                         description="Output information about a node")
    cliargs.add_strategy_arguments(v)
    v.add_argument("node_name", help="Fully qualified node name to request information")
    v.add_argument("--include-hidden", action="store_true",
                   help="Display hidden topics, services, and actions as well")
    v.set_defaults(func=node_info)


def node_list(args):
    snap = daemon.graph_snapshot(args)
    if snap is not None:
        names = snap["nodes_all" if args.all else "nodes"]
    else:
        with discovery.CliNode(args) as cli:
            discovery.wait_for_graph(cli)
            names = discovery.live_node_names(cli.node, include_hidden=args.all)
            own = cli.node.get_fully_qualified_name()
            names = [n for n in names if n != own]
    if args.count_nodes:
        print(len(names))
    elif names:
        if len(set(names)) != len(names):
            print(NONUNIQUE, file=sys.stderr)
        print(*names, sep="\n")
    return 0


def _split(full: str) -> tuple[str, str]:
    ns, _, name = full.rpartition("/")
    return name, ns or "/"


def _print_names_and_types(items):
    print(*[f"    {name}: {', '.join(types)}" for name, types in items], sep="\n")


def node_info(args):
    target = args.node_name
    with discovery.CliNode(args) as cli:
        node = cli.node
        discovery.wait_for_graph(cli, until=lambda: target in discovery.node_names(node, True))
        discovery.wait_for_graph(cli)  # then let its endpoints arrive too
        count = discovery.node_names(node, True).count(target)
        if count == 0:
            return f"Unable to find node '{target}'"
        if count > 1:
            print(f"There are {count} nodes in the graph with the exact name \"{target}\". "
                  "You are seeing information about only one of them.", file=sys.stderr)
        name, ns = _split(target)
        keep = args.include_hidden

        def filt(items):
            return sorted((n, list(t)) for n, t in items if keep or not discovery.is_hidden(n))

        print(target)
        print("  Subscribers:")
        _print_names_and_types(filt(node.get_subscriber_names_and_types_by_node(name, ns)))
        print("  Publishers:")
        _print_names_and_types(filt(node.get_publisher_names_and_types_by_node(name, ns)))
        print("  Service Servers:")
        _print_names_and_types(filt(node.get_service_names_and_types_by_node(name, ns)))
        print("  Service Clients:")
        _print_names_and_types(filt(node.get_client_names_and_types_by_node(name, ns)))
        actions_s, actions_c = _actions(node, name, ns)
        print("  Action Servers:")
        _print_names_and_types(filt(actions_s))
        print("  Action Clients:")
        _print_names_and_types(filt(actions_c))
    return 0


def _actions(node, name, ns):
    try:
        # rclpy: loaded when the verb runs (`ros2 --help` loads no ROS; ros2lite/cliargs.py)
        from rclpy.action import (get_action_client_names_and_types_by_node,
                                  get_action_server_names_and_types_by_node)
        return (get_action_server_names_and_types_by_node(node, name, ns),
                get_action_client_names_and_types_by_node(node, name, ns))
    except Exception:  # no rcl_action support in this install: report none
        return [], []
