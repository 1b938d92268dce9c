"""coord_sim: physics of m planar arms rigidly holding one object (Section 3 of the seed paper).

The core never imports rclpy; :mod:`coord_sim.node` is the ROS 2 adapter.
"""
