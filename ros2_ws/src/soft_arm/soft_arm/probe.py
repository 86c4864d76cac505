"""Graph probe: which arm nodes answer on this DDS domain? Prints a JSON list, exits 0.

Run by the spawner before it starts anything (with the graph's DDS environment), for at most
``--timeout`` seconds. Only the arm's own nodes count (``/arm/segment_NN``,
``/arm/beam_simulator``, ``/arm/recorder``): tools such as a CLI daemon or a bridge do not.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import rclpy
from rclpy.node import Node

from arm.names import NAMESPACE, RECORDER_NODE, SIMULATOR_NODE


def arm_nodes(node: Node, only=None) -> list:
    """Fully qualified names of the arm's nodes visible to ``node`` (``only``: just these names)."""
    found = []
    for name, ns in node.get_node_names_and_namespaces():
        if ns == NAMESPACE and (name.startswith("segment_") or name in (SIMULATOR_NODE, RECORDER_NODE)):
            if only is None or f"{ns}/{name}" in only:
                found.append(f"{ns}/{name}")
    return sorted(set(found))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="soft_arm.probe", description=__doc__.splitlines()[0])
    ap.add_argument("--timeout", type=float, default=2.0, help="how long to listen, s (default 2)")
    ap.add_argument("--only", nargs="*", default=None,
                    help="count only these nodes (a host of a deployment plan: the ones it is about to start; "
                         "the other hosts' nodes of the same run are expected)")
    args, ros_args = ap.parse_known_args(sys.argv[1:] if argv is None else argv)
    found = []
    rclpy.init(args=["probe"] + ros_args)
    try:
        node = rclpy.create_node("softarm_probe", namespace="/_softarm_probe",
                                 enable_rosout=False, start_parameter_services=False)
        t_end = time.monotonic() + max(0.0, args.timeout)
        while time.monotonic() < t_end:
            found = arm_nodes(node, None if args.only is None else set(args.only))
            if found:
                break
            time.sleep(0.1)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    print(json.dumps(found), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
