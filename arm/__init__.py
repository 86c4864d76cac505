"""ROS-free core of the node graph: names on the graph, the control law, the lockstep
bookkeeping and message validation. numpy and the standard library only, so that a
segment node starts fast (no scipy, no cvxpy)."""
