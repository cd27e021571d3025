"""The run-log layout: rosbag2's MCAP profile (``ros2`` profile, ``ros2msg`` schemas,
``cdr`` messages, ``offered_qos_profiles`` and ``topic_type_hash`` on each channel, a
``rosbag2`` metadata record), vi_planner's own metadata records, and the error type."""
from __future__ import annotations

import yaml

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).

PARAMETERS_RECORD = "vi_planner/parameters"
REQUEST_RECORD = "vi_planner/request"
ROSBAG2_RECORD = "rosbag2"
ROSBAG2_VERSION = 9

# RMW_DURATION_INFINITE as rosbag2 writes it.
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
#: The QoS every vi_planner topic is offered with: latched (RELIABLE + TRANSIENT_LOCAL,
#: depth 1), so that ``ros2 bag play`` republishes the logged plan the way the node did.
LATCHED_QOS = {
    "history": "keep_last",
    "depth": 1,
    "reliability": "reliable",
    "durability": "transient_local",
    "deadline": dict(_INFINITE),
    "lifespan": dict(_INFINITE),
    "liveliness": "automatic",
    "liveliness_lease_duration": dict(_INFINITE),
    "avoid_ros_namespace_conventions": False,
}

# libyaml's dumper when PyYAML was built with it: the pure-Python one costs milliseconds
# per request.
_Dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _yaml(data) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False)


_LATCHED_QOS_YAML = _yaml([LATCHED_QOS])

_PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}


class LogError(OSError):
    """A run log could not be written or read; the message says which file and why."""
