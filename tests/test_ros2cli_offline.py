"""The ``ros2`` CLI without a graph: help and usage errors, interface show, delegation to a real
``ros2``, and the YAML conventions of echo/pub (rosidl_runtime_py's message_to_yaml and
set_message_fields, re-implemented in ros2lite.convert)."""

import array
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy
import pytest
import yaml

from rosio import interfaces
from ros2lite.__main__ import build_parser, find_real_ros2
from ros2lite.convert import message_to_yaml, set_message_fields

from geometry_msgs.msg import Point, PoseStamped
from sensor_msgs.msg import Imu, JointState
from visualization_msgs.msg import Marker
from common.pythonpath import child_pythonpath

ROOT = Path(__file__).resolve().parents[1]
# no DDS traffic is expected here; a leased domain (_leased_domain) keeps it that way anyway
ENV = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS2LITE_NO_DELEGATE": "1",
       "PYTHONPATH": child_pythonpath()}


@pytest.fixture(scope="module", autouse=True)
def _leased_domain():
    """A DDS domain id no other test or arm of the machine uses, in ENV for every test of the module."""
    from graph_fixtures import domain_lease
    with domain_lease() as d:
        ENV["ROS_DOMAIN_ID"] = str(d)
        try:
            yield d
        finally:
            ENV.pop("ROS_DOMAIN_ID", None)

VERBS = {"node": ["list", "info"], "topic": ["list", "info", "type", "echo", "hz", "pub"],
         "param": ["list", "get", "set", "dump"], "service": ["list", "type", "call"],
         "interface": ["show", "list"]}


def _ros2(*argv, env=ENV, stdin=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "ros2lite", *argv], cwd=ROOT, env=env,
                          capture_output=True, text=True, input=stdin, timeout=timeout)


def test_every_verb_has_help():
    # in-process: parsing '-h' exits 0 after printing the verb's usage line
    for command, verbs in VERBS.items():
        for verb in verbs:
            with pytest.raises(SystemExit) as exc:
                build_parser().parse_args([command, verb, "-h"])
            assert exc.value.code == 0, (command, verb)
    r = _ros2("topic", "echo", "-h")
    assert r.returncode == 0 and r.stdout.startswith("usage: ros2 topic echo ")
    for opt in ("--once", "--field", "--qos-reliability", "--no-arr", "--timeout"):
        assert opt in r.stdout


@pytest.mark.parametrize("argv,needle", [
    (["topic", "echo"], "the following arguments are required: topic_name"),
    (["topic", "hz", "/x", "--window", "0"], "value must be a positive integer"),
    (["topic", "echo", "/x", "--qos-reliability", "sometimes"], "invalid choice: 'sometimes'"),
    (["topic", "pub", "/x", "std_msgs/msg/String", "--once", "-t", "3"], "not allowed with argument"),
    (["param", "get", "/arm/segment_01"], "the following arguments are required: parameter_name"),
    (["nodes", "list"], "invalid choice: 'nodes'"),
])
def test_bad_arguments_get_argparse_usage_errors(argv, needle):
    r = _ros2(*argv)
    assert r.returncode == 2
    assert r.stdout == ""
    assert r.stderr.startswith("usage: ros2 ")
    assert needle in r.stderr.splitlines()[-1]


def test_command_without_verb_prints_its_help():
    r = _ros2("topic")
    assert r.returncode == 0 and r.stdout.startswith("usage: ros2 topic ")


