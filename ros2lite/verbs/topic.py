"""``ros2 topic list|info|type|echo|hz|pub``."""

from __future__ import annotations

import argparse
import math
import time

import yaml

from ros2lite import cliargs
from ros2lite.verbs import listing

discovery = cliargs.lazy_module("ros2lite.discovery")
convert = cliargs.lazy_module("ros2lite.convert")
interfaces = cliargs.lazy_module("rosio.interfaces")

DEFAULT_TRUNCATE_LENGTH = 128
DEFAULT_WINDOW_SIZE = 10000
MATCH_GRACE_S = 0.5   # after the wanted subscriptions matched, before the first message
ACK_WAIT_S = 2.0      # at most this long for reliable subscribers to acknowledge, at the end


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value <= 0:
        raise argparse.ArgumentTypeError("value must be a positive integer")
    return value


def _positive_float(text):
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value > 0 or math.isinf(value):
        raise argparse.ArgumentTypeError("value must be a positive float")
    return value


def register(sub):
    verbs = cliargs.add_command(sub, "topic", "Various topic related sub-commands")

    listing.add_list_verb(verbs, "topic")
    _add_info(verbs)
    listing.add_type_verb(verbs, "topic", "Print a topic's type", "/chatter")
    _add_echo(verbs)
    _add_hz(verbs)
    _add_pub(verbs)


def _add_info(verbs):
    """``ros2 topic info``."""
    v = verbs.add_parser("info", help="Print information about a topic",
                         description="Print information about a topic")
    cliargs.add_strategy_arguments(v)
    v.add_argument("topic_name", help="Name of the ROS topic to get info (e.g. '/chatter')")
    v.add_argument("-v", "--verbose", action="store_true",
                   help="Prints detailed information like the node name, node namespace, "
                        "topic type, topic type hash, GUID, and QoS Profile of the publishers "
                        "and subscribers to this topic")
    v.set_defaults(func=topic_info)


def _add_echo(verbs):
    """``ros2 topic echo``."""
    v = verbs.add_parser("echo", help="Output messages from a topic",
                         description="Output messages from a topic")
    cliargs.add_strategy_arguments(v)
    v.add_argument("topic_name", help="Name of the ROS topic to listen to (e.g. '/chatter')")
    v.add_argument("message_type", nargs="?",
                   help="Type of the ROS message (e.g. 'std_msgs/msg/String')")
    cliargs.add_qos_arguments(v, "subscribe", "sensor_data")
    v.add_argument("--field", type=str, default=None,
                   help="Echo a selected field of a message. Use '.' to select sub-fields. "
                        "For example, to echo the position field of a nav_msgs/msg/Odometry "
                        "message: 'ros2 topic echo /odom --field pose.pose.position'")
    v.add_argument("--full-length", "-f", action="store_true",
                   help="Output all elements for arrays, bytes, and string with a length > "
                        "'--truncate-length', by default they are truncated after "
                        "'--truncate-length' elements with '...'")
    v.add_argument("--truncate-length", "-l", type=cliargs.nonnegative_int, default=DEFAULT_TRUNCATE_LENGTH,
                   help=f"The length to truncate arrays, bytes, and string to "
                        f"(default: {DEFAULT_TRUNCATE_LENGTH})")
    v.add_argument("--no-arr", action="store_true", help="Don't print array fields of messages")
    v.add_argument("--no-str", action="store_true", help="Don't print string fields of messages")
    v.add_argument("--flow-style", action="store_true",
                   help="Print collections in the block style (not available with csv format)")
    v.add_argument("--once", action="store_true",
                   help="Print the first message received and then exit.")
    v.add_argument("--timeout", metavar="N", type=_positive_float, default=None,
                   help="Set a timeout in seconds for waiting")
    v.set_defaults(func=topic_echo)


