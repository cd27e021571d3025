"""vi_planner: optimal trajectories for nonholonomic systems by discrete variational integrators.

``vi_planner.core`` is the solver library and never imports rclpy; the ROS 2 node,
message conversions and MCAP logging live beside it.
"""

__version__ = "0.1.0"
