"""A clean-room ``ros2`` command line (node, topic, param, service, interface verbs) on rclpy."""
