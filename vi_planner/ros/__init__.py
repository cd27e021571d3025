"""The ROS 2 side of vi_planner: the planner node and everything that touches rclpy.

- :mod:`.node`: the node (parameters, the GetPlan service, latched topics, run logs);
- :mod:`.params`: the parameter table, its validation and descriptors;
- :mod:`.qos`: the QoS profiles of the service and the latched topics;
- :mod:`.conversions`: ROS messages to and from the core's arrays, and the request rules;
- :mod:`.client`: ``PlanClient``, a small rclpy client, and its command line.
"""
