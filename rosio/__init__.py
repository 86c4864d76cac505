"""ROS file formats without rclpy: rosbag2/MCAP bags (:mod:`rosio.bag`) and the installed interface
definitions (:mod:`rosio.interfaces`).

Importable by the nodes, the recorder, the Foxglove bridge, the spawner and the ``ros2`` CLI alike;
``import rosio`` loads nothing (the submodules import yaml, mcap and rosbags).
"""
