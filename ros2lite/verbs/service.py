"""``ros2 service list|type|call``."""

from __future__ import annotations

import time

import yaml

from ros2lite import cliargs
from ros2lite.verbs import listing

discovery = cliargs.lazy_module("ros2lite.discovery")
convert = cliargs.lazy_module("ros2lite.convert")
interfaces = cliargs.lazy_module("rosio.interfaces")


def register(sub):
    verbs = cliargs.add_command(sub, "service", "Various service related sub-commands")

    listing.add_list_verb(verbs, "service")
    listing.add_type_verb(verbs, "service", "Output a service's type", "/add_two_ints")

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
    with discovery.CliNode(args) as cli:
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
                cli.executor.spin_until_future_complete(future, timeout_sec=0.1)
            if future.result() is None:
                return f"Exception while calling service: {future.exception()!r}"
            print("response:\n%r\n" % future.result())
            if period is None:
                break
            wait = last + period - time.monotonic()
            if wait > 0:
                time.sleep(wait)
    return 0
