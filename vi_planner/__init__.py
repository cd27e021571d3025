"""vi_planner: optimal trajectories for nonholonomic systems by discrete variational integrators.

Packages by responsibility:

- ``vi_planner.core``: the solver library (systems, the discrete problem, the planner);
  it never imports rclpy;
- ``vi_planner.ros``: the ROS 2 node, its parameters, message conversions and client;
- ``vi_planner.runlog``: MCAP run logs, written and read without rclpy;
- ``vi_planner.tools``: the ``vi-planner`` command line (plan, replay, plots).
"""

__version__ = "0.1.0"
