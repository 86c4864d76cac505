"""``ros2 param list|get|set|describe|dump`` through rclpy's parameter client."""

from __future__ import annotations

import sys

import yaml
from rcl_interfaces.msg import ParameterType

from ros2lite import cliargs

discovery = cliargs.lazy_module("ros2lite.discovery")

_SERVICE_WAIT_S = 5.0
_LABELS = {
    ParameterType.PARAMETER_BOOL: ("Boolean value is:", "bool_value"),
    ParameterType.PARAMETER_INTEGER: ("Integer value is:", "integer_value"),
    ParameterType.PARAMETER_DOUBLE: ("Double value is:", "double_value"),
    ParameterType.PARAMETER_STRING: ("String value is:", "string_value"),
    ParameterType.PARAMETER_BYTE_ARRAY: ("Byte values are:", "byte_array_value"),
    ParameterType.PARAMETER_BOOL_ARRAY: ("Boolean values are:", "bool_array_value"),
    ParameterType.PARAMETER_INTEGER_ARRAY: ("Integer values are:", "integer_array_value"),
    ParameterType.PARAMETER_DOUBLE_ARRAY: ("Double values are:", "double_array_value"),
    ParameterType.PARAMETER_STRING_ARRAY: ("String values are:", "string_array_value"),
}
_TYPE_NAMES = {ParameterType.PARAMETER_NOT_SET: "not set", ParameterType.PARAMETER_BOOL: "boolean",
               ParameterType.PARAMETER_INTEGER: "integer", ParameterType.PARAMETER_DOUBLE: "double",
               ParameterType.PARAMETER_STRING: "string",
               ParameterType.PARAMETER_BYTE_ARRAY: "byte array",
               ParameterType.PARAMETER_BOOL_ARRAY: "boolean array",
               ParameterType.PARAMETER_INTEGER_ARRAY: "integer array",
               ParameterType.PARAMETER_DOUBLE_ARRAY: "double array",
               ParameterType.PARAMETER_STRING_ARRAY: "string array"}


def register(sub):
    verbs = cliargs.add_command(sub, "param", "Various param related sub-commands")

    v = verbs.add_parser("list", help="Output a list of available parameters",
                         description="Output a list of available parameters")
    cliargs.add_strategy_arguments(v)
    v.add_argument("node_name", nargs="?", help="Name of the ROS node")
    v.add_argument("--include-hidden-nodes", action="store_true",
                   help="Consider hidden nodes as well")
    v.add_argument("--param-prefixes", nargs="+", default=[],
                   help="Only list parameters with the provided prefixes")
    v.add_argument("--param-type", action="store_true",
                   help="Print parameter types with parameter names")
    v.set_defaults(func=param_list)

    v = verbs.add_parser("get", help="Get parameter", description="Get parameter")
    cliargs.add_strategy_arguments(v)
    v.add_argument("node_name", help="Name of the ROS node")
    v.add_argument("--include-hidden-nodes", action="store_true",
                   help="Consider hidden nodes as well")
    v.add_argument("parameter_name", help="Name of the parameter")
    v.add_argument("--hide-type", action="store_true", help="Hide the type information")
    v.set_defaults(func=param_get)

    v = verbs.add_parser("set", help="Set parameter", description="Set parameter")
    cliargs.add_strategy_arguments(v)
    v.add_argument("node_name", help="Name of the ROS node")
    v.add_argument("--include-hidden-nodes", action="store_true",
                   help="Consider hidden nodes as well")
    v.add_argument("parameter_name", help="Name of the parameter")
    v.add_argument("value", help="Value of the parameter")
    v.set_defaults(func=param_set)

    v = verbs.add_parser("describe", help="Show descriptive information about declared parameters",
                         description="Show descriptive information about declared parameters")
    cliargs.add_strategy_arguments(v)
    v.add_argument("node_name", help="Name of the ROS node")
    v.add_argument("--include-hidden-nodes", action="store_true",
                   help="Consider hidden nodes as well")
    v.add_argument("parameter_names", nargs="+", help="Names of the parameters")
    v.set_defaults(func=param_describe)

    v = verbs.add_parser("dump", help="Show all of the parameters of a node in a YAML file format",
                         description="Show all of the parameters of a node in a YAML file format")
    cliargs.add_strategy_arguments(v)
    v.add_argument("node_name", help="Name of the ROS node")
    v.add_argument("--include-hidden-nodes", action="store_true",
                   help="Consider hidden nodes as well")
    v.set_defaults(func=param_dump)