def _add_hz(verbs):
    """``ros2 topic hz``."""
    v = verbs.add_parser(
        "hz", help="Print the average receiving rate to screen",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Print the average receiving rate to screen.\n\nnote:\n  This rate reflects "
                    "the receiving rate on subscription, which might be affected by platform "
                    "resources and QoS configuration, and may not exactly match the "
                    "publisher's rate.")
    cliargs.add_strategy_arguments(v)
    v.add_argument("topic_name", help="Name of the ROS topic to listen to (e.g. '/chatter')")
    v.add_argument("--window", "-w", dest="window_size", type=_positive_int,
                   default=DEFAULT_WINDOW_SIZE, metavar="WINDOW",
                   help=f"window size, in # of messages, for calculating rate "
                        f"(default: {DEFAULT_WINDOW_SIZE})")
    v.add_argument("--wall-time", dest="use_wtime", action="store_true",
                   help="calculates rate using wall time which can be helpful when clock is not "
                        "published during simulation")
    v.set_defaults(func=topic_hz)


def _add_pub(verbs):
    """``ros2 topic pub``."""
    v = verbs.add_parser("pub", help="Publish a message to a topic",
                         description="Publish a message to a topic")
    cliargs.add_strategy_arguments(v)
    v.add_argument("topic_name", help="Name of the ROS topic to publish to (e.g. '/chatter')")
    v.add_argument("message_type", help="Type of the ROS message (e.g. 'std_msgs/String')")
    v.add_argument("values", nargs="?", default="{}",
                   help="Values to fill the message with in YAML format (e.g. 'data: Hello "
                        "World'), otherwise the message will be published with default values")
    v.add_argument("-r", "--rate", metavar="N", type=_positive_float, default=1.0,
                   help="Publishing rate in Hz (default: 1)")
    v.add_argument("-p", "--print", metavar="N", type=int, default=1,
                   help="Only print every N-th published message (default: 1)")
    group = v.add_mutually_exclusive_group()
    group.add_argument("-1", "--once", action="store_true", help="Publish one message and exit")
    group.add_argument("-t", "--times", type=cliargs.nonnegative_int, default=0,
                       help="Publish this number of times and then exit")
    v.add_argument("-w", "--wait-matching-subscriptions", type=cliargs.nonnegative_int, default=None,
                   help="Wait until finding the specified number of matching subscriptions. "
                        "Defaults to 1 when using \"-1\"/\"--once\"/\"--times\", otherwise "
                        "defaults to 0.")
    v.add_argument("--keep-alive", metavar="N", type=_positive_float, default=0.1,
                   help="Keep publishing node alive for N seconds after the last msg "
                        "(default: 0.1)")
    v.add_argument("-n", "--node-name", help="Name of the created publishing node")
    cliargs.add_qos_arguments(v, "publish", "system_default")
    v.set_defaults(func=topic_pub)


# -- info ---------------------------------------------------------------------------------------
def topic_info(args):
    name = args.topic_name
    with discovery.CliNode(args) as cli:
        node = cli.node
        types = listing.find_types(cli, "topic", name)
        if types is None:
            return f"Unknown topic '{name}'"
        # a topic first seen through a subscriber usually has a publisher still being discovered
        discovery.wait_for_graph(cli, until=lambda: node.count_publishers(name) > 0)
        discovery.wait_for_graph(cli)  # let the endpoint counts settle
        end = "\n\n" if args.verbose else "\n"
        print(f"Type: {', '.join(types)}", end=end)
        pubs = node.get_publishers_info_by_topic(name)
        print(f"Publisher count: {len(pubs)}", end=end)
        if args.verbose:
            for info in pubs:
                print(info, end=end)
        subs = node.get_subscriptions_info_by_topic(name)
        print(f"Subscription count: {len(subs)}", end=end)
        if args.verbose:
            for info in subs:
                print(info, end=end)
    return 0


# -- echo -----------------------------------------------------------------------------------------
def _message_class(type_name):
    try:
        return interfaces.get_interface(interfaces.normalize(type_name))
    except (ValueError, LookupError):
        return None


