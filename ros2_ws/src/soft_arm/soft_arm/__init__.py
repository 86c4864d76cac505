"""ROS 2 adapters of the segmented soft arm: segment node, beam simulator, DDS profile, QoS.

The logic lives in the ROS-free packages ``arm`` (control law, lockstep, message validation),
``synthesis.gains`` (gain format) and ``sim`` (beam model); these nodes only move messages.

Importing the package pins numpy's BLAS to one thread (``common.blas.pin_blas``: 41 processes
with default threading thrash a 2-core machine). The package runs before any of its modules, so
every node module gets this with its first line of imports, before numpy loads.
"""

from common.blas import pin_blas as _pin_blas

_pin_blas()
