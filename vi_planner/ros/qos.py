"""The QoS profiles of vi_planner's ROS interface, for the node and for its callers.

``LATCHED`` is the profile of ``~/path``, ``~/controls`` and ``~/status``: a subscriber
that joins late still gets the last plan.

``SERVICE_QOS`` is the services' default profile with a history of 100 instead of 10,
and is meant for both ends of ``~/plan``:

* the node's request reader holds up to 100 waiting requests (requests are served one
  at a time; with 10, a burst from more callers lost the oldest);
* a caller's response reader: Fast DDS sends every response of a service to *all* of
  its clients' response readers, and each client filters out the ones for others.  With
  a history of 10, a client that has not taken its samples yet when more than 10
  responses arrive (30 callers at once on a loaded machine) loses its own response and
  waits forever.  Create clients of ``~/plan`` with ``qos_profile=SERVICE_QOS``.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

SERVICE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
