"""The QoS profiles of vi_planner's ROS interface, for the node and for its callers.

``STATUS_HISTORY`` (``~/status``) and ``PLAN_HISTORY`` (``~/path``, ``~/controls``) are
the node's publishers: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST with a history of
:data:`STATUS_DEPTH` and :data:`PLAN_DEPTH` messages.  Several callers use the node at
once and each one picks its own messages out of these topics
(:mod:`vi_planner.ros.pairing`); with a history of one, a message still on its way to a
slow caller was replaced by the next caller's, and a caller that joins late still gets
the recent ones.  Callers that pair (:class:`vi_planner.ros.client.PlanClient`) subscribe
with the same profiles.

``LATCHED`` is the same but depth 1: for a subscriber that only wants the last plan
(``ros2 topic echo``, RViz).  It matches the node's publishers (depth is not part of
QoS matching), and a late joiner gets the newest message only.

``MAP_SUBSCRIPTIONS`` are the node's possible subscriptions of ``map_topic``, all depth
1: reliable + transient local (``LATCHED``: map_server's and Nav2's latched map, also the
one published before the node started; always there), reliable + volatile (the default
QoS of a ROS publisher: SLAM nodes, custom mappers; its maps then arrive reliably) and
best effort + volatile (matches every publisher: best-effort ones too).  The second and
third are created only once a publisher the first cannot match is found
(:func:`vi_planner.ros.maps.extra_map_subscriptions`).  A publisher matches each of them
whose requests it meets, so once there are several, one map can arrive up to three
times; :class:`vi_planner.ros.maps.MapSource` prepares it once.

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

#: Statuses the node keeps for callers (small messages: about 1 kB each).
STATUS_DEPTH = 100
#: Paths and controls the node keeps (a path is about 90 bytes per pose).
PLAN_DEPTH = 16


def _latched(depth: int) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


STATUS_HISTORY = _latched(STATUS_DEPTH)
PLAN_HISTORY = _latched(PLAN_DEPTH)
LATCHED = _latched(1)

MAP_SUBSCRIPTIONS = (
    LATCHED,
    QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
               reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE),
    QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
               reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE),
)

SERVICE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