def test_interface_show_expands_nested_types_like_ros2cli():
    r = _ros2("interface", "show", "sensor_msgs/msg/JointState")
    assert r.returncode == 0, r.stderr
    own = (Path(sys.prefix) / "share/sensor_msgs/msg/JointState.msg").read_text().splitlines()
    lines = r.stdout.splitlines()
    # the top-level text verbatim (comments kept); after its Header line, the nested Header and
    # Time definitions, tab-indented by depth and without comments or blank lines
    at = own.index("std_msgs/Header header")
    assert lines[: at + 1] == own[: at + 1]
    assert lines[at + 1: at + 5] == ["\tbuiltin_interfaces/Time stamp", "\t\tint32 sec",
                                     "\t\tuint32 nanosec", "\tstring frame_id"]
    assert lines[-4:] == ["string[] name", "float64[] position", "float64[] velocity",
                          "float64[] effort"]
    r = _ros2("interface", "show", "std_srvs/srv/Trigger", "--no-comments")
    assert r.stdout.splitlines() == ["---", "bool success", "string message"]
    r = _ros2("interface", "show", "geometry_msgs/msg/Pose", "--no-comments")
    assert r.stdout.splitlines()[:4] == ["Point position", "\tfloat64 x", "\tfloat64 y", "\tfloat64 z"]


def test_interface_show_errors():
    r = _ros2("interface", "show", "no_pkg/msg/Nothing")
    assert (r.returncode, r.stderr.strip()) == (1, "Could not find the interface 'no_pkg/msg/Nothing'")
    r = _ros2("interface", "show", "JointState")
    assert r.returncode == 1 and "Expected three parts" in r.stderr
    r = _ros2("interface", "show", "-", stdin="std_msgs/msg/String\n")
    assert r.returncode == 0 and r.stdout.splitlines()[-1] == "string data"


def test_pub_rejects_bad_values_before_touching_the_graph():
    r = _ros2("topic", "pub", "--once", "/x", "std_msgs/msg/String", "{nope: 1}")
    assert r.returncode == 1
    assert r.stderr.strip() == "Failed to populate field: 'String' object has no attribute 'nope'"
    r = _ros2("topic", "pub", "--once", "/x", "std_msgs/msg/String", "[1, 2]")
    assert r.stderr.strip() == "The passed value needs to be a dictionary in YAML format"
    r = _ros2("service", "call", "/x", "no_pkg/srv/Nothing")
    assert (r.returncode, r.stderr.strip()) == (1, "The passed service type is invalid")


# -- delegation ----------------------------------------------------------------------------------
def _fake_ros2(d: Path, body: str) -> Path:
    d.mkdir(parents=True, exist_ok=True)
    p = d / "ros2"
    p.write_text("#!/bin/sh\n" + body)
    p.chmod(p.stat().st_mode | stat.S_IXUSR)
    return p


def test_a_real_ros2_outside_the_venv_gets_the_command_unchanged(tmp_path):
    _fake_ros2(tmp_path / "opt_ros", 'printf "%s|" "$@"; echo " delegated=$ROS2LITE_DELEGATED"; exit 7\n')
    env = {k: v for k, v in ENV.items() if k != "ROS2LITE_NO_DELEGATE"}
    env["PATH"] = f"{Path(sys.prefix) / 'bin'}{os.pathsep}{tmp_path / 'opt_ros'}{os.pathsep}{env['PATH']}"
    r = _ros2("topic", "echo", "/a b", "--once", env=env)
    assert r.returncode == 7
    assert r.stdout == "topic|echo|/a b|--once| delegated=1\n"
    # the built-in verbs answer when asked to, or when the delegate is another copy of ros2lite
    env_no = dict(env, ROS2LITE_NO_DELEGATE="1")
    assert _ros2("interface", "show", "std_msgs/msg/String", env=env_no).stdout.endswith("string data\n")


def test_find_real_ros2_skips_the_venv_and_copies_of_itself(tmp_path):
    venv_bin = str(Path(sys.prefix) / "bin")
    ours = _fake_ros2(tmp_path / "other_venv", "exec python -m ros2lite \"$@\"\n")
    real = _fake_ros2(tmp_path / "real", "exit 0\n")
    path = os.pathsep.join([venv_bin, str(ours.parent), str(tmp_path / "missing"), str(real.parent)])
    assert find_real_ros2(path) == str(real)
    assert find_real_ros2(os.pathsep.join([venv_bin, str(ours.parent)])) is None


