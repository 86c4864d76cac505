"""The Foxglove layout of the arm (3D beam, tip plot, commands plot, status table) as a dict.

The format is what the Foxglove app exports and imports ("Import from file"): panel configs by
id and the split tree. Its 3D panel shows ``/arm/beam_marker`` (so it works on a recorded bag
too) and ``/arm/scene`` (live only); the plots read ``/arm/joint_states`` (the whole arm per step,
what the bag holds by default: the tip's w and w_dot, and u_i applied over the step before each
stamp) by header stamp, which is sim time both live and in the bag. ``scripts/foxglove_layout.py``
writes it (``docs/foxglove_layout.json``).
"""

from __future__ import annotations

from arm.names import JOINT_STATES_TOPIC, MARKER_TOPIC, NAMESPACE, SCENE_TOPIC, STATUS_TOPIC

__all__ = ["layout", "plotted_segments"]


def plotted_segments(n: int) -> list:
    """The segments whose commands are plotted: as in response.png (1, N/4, N/2, 3N/4, N)."""
    return sorted({1, n // 4, n // 2, 3 * n // 4, n} - {0})


def layout(n: int) -> dict:
    """The layout for an N-segment arm (a JSON-ready dict)."""
    marker = f"{NAMESPACE}/{MARKER_TOPIC}"
    joints = f"{NAMESPACE}/{JOINT_STATES_TOPIC}"
    three_d = {
        "followTf": "arm_base",
        "followMode": "follow-pose",
        "cameraState": {"distance": 3.0, "perspective": True, "phi": 60.0, "thetaOffset": 90.0,
                        "target": [0.6, 0.0, 0.0], "targetOffset": [0.0, 0.0, 0.0],
                        "targetOrientation": [0.0, 0.0, 0.0, 1.0], "fovy": 45.0, "near": 0.01, "far": 100.0},
        "layers": {"grid": {"layerId": "foxglove.Grid", "visible": True, "frameId": "arm_base", "size": 2.0,
                            "divisions": 20, "lineWidth": 1.0, "color": "#248eff40"}},
        "topics": {marker: {"visible": True}, SCENE_TOPIC: {"visible": True}},
    }
    tip_plot = {"title": "tip", "showLegend": True, "xAxisVal": "timestamp", "paths": [
        {"value": f"{joints}.position[{n - 1}]", "enabled": True, "timestampMethod": "headerStamp",
         "label": f"tip w_{n} (m)"},
        {"value": f"{joints}.velocity[{n - 1}]", "enabled": False, "timestampMethod": "headerStamp",
         "label": f"tip w_dot_{n} (m/s)"}]}
    cmd_plot = {"title": "commands", "showLegend": True, "xAxisVal": "timestamp", "paths": [
        {"value": f"{joints}.effort[{i - 1}]", "enabled": True, "timestampMethod": "headerStamp",
         "label": f"u_{i} applied (m/s^2)"} for i in plotted_segments(n)]}
    status = {"topicPath": STATUS_TOPIC}
    return {
        "configById": {"3D!beam": three_d, "Plot!tip": tip_plot, "Plot!commands": cmd_plot, "Table!status": status},
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1.0},
        "layout": {"direction": "row", "splitPercentage": 55, "first": "3D!beam",
                   "second": {"direction": "column", "splitPercentage": 66,
                              "first": {"direction": "column", "first": "Plot!tip", "second": "Plot!commands"},
                              "second": "Table!status"}},
    }