def _wait_node(cli, name, include_hidden):
    discovery.wait_for_graph(cli, until=lambda: name in discovery.node_names(cli.node, include_hidden))
    return name in discovery.node_names(cli.node, include_hidden)


def _client(cli, name):
    # rclpy: loaded when the verb runs (`ros2 --help` loads no ROS; ros2lite/cliargs.py)
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(cli.node, name)
    if not client.wait_for_services(timeout_sec=_SERVICE_WAIT_S):
        return None
    return client


_NO_NODE = "Node not found"


def _connect(cli, target, include_hidden):
    """(parameter client of ``target``, None), or (None, ros2cli's error text)."""
    if not _wait_node(cli, target, include_hidden):
        return None, _NO_NODE
    client = _client(cli, target)
    if client is None:
        return None, f"Wait for service timed out waiting for parameter services for node {target}"
    return client, None


def _call(cli, future):
    cli.executor.spin_until_future_complete(future, timeout_sec=_SERVICE_WAIT_S)
    if not future.done():
        raise RuntimeError("Timed out waiting for the parameter service response")
    if future.exception() is not None:
        raise RuntimeError(f"Exception while calling service: {future.exception()!r}")
    return future.result()


def param_list(args):
    with discovery.CliNode(args) as cli:
        discovery.wait_for_graph(cli)
        names = discovery.node_names(cli.node, args.include_hidden_nodes)
        target = discovery.absolute_name(args.node_name) if args.node_name else None
        if target:
            if not _wait_node(cli, target, args.include_hidden_nodes):
                return "Node not found"
            names = [target]
        services = {n for n, _ in discovery.service_names_and_types(cli.node, True)}
        for name in sorted(set(names)):
            if f"{name}/list_parameters" not in services and not target:
                continue
            client = _client(cli, name)
            if client is None:
                print(f"Wait for service timed out waiting for parameter services for node "
                      f"{name}", file=sys.stderr)
                continue
            try:
                result = _call(cli, client.list_parameters(args.param_prefixes, 0)).result
            except RuntimeError as exc:
                print(f"Exception while calling service of node '{name}': {exc}",
                      file=sys.stderr)
                continue
            if not target:
                print(f"{name}:")
            pnames = sorted(result.names)
            types = {}
            if args.param_type and pnames:
                desc = _call(cli, client.describe_parameters(pnames)).descriptors
                types = {d.name: _TYPE_NAMES.get(d.type, "unknown type") for d in desc}
            for pname in pnames:
                if args.param_type:
                    print(f"  {pname} (type: {types.get(pname, 'unknown type')})")
                else:
                    print(f"  {pname}")
    return 0


def param_get(args):
    target = discovery.absolute_name(args.node_name)
    with discovery.CliNode(args) as cli:
        client, error = _connect(cli, target, args.include_hidden_nodes)
        if error:
            return error
        values = _call(cli, client.get_parameters([args.parameter_name])).values
    if not values:
        return "Parameter not set"
    pvalue = values[0]
    if pvalue.type == ParameterType.PARAMETER_NOT_SET:
        label, value = "Parameter not set.", None
    elif pvalue.type in _LABELS:
        label, attr = _LABELS[pvalue.type]
        value = getattr(pvalue, attr)
    else:
        return f"Unknown parameter type '{pvalue.type}'"
    if args.hide_type:
        print(value)
    elif value is None:
        print(label)
    else:
        print(label, value)
    return 0


