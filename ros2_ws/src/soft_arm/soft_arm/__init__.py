"""ROS 2 adapters of the segmented soft arm: segment node, beam simulator, DDS profile, QoS.

The logic lives in the ROS-free packages ``arm`` (control law, lockstep, message validation),
``synthesis.gains`` (gain format) and ``sim`` (beam model); these nodes only move messages.
"""
