"""``ros2 service list|type|call``."""

from __future__ import annotations

import time

import yaml

from ros2lite import cliargs, daemon

graph = cliargs.lazy_module("ros2lite.graph")
convert = cliargs.lazy_module("ros2lite.convert")
interfaces = cliargs.lazy_module("rosio.interfaces")


def register(sub):
    p = sub.add_parser("service", help="Various service related sub-commands",
                       description="Various service related sub-commands")
    p.set_defaults(func=lambda args: p.print_help() or 0)
    verbs = p.add_subparsers(title="Commands",
                             metavar="Call `ros2 service <command> -h` for more detailed usage.")

    v = verbs.add_parser("list", help="Output a list of available services",
                         description="Output a list of available services")
    cliargs.add_strategy_arguments(v)
    v.add_argument("-t", "--show-types", action="store_true",
                   help="Additionally show the service type")
    v.add_argument("-c", "--count-services", action="store_true",
                   help="Only display the number of services discovered")
    v.add_argument("--include-hidden-services", action="store_true",
                   help="Consider hidden services as well")
    v.set_defaults(func=service_list)

    v = verbs.add_parser("type", help="Output a service's type",
                         description="Output a service's type")
    cliargs.add_strategy_arguments(v)
    v.add_argument("service_name", help="Name of the ROS service to get type (e.g. '/add_two_ints')")
    v.add_argument("--include-hidden-services", action="store_true",
                   help="Consider hidden services as well")
    v.set_defaults(func=service_type)

    v = verbs.add_parser("call", help="Call a service", description="Call a service")
    v.add_argument("service_name",
                   help="Name of the ROS service to call to (e.g. '/add_two_ints')")
    v.add_argument("service_type", help="Type of the ROS service (e.g. 'std_srvs/srv/Empty')")
    v.add_argument("values", nargs="?", default="{}",
                   help="Values to fill the service request with in YAML format (e.g. '{a: 1, "
                        "b: 2}'), otherwise the service request will be published with default "
                        "values")
    v.add_argument("-r", "--rate", metavar="N", type=float,
                   help="Repeat the call at a specific rate in Hz")
    v.set_defaults(func=service_call)


def service_list(args):
    snap = daemon.graph_snapshot(args)
    if snap is not None:
        services = snap["services_all" if args.include_hidden_services else "services"]
    else:
        with graph.CliNode(args) as cli:
            graph.wait_for_graph(cli)
            services = graph.service_names_and_types(cli.node, args.include_hidden_services)
    if args.count_services:
        print(len(services))
        return 0
    for name, types in services:
        print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def service_type(args):
    def lookup():
        for n, t in graph.service_names_and_types(cli.node, args.include_hidden_services):
            if n == args.service_name:
                return t
        return None

    snap = daemon.graph_snapshot(args)
    if snap is not None:
        types = dict(snap["services_all" if args.include_hidden_services else "services"]).get(args.service_name)
    else:
        with graph.CliNode(args) as cli:
            graph.wait_for_graph(cli, until=lambda: lookup() is not None)
            types = lookup()
    if types is None:
        return 1
    for t in types:
        print(t)
    return 0


def service_call(args):
    if args.rate is not None and args.rate <= 0:
        return "rate must be greater than zero"
    period = 1.0 / args.rate if args.rate else None
    try:
        srv = interfaces.get_interface(interfaces.normalize(args.service_type, "srv"))
    except (ValueError, LookupError):
        return "The passed service type is invalid"
    if not (hasattr(srv, "Request") and hasattr(srv, "Response")):
        return "The passed type is not a service"
    try:
        values = yaml.safe_load(args.values)
    except yaml.YAMLError as exc:
        return f"The passed value is not valid YAML: {exc}"
    request = srv.Request()
    try:
        convert.set_message_fields(request, values)
    except Exception as exc:
        return f"Failed to populate field: {exc}"
    import rclpy
    with graph.CliNode(args) as cli:
        client = cli.node.create_client(srv, args.service_name)
        if not client.wait_for_service(timeout_sec=1.0):
            print("waiting for service to become available...")
            while not client.wait_for_service(timeout_sec=1.0):
                pass
        while True:
            print("requester: making request: %r\n" % request)
            last = time.monotonic()
            future = client.call_async(request)
            while not future.done():  # short waits, so that Ctrl-C is seen promptly
                rclpy.spin_until_future_complete(cli.node, future, timeout_sec=0.1)
            if future.result() is None:
                return f"Exception while calling service: {future.exception()!r}"
            print("response:\n%r\n" % future.result())
            if period is None:
                break
            wait = last + period - time.monotonic()
            if wait > 0:
                time.sleep(wait)
    return 0