def choose_qos(node, args):
    """ros2cli's echo/hz QoS: explicit ``--qos-*`` win; else match what the publishers offer."""
    # rclpy: loaded when the verb runs (`ros2 --help` loads no ROS; ros2lite/cliargs.py)
    from rclpy.qos import QoSDurabilityPolicy, QoSReliabilityPolicy
    profile = discovery.qos_from_args(args)
    if discovery.qos_overridden(args):
        return profile
    pubs = node.get_publishers_info_by_topic(args.topic_name)
    if not pubs:
        return profile
    reliable = sum(p.qos_profile.reliability == QoSReliabilityPolicy.RELIABLE for p in pubs)
    transient = sum(p.qos_profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
    if reliable == len(pubs):
        profile.reliability = QoSReliabilityPolicy.RELIABLE
    else:
        if reliable:
            print("Some, but not all, publishers are offering QoSReliabilityPolicy.RELIABLE. "
                  "Falling back to QoSReliabilityPolicy.BEST_EFFORT as it will connect to all "
                  "publishers")
        profile.reliability = QoSReliabilityPolicy.BEST_EFFORT
    if transient == len(pubs):
        profile.durability = QoSDurabilityPolicy.TRANSIENT_LOCAL
    else:
        if transient:
            print("Some, but not all, publishers are offering QoSDurabilityPolicy.TRANSIENT_LOCAL."
                  " Falling back to QoSDurabilityPolicy.VOLATILE as it will connect to all "
                  "publishers")
        profile.durability = QoSDurabilityPolicy.VOLATILE
    return profile


def topic_echo(args):
    fields = None
    if args.field is not None:
        fields = [f for f in args.field.split(".") if f]
        if not fields:
            return f"Invalid field value '{args.field}'"
    truncate = None if args.full_length else args.truncate_length
    with discovery.CliNode(args) as cli:
        node = cli.node
        if args.message_type is None:
            types = listing.find_types(cli, "topic", args.topic_name)
            if not types:
                return "Could not determine the type for the passed topic"
            if len(types) > 1:
                return (f"Cannot echo topic '{args.topic_name}', as it contains more than one "
                        f"type: [{', '.join(types)}]")
            msg_class = _message_class(types[0])
            if msg_class is None:
                return "Could not determine the type for the passed topic"
        else:
            msg_class = _message_class(args.message_type)
            if msg_class is None:
                return "The passed message type is invalid"
            listing.find_types(cli, "topic", args.topic_name)  # so that choose_qos sees the publishers
        qos = choose_qos(node, args)
        state = {"done": False, "error": None}

        def callback(msg):
            if state["done"]:
                return
            sub = msg
            if fields:
                for f in fields:
                    try:
                        sub = getattr(sub, f)
                    except AttributeError as exc:
                        state["error"] = f"Invalid field '{'.'.join(fields)}': {exc}"
                        state["done"] = True
                        return
            if args.once:
                state["done"] = True
            if not convert.is_message(sub):
                print(sub, end="\n---\n")
            else:
                print(convert.message_to_yaml(sub, truncate_length=truncate, no_arr=args.no_arr,
                                      no_str=args.no_str, flow_style=args.flow_style),
                      end="---\n")

        node.create_subscription(msg_class, args.topic_name, callback, qos)
        deadline = None if args.timeout is None else time.monotonic() + args.timeout
        while not state["done"]:
            if deadline is not None and time.monotonic() >= deadline:
                break
            cli.spin_once(0.1)
        if state["error"]:
            return state["error"]
    return 0


# -- hz -------------------------------------------------------------------------------------------
class RateMeter:
    """Receive-time statistics of one topic over a window of inter-arrival intervals (ns).

    Same estimator as ros2cli's ``ros2 topic hz``: rate = 1 / mean interval, printed about once
    per second of received-message time.
    """

    def __init__(self, window: int, clock):
        self.window = window
        self.clock = clock
        self.t0 = -1
        self.tn = 0
        self.times: list[int] = []
        self.last_printed = 0

    def on_message(self, _msg):
        now = self.clock.now().nanoseconds
        if now == 0:  # sim time not started yet / reset
            if self.times:
                print("time has reset, resetting counters")
                self.times = []
            return
        if self.t0 < 0 or self.t0 > now:
            self.t0 = self.tn = now
            self.times = []
            return
        self.times.append(now - self.tn)
        self.tn = now
        if len(self.times) > self.window:
            del self.times[0]

    def stats(self):
        """(rate_hz, min_s, max_s, std_s, n) when a new report is due, else None."""
        if not self.times:
            return None
        if self.last_printed == 0:
            self.last_printed = self.tn
            return None
        if self.tn < self.last_printed + 1_000_000_000:
            return None
        n = len(self.times)
        mean = sum(self.times) / n
        rate = 1e9 / mean if mean > 0 else 0.0
        std = math.sqrt(sum((x - mean) ** 2 for x in self.times) / n)
        self.last_printed = self.tn
        return rate, min(self.times) * 1e-9, max(self.times) * 1e-9, std * 1e-9, n


def topic_hz(args):
    # rclpy: loaded when the verb runs (`ros2 --help` loads no ROS; ros2lite/cliargs.py)
    from rclpy.clock import Clock, ClockType
    with discovery.CliNode(args) as cli:
        node = cli.node
        types = listing.find_types(cli, "topic", args.topic_name)
        if not types:
            print(f"WARNING: topic [{args.topic_name}] does not appear to be published yet")
            while not types:
                cli.spin_once(0.2)
                types = [t for n, t in discovery.topic_names_and_types(node, True)
                         if n == args.topic_name]
                types = types[0] if types else None
        msg_class = _message_class(types[0])
        if msg_class is None:
            return f"WARNING: failed to find message type for topic [{args.topic_name}]"
        args.qos_profile, args.qos_depth, args.qos_history = "sensor_data", None, None
        args.qos_reliability = args.qos_durability = None
        clock = Clock(clock_type=ClockType.SYSTEM_TIME) if args.use_wtime else node.get_clock()
        meter = RateMeter(args.window_size, clock)
        # raw: the rate needs arrival times only, not deserialised messages
        node.create_subscription(msg_class, args.topic_name, meter.on_message,
                                 choose_qos(node, args), raw=True)
        while True:
            cli.spin_once(0.1)
            s = meter.stats()
            if s is not None:
                print("average rate: %.3f\n\tmin: %.3fs max: %.3fs std dev: %.5fs window: %s" % s)


# -- pub ------------------------------------------------------------------------------------------
def topic_pub(args):
    msg_class = _message_class(args.message_type)
    if msg_class is None:
        return "The passed message type is invalid"
    try:
        values = yaml.safe_load(args.values)
    except yaml.YAMLError as exc:
        return f"The passed value is not valid YAML: {exc}"
    if values is None:
        values = {}
    if not isinstance(values, dict):
        return "The passed value needs to be a dictionary in YAML format"
    msg = msg_class()
    try:
        convert.set_message_fields(msg, values)
    except Exception as exc:
        return f"Failed to populate field: {exc}"
    times = 1 if args.once else args.times
    wait_subs = args.wait_matching_subscriptions
    if wait_subs is None:
        wait_subs = 1 if times else 0
    with discovery.CliNode(args, node_name=args.node_name) as cli:
        node = cli.node
        pub = node.create_publisher(msg_class, args.topic_name, discovery.qos_from_args(args))
        if wait_subs:
            print(f"Waiting for at least {wait_subs} matching subscription(s)...")
            while pub.get_subscription_count() < wait_subs:
                cli.spin_once(0.1)
            # The publisher has matched the subscription; the subscription may not have matched
            # the publisher yet, and a volatile reader drops samples of a writer it does not
            # know. Give the other side a moment (seen: the first of 3 messages lost at load 35).
            _spin_for(cli, MATCH_GRACE_S)
        print("publisher: beginning loop")
        count = 0
        period = 1.0 / args.rate
        next_t = time.monotonic()
        while times == 0 or count < times:
            now = time.monotonic()
            if now < next_t:
                cli.spin_once(min(0.1, next_t - now))
                continue
            count += 1
            if args.print and count % args.print == 0:
                print("publishing #%d: %r\n" % (count, msg))
            pub.publish(msg)
            next_t += period
        # reliable subscribers: wait (bounded) until they have acknowledged every message
        # rclpy: loaded when the verb runs (`ros2 --help` loads no ROS; ros2lite/cliargs.py)
        from rclpy.duration import Duration
        pub.wait_for_all_acked(Duration(seconds=ACK_WAIT_S))
        _spin_for(cli, args.keep_alive)
    return 0


def _spin_for(cli, seconds: float):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        cli.spin_once(max(0.0, min(0.05, end - time.monotonic())))
