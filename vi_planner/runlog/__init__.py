"""Run logs: every planning request gets its own MCAP file, in rosbag2 layout, written
and read without rclpy.

The layout is what rosbag2_storage_mcap (Jazzy) writes, so ``ros2 bag info``, Foxglove
and the ``rosbags`` Python package open the files:

- profile ``ros2``; schema name ``pkg/msg/Type``, encoding ``ros2msg``, data the full
  concatenated definition (:func:`message_definition`);
- channel encoding ``cdr``, channel metadata ``offered_qos_profiles`` (every key rosbag2
  writes) and ``topic_type_hash`` (RIHS01, from the installed type description);
- a Metadata record ``rosbag2`` holding ``serialized_metadata`` (bag metadata v9).

Besides the messages, vi_planner writes two Metadata records of its own:
``vi_planner/parameters`` (each node parameter, JSON-encoded so its type survives) and
``vi_planner/request`` (request id, node time of the request, ...).

A file is written as ``<name>.mcap.part`` and renamed when complete (footer and CRCs
written, data flushed to disk), so a process killed mid-request leaves at most a
``.part`` file and every ``.mcap`` in the directory is whole.

Speed (a run log per request must not dominate a ~1 ms solve): messages are CDR-encoded
by encoders generated once per type from the message definition (:func:`encode`; the
same bytes as mcap_ros2's encoder, ~10x faster, which is also the serialized form the
rmw publishes), definitions and hashes are cached per type, and :class:`LogQueue`
lets a node finish its logs in a background thread.

Reading (:func:`read_run_log`) validates the CRCs, checks each channel's schema and
``topic_type_hash`` against the installed type before decoding, and checks the rosbag2
record's message counts; every problem is a :class:`LogError` naming the file and the
channel or record.

No ROS node code here: the writer takes message objects and plain dicts.

Modules: :mod:`.layout` (records, QoS, errors), :mod:`.typesupport` (definitions, type
hashes, schema checks), :mod:`.cdr` (encoding), :mod:`.writer`, :mod:`.reader`,
:mod:`.queue` (background writing) and :mod:`.retention` (what a log directory keeps).
"""
from .cdr import encode, ros_type_name, to_plain
from .layout import LATCHED_QOS, PARAMETERS_RECORD, REQUEST_RECORD, ROSBAG2_RECORD, ROSBAG2_VERSION, LogError
from .queue import LogQueue
from .reader import LoggedMessage, RunLog, read_run_log
from .retention import iter_run_logs, prune, remove_stale_parts
from .typesupport import message_definition, schema_problem, type_hash
from .writer import RunLogWriter, encode_parameters, log_file_name

__all__ = [
    "LATCHED_QOS", "PARAMETERS_RECORD", "REQUEST_RECORD", "ROSBAG2_RECORD", "ROSBAG2_VERSION", "LogError",
    "LogQueue", "LoggedMessage", "RunLog", "RunLogWriter", "encode", "encode_parameters", "iter_run_logs",
    "log_file_name", "message_definition", "prune", "read_run_log", "remove_stale_parts", "ros_type_name",
    "schema_problem", "to_plain", "type_hash",
]