def param_set(args):
    # rclpy: loaded when the verb runs (`ros2 --help` loads no ROS; ros2lite/cliargs.py)
    from rcl_interfaces.msg import Parameter
    from rclpy.parameter import get_parameter_value
    target = discovery.absolute_name(args.node_name)
    with discovery.CliNode(args) as cli:
        client, error = _connect(cli, target, args.include_hidden_nodes)
        if error:
            return error
        param = Parameter(name=args.parameter_name,
                          value=get_parameter_value(string_value=args.value))
        results = _call(cli, client.set_parameters([param])).results
    result = results[0]
    if result.successful:
        msg = "Set parameter successful"
        print(msg + (": " + result.reason if result.reason else ""))
    else:
        # ros2cli prints this and exits 0; a failed set exits 1 here, so that a script notices.
        reason = result.reason
        if reason.endswith("undeclared parameter(s): []"):
            # rclpy's service names no parameter in this reason: name the one asked for
            reason = reason[:-2] + repr([args.parameter_name])
        return "Setting parameter failed" + (": " + reason if reason else "")
    return 0


def describe_lines(descriptor, value_type=None) -> list:
    """The lines ros2cli's ``param describe`` prints for one ParameterDescriptor.

    A dynamically typed parameter (the arm's nodes declare theirs so, for their own validator)
    has no type in its descriptor; ``value_type`` (the ParameterType of its current value) is
    shown then, where ros2cli would print "not set".
    """
    t = descriptor.type
    if t == ParameterType.PARAMETER_NOT_SET and value_type is not None:
        t = value_type
    out = [f"Parameter name: {descriptor.name}",
           f"  Type: {_TYPE_NAMES.get(t, 'unknown type')}"]
    if descriptor.description:
        out.append(f"  Description: {descriptor.description}")
    out.append("  Constraints:")
    if descriptor.read_only:
        out.append("    Read only: true")
    ranges = list(descriptor.floating_point_range) + list(descriptor.integer_range)
    if ranges:
        r = ranges[0]
        out += [f"    Min value: {r.from_value}", f"    Max value: {r.to_value}"]
        if r.step:
            out.append(f"    Step: {r.step}")
    if descriptor.additional_constraints:
        out.append(f"    Additional constraints: {descriptor.additional_constraints}")
    return out


def param_describe(args):
    target = discovery.absolute_name(args.node_name)
    with discovery.CliNode(args) as cli:
        client, error = _connect(cli, target, args.include_hidden_nodes)
        if error:
            return error
        descriptors = _call(cli, client.describe_parameters(args.parameter_names)).descriptors
        if len(descriptors) != len(args.parameter_names):
            # rclpy's service answers nothing at all when one name is not declared (ros2cli then
            # prints nothing and exits 0): ask name by name, to show the declared ones and name the rest.
            descriptors = [d for name in args.parameter_names
                           for d in _call(cli, client.describe_parameters([name])).descriptors]
        untyped = [d.name for d in descriptors if d.type == ParameterType.PARAMETER_NOT_SET]
        values = _call(cli, client.get_parameters(untyped)).values if untyped else []
    types = {name: v.type for name, v in zip(untyped, values)}
    for d in descriptors:
        print("\n".join(describe_lines(d, types.get(d.name))))
    undeclared = [name for name in args.parameter_names if name not in {d.name for d in descriptors}]
    if undeclared:
        return f"Parameter not declared on {target}: {', '.join(undeclared)}"
    return 0


def _insert(tree: dict, dotted: str, value):
    head, sep, rest = dotted.partition(".")
    if sep:
        _insert(tree.setdefault(head, {}), rest, value)
    else:
        tree[dotted] = value


def param_dump(args):
    # rclpy: loaded when the verb runs (`ros2 --help` loads no ROS; ros2lite/cliargs.py)
    from rclpy.parameter import parameter_value_to_python
    target = discovery.absolute_name(args.node_name)
    with discovery.CliNode(args) as cli:
        client, error = _connect(cli, target, args.include_hidden_nodes)
        if client is None and error != _NO_NODE:
            print(error, file=sys.stderr)  # ros2cli's dump reports this and exits 0
            return 0
        if error:
            return error
        names = sorted(_call(cli, client.list_parameters([], 0)).result.names)
        values = _call(cli, client.get_parameters(names)).values if names else []
    params: dict = {}
    for name, value in zip(names, values):
        python = parameter_value_to_python(value)
        if isinstance(python, (list, tuple)) or hasattr(python, "tolist"):
            python = [v.item() if hasattr(v, "item") else v for v in python]
        _insert(params, name, python)
    print(yaml.dump({target: {"ros__parameters": params}}, default_flow_style=False))
    return 0
