"""ROS 2 adapters of the segmented soft arm: segment node, beam simulator, DDS profile, QoS.

The logic lives in the ROS-free packages ``arm`` (control law, lockstep, message validation),
``synthesis.gains`` (gain format) and ``sim`` (beam model); these nodes only move messages.

Importing the package has no side effect: a node process pins numpy's BLAS to one thread when it
starts (``soft_arm.runtime.run_node`` calls ``common.blas.pin_blas``), and the spawner, which
imports ``soft_arm.domain`` and ``soft_arm.dds``, is left as it is.
"""
