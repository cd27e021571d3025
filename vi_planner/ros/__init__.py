"""The ROS 2 side of vi_planner: the planner node and everything that touches rclpy.

- :mod:`.node`: the node (parameters, the GetPlan service, latched topics, run logs);
- :mod:`.params`: the parameter table, its validation and descriptors;
- :mod:`.qos`: the QoS profiles of the service and the latched topics;
- :mod:`.messages`: ROS messages to and from the core's arrays;
- :mod:`.requests`: the request rules, and one request end to end (:func:`~.requests.respond`);
- :mod:`.client`: ``PlanClient``, a small rclpy client, and its command line;
- :mod:`.pairing`: how a caller finds its own status, path and controls;
- :mod:`.rclpy_compat`: every use of rclpy's internals, in one tested place.
"""
