"""ROS file formats without rclpy: rosbag2/MCAP bags and the installed interface definitions.

One job per module: :mod:`rosio.writer` (the bag writer and its interruption contract),
:mod:`rosio.reindex` (recovery of a killed writer's bag), :mod:`rosio.metadata` (``metadata.yaml``,
QoS text), :mod:`rosio.mcap_records` (MCAP record bytes, chunks, summary), :mod:`rosio.cdr` (exact
CDR payload length), :mod:`rosio.interfaces` (the installed interface definitions) and
:mod:`rosio.bag` (the command ``python -m rosio.bag reindex DIR``).

Importable by the nodes, the recorder, the Foxglove bridge, the spawner and the ``ros2`` CLI alike;
``import rosio`` loads nothing (the submodules import yaml, mcap and rosbags).
"""
