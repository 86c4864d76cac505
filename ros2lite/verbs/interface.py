"""``ros2 interface show|list`` from the installed definition files (rosio.interfaces)."""

from __future__ import annotations

import sys

from ros2lite import cliargs

interfaces = cliargs.lazy_module("rosio.interfaces")


def register(sub):
    verbs = cliargs.add_command(sub, "interface", "Show information about ROS interfaces")

    v = verbs.add_parser("show", help="Output the interface definition",
                         description="Output the interface definition")
    group = v.add_mutually_exclusive_group()
    group.add_argument("--all-comments", action="store_true",
                       help="Show all comments, including for nested interface definitions")
    group.add_argument("--no-comments", action="store_true",
                       help="Show no comments or whitespace")
    v.add_argument("type", help="Show an interface definition (e.g. "
                                "'example_interfaces/msg/String'). Passing '-' reads the argument "
                                "from stdin (e.g. 'ros2 topic type /chatter | ros2 interface "
                                "show -').")
    v.set_defaults(func=interface_show)

    v = verbs.add_parser("list", help="List all interface types available",
                         description="List all interface types available")
    group = v.add_mutually_exclusive_group()
    group.add_argument("-m", "--only-msgs", action="store_true", help="Print out only the messages")
    group.add_argument("-s", "--only-srvs", action="store_true", help="Print out only the services")
    group.add_argument("-a", "--only-actions", action="store_true",
                       help="Print out only the actions")
    v.set_defaults(func=interface_list)


def _nested(code: str, pkg: str) -> str | None:
    """The message type a field line refers to, if any (constants and primitives: None)."""
    parts = code.split()
    if len(parts) < 2 or "=" in parts[1] or code.startswith("---"):
        return None
    base = parts[0].split("[")[0].split("<=")[0]
    if base in interfaces.PRIMITIVE_TYPES:
        return None
    if "/" in base:
        return interfaces.normalize(base)
    return f"{pkg}/msg/{base}"


def _show(type_name: str, show_comments: bool, nested_comments: bool, indent: int):
    pkg = type_name.split("/")[0]
    for raw in interfaces.definition_text(type_name).splitlines():
        line = raw.rstrip()
        code, had_comment = interfaces.split_comment(line)
        code = code.strip() if had_comment else code
        text = line
        if not show_comments:
            if not code:
                continue  # blank or comment-only line
            if had_comment:
                text = code
        if text:
            print("\t" * indent + text)
        else:
            print()
        nested = _nested(code, pkg)
        if nested:
            _show(nested, nested_comments, nested_comments, indent + 1)


def interface_show(args):
    name = args.type
    if name == "-":
        if sys.stdin.isatty():
            print("ros2 interface show: error: expected stdin pipe", file=sys.stderr)
            return 2
        name = sys.stdin.readline().strip()
    parts = name.split("/")
    if len(parts) != 3 or not all(parts):
        return f"Invalid name '{name}'. Expected three parts separated by '/'"
    try:
        full = interfaces.normalize(name)
        interfaces.find_definition(full)
    except ValueError as exc:
        return str(exc)
    except LookupError:
        return f"Could not find the interface '{name}'"
    _show(full, args.all_comments or not args.no_comments, args.all_comments, 0)
    return 0


def interface_list(args):
    kinds = [("Messages", "msg"), ("Services", "srv"), ("Actions", "action")]
    if args.only_msgs:
        kinds = kinds[:1]
    elif args.only_srvs:
        kinds = kinds[1:2]
    elif args.only_actions:
        kinds = kinds[2:]
    for title, kind in kinds:
        names = interfaces.list_interfaces(kind)
        if names:
            print(f"{title}:")
            for n in names:
                print(f"    {n}")
    return 0