# -- YAML conventions ----------------------------------------------------------------------------
def test_message_to_yaml_matches_ros2cli_format():
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = 7, 70_000_000
    m.name = ["segment_07"]
    m.position = [0.1]
    m.velocity = [-2.5e-06]
    text = message_to_yaml(m)
    # block style, definition order, '' for an empty string, [] for an empty sequence
    assert text == ("header:\n  stamp:\n    sec: 7\n    nanosec: 70000000\n  frame_id: ''\n"
                    "name:\n- segment_07\nposition:\n- 0.1\nvelocity:\n- -2.5e-06\neffort: []\n")
    assert message_to_yaml(Point(x=1.0), flow_style=True) == "{x: 1.0, y: 0.0, z: 0.0}\n"
    imu = Imu()
    assert yaml.safe_load(message_to_yaml(imu))["orientation_covariance"] == [0.0] * 9
    # PyYAML quotes the abbreviation (it holds ': '), as in ros2cli's output
    assert "orientation_covariance: '<array type: double[9]>'" in message_to_yaml(imu, no_arr=True)
    mk = Marker(points=[Point(x=float(i)) for i in range(5)], text="abcdef")
    cut = yaml.safe_load(message_to_yaml(mk, truncate_length=2))
    assert cut["points"][-1] == "..." and len(cut["points"]) == 3 and cut["text"] == "ab..."
    assert ("points: '<sequence type: geometry_msgs/msg/Point, length: 5>'"
            in message_to_yaml(mk, no_arr=True))


def test_set_message_fields_converts_like_ros2cli():
    m = JointState()
    set_message_fields(m, {"name": ["a"], "effort": [1, 2], "header": {"frame_id": "w", "stamp": {"sec": 3}}})
    assert isinstance(m.effort, array.array) and list(m.effort) == [1.0, 2.0]
    assert m.header.stamp.sec == 3 and m.header.frame_id == "w"
    mk = Marker()
    set_message_fields(mk, {"points": [{"x": 1}, {"y": 2.5}], "scale": {"x": 2}})
    assert [(p.x, p.y) for p in mk.points] == [(1.0, 0.0), (0.0, 2.5)]
    imu = Imu()
    set_message_fields(imu, {"orientation_covariance": [1] * 9})
    assert isinstance(imu.orientation_covariance, numpy.ndarray) and imu.orientation_covariance.sum() == 9
    ps = PoseStamped()
    with pytest.raises(AttributeError):
        set_message_fields(ps, {"pose": {"nope": 1}})
    with pytest.raises(TypeError):
        set_message_fields(ps, "x: 1")
    with pytest.raises(ValueError):
        set_message_fields(mk, {"points": {"x": 1}})


def test_one_loader_for_cli_and_bag():
    import rosio.cdr
    import rosio.writer
    assert rosio.writer.interfaces is interfaces and rosio.cdr.interfaces is interfaces
    assert "sensor_msgs/msg/JointState" in interfaces.list_interfaces("msg")
    assert "std_srvs/srv/Trigger" in interfaces.list_interfaces("srv")
    assert interfaces.get_interface("std_srvs/srv/Trigger").__name__ == "Trigger"
    with pytest.raises(ValueError):
        interfaces.normalize("a/b/c/d")


def test_describe_lines_as_ros2cli():
    from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
    from ros2lite.verbs.param import describe_lines
    d = ParameterDescriptor(name="u_max", type=ParameterType.PARAMETER_DOUBLE, description="actuator limit",
                            read_only=True, additional_constraints="in (0, inf]",
                            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=5.0, step=0.0)])
    assert describe_lines(d) == ["Parameter name: u_max", "  Type: double", "  Description: actuator limit",
                                 "  Constraints:", "    Read only: true", "    Min value: 0.0", "    Max value: 5.0",
                                 "    Additional constraints: in (0, inf]"]
    dyn = ParameterDescriptor(name="k_w", dynamic_typing=True)
    assert describe_lines(dyn)[1:] == ["  Type: not set", "  Constraints:"]
    assert describe_lines(dyn, ParameterType.PARAMETER_DOUBLE_ARRAY)[1] == "  Type: double array"
