"""MCAP run logs in rosbag2 layout: every planning request gets its own file.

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

No ROS node code here: the writer takes message objects and plain dicts.
"""
from __future__ import annotations

import datetime as _dt
import functools
import json
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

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


# --------------------------------------------------------------------------- definitions


def _share_dirs() -> list[Path]:
    # AMENT_PREFIX_PATH is the ROS way; a PyPI-wheel venv (which does not set it) is
    # itself the prefix, hence the sys.prefix fallback.
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _interface_file(type_name: str, suffix: str) -> Path:
    pkg, kind, name = _split_type(type_name)
    for share in _share_dirs():
        candidate = share / pkg / kind / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    raise LogError(
        f"no {suffix} file for {type_name} under $AMENT_PREFIX_PATH or {sys.prefix} "
        f"(looked for share/{pkg}/{kind}/{name}{suffix}); is the {pkg} package installed?"
    )


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    raise LogError(f"not a ROS type name: {type_name!r} (expected pkg/msg/Type)")


def _dependencies(pkg: str, text: str) -> set[str]:
    """pkg/Type names a .msg text refers to (field types that are not primitive)."""
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = re.sub(r"\[.*?\]$", "", line.split()[0])
        ftype = re.sub(r"<=\d+$", "", ftype)  # bounded strings: string<=10
        if ftype in _PRIMITIVES:
            continue
        if "/" in ftype:
            p, *_, t = ftype.split("/")
            deps.add(f"{p}/{t}")
        else:
            deps.add(f"{pkg}/{ftype}")
    return deps


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full concatenated .msg definition, as rosbag2 stores it in a schema.

    The root text first; then each dependency not seen yet, in sorted order and
    depth first: ``"\\n" + "=" * 80 + "\\nMSG: pkg/Type\\n" + text``.
    """
    seen: set[str] = set()

    def text_of(pkg_type: str) -> str:
        pkg, _, name = _split_type(pkg_type)
        text = _interface_file(f"{pkg}/msg/{name}", ".msg").read_text()
        out = text
        for dep in sorted(_dependencies(pkg, text)):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + "=" * 80 + f"\nMSG: {dep}\n" + text_of(dep)
        return out

    pkg, _, name = _split_type(type_name)
    return text_of(f"{pkg}/{name}")


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 type hash from the installed type description (.json), or '' if absent."""
    try:
        path = _interface_file(type_name, ".json")
    except LogError:
        return ""
    data = json.loads(path.read_text())
    for item in data.get("type_hashes", []):
        if item.get("type_name") == type_name:
            return str(item.get("hash_string", ""))
    return ""


@functools.lru_cache(maxsize=None)
def _encoder(type_name: str):
    return serialize_dynamic(type_name, message_definition(type_name))[type_name]


def ros_type_name(msg: Any) -> str:
    """'nav_msgs/msg/Path' for an rclpy message object."""
    module = type(msg).__module__.split(".")
    if len(module) < 2 or module[1] not in ("msg", "srv", "action"):
        raise LogError(f"{type(msg).__name__} is not an rclpy message (module {type(msg).__module__})")
    return f"{module[0]}/{module[1]}/{type(msg).__name__}"


def to_plain(msg: Any) -> Any:
    """An rclpy message as nested dicts and lists of plain Python values.

    Needed because rclpy hands ``byte`` fields (DiagnosticStatus.level) out as
    ``bytes``, which the CDR encoder cannot take, and primitive arrays as
    array.array / numpy arrays.
    """
    if hasattr(msg, "get_fields_and_field_types"):
        out = {}
        for name, ftype in msg.get_fields_and_field_types().items():
            value = getattr(msg, name)
            if ftype == "octet" or ftype == "byte":
                out[name] = value[0] if isinstance(value, (bytes, bytearray)) else int(value)
            else:
                out[name] = to_plain(value)
        return out
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    if isinstance(msg, (list, tuple)) or type(msg).__name__ in ("array", "ndarray"):
        return [to_plain(v) for v in msg]
    if hasattr(msg, "item") and not isinstance(msg, (str, bytes)):
        return msg.item()  # numpy scalar
    return msg


# --------------------------------------------------------------------------- writing


def log_file_name(when: _dt.datetime, request_id: str) -> str:
    """'<UTC time>_<request id>.mcap'; the time sorts chronologically and has no colons."""
    utc = when.astimezone(_dt.timezone.utc)
    return f"{utc.strftime('%Y%m%dT%H%M%S')}.{utc.microsecond:06d}Z_{request_id}.mcap"


@dataclass
class _Channel:
    id: int
    type_name: str
    encoder: Any
    count: int = 0
    sequence: int = 0


class RunLogWriter:
    """One run log: messages, metadata records, then :meth:`close` makes it final.

    Opening creates ``log_dir`` if needed; every failure is a :class:`LogError`
    naming the file, so the caller can report it and go on planning.
    """

    def __init__(self, path: str | os.PathLike, ros_distro: str | None = None):
        self.path = Path(path)
        self.part = self.path.with_name(self.path.name + ".part")
        self.ros_distro = ros_distro or os.environ.get("ROS_DISTRO", "jazzy")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.part, "wb")
        except OSError as exc:
            raise LogError(f"cannot write run log {self.path}: {exc.strerror or exc}") from None
        self._writer = McapWriter(self._file, compression=CompressionType.ZSTD)
        from vi_planner import __version__

        self._writer.start(profile="ros2", library=f"vi_planner {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, _Channel] = {}
        self._times: list[int] = []
        self._closed = False

    def _channel(self, topic: str, type_name: str) -> _Channel:
        ch = self._channels.get(topic)
        if ch is not None:
            if ch.type_name != type_name:
                raise LogError(f"topic {topic} is {ch.type_name}, cannot also log {type_name}")
            return ch
        definition = message_definition(type_name)
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=definition.encode()
            )
        channel_id = self._writer.register_channel(
            topic=topic,
            message_encoding="cdr",
            schema_id=self._schemas[type_name],
            metadata={
                "offered_qos_profiles": _LATCHED_QOS_YAML,
                "topic_type_hash": type_hash(type_name),
            },
        )
        ch = _Channel(channel_id, type_name, _encoder(type_name))
        self._channels[topic] = ch
        return ch

    def write(self, topic: str, msg: Any, log_time_ns: int, type_name: str | None = None) -> None:
        """Append one message (an rclpy message, or a plain dict with ``type_name``)."""
        type_name = type_name or ros_type_name(msg)
        ch = self._channel(topic, type_name)
        data = ch.encoder(to_plain(msg) if not isinstance(msg, Mapping) else msg)
        self._writer.add_message(
            channel_id=ch.id, log_time=int(log_time_ns), publish_time=int(log_time_ns),
            sequence=ch.sequence, data=data,
        )
        ch.sequence += 1
        ch.count += 1
        self._times.append(int(log_time_ns))

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def _bag_metadata(self) -> str:
        start = min(self._times) if self._times else 0
        duration = (max(self._times) - start) if self._times else 0
        count = sum(ch.count for ch in self._channels.values())
        info = {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic,
                        "type": ch.type_name,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": [dict(LATCHED_QOS)],
                        "type_description_hash": type_hash(ch.type_name),
                    },
                    "message_count": ch.count,
                }
                for topic, ch in self._channels.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [
                {
                    "path": self.path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": {},
            "ros_distro": self.ros_distro,
        }
        return _yaml(info)

    def close(self) -> Path:
        """Write the rosbag2 record, footer and CRCs, sync, rename to the final name."""
        if self._closed:
            return self.path
        try:
            self._writer.add_metadata(ROSBAG2_RECORD, {"serialized_metadata": self._bag_metadata()})
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            os.replace(self.part, self.path)
        except OSError as exc:
            self.abort()
            raise LogError(f"cannot finish run log {self.path}: {exc.strerror or exc}") from None
        self._closed = True
        return self.path

    def abort(self) -> None:
        """Drop the unfinished file (no half-written .mcap is ever left)."""
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass
        try:
            self.part.unlink()
        except OSError:
            pass

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def prune(log_dir: str | os.PathLike, keep: int) -> list[Path]:
    """Delete the oldest run logs so that at most ``keep`` remain (0: keep all)."""
    if keep <= 0:
        return []
    files = sorted(Path(log_dir).glob("*Z_*.mcap"))
    removed = []
    for path in files[: max(0, len(files) - keep)]:
        try:
            path.unlink()
            removed.append(path)
        except OSError:
            pass  # someone else removed it, or it is not ours to remove
    return removed


# --------------------------------------------------------------------------- reading


@dataclass
class LoggedMessage:
    topic: str
    type_name: str
    log_time_ns: int
    message: Any  # decoded by mcap_ros2: attribute access like the rclpy message


@dataclass
class RunLog:
    path: Path
    profile: str
    messages: list[LoggedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    channel_metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    def by_topic(self, topic: str) -> list[LoggedMessage]:
        return [m for m in self.messages if m.topic == topic]

    def by_type(self, type_name: str) -> list[LoggedMessage]:
        return [m for m in self.messages if m.type_name == type_name]

    def topic_ending(self, suffix: str) -> LoggedMessage | None:
        found = [m for m in self.messages if m.topic.endswith(suffix)]
        return found[-1] if found else None

    @property
    def parameters(self) -> dict[str, Any]:
        """The node parameters, decoded back to their types."""
        return {k: json.loads(v) for k, v in self.metadata.get(PARAMETERS_RECORD, {}).items()}

    @property
    def request(self) -> dict[str, str]:
        return dict(self.metadata.get(REQUEST_RECORD, {}))


def read_run_log(path: str | os.PathLike) -> RunLog:
    """Read a run log with CRC validation; LogError says what is wrong with the file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
            log = RunLog(path=path, profile=reader.get_header().profile)
            summary = reader.get_summary()
            if summary is not None:
                for ch in summary.channels.values():
                    log.channel_metadata[ch.topic] = dict(ch.metadata)
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
                log.messages.append(LoggedMessage(channel.topic, schema.name, message.log_time, decoded))
            for record in reader.iter_metadata():
                log.metadata[record.name] = dict(record.metadata)
    except OSError as exc:
        raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None
    except Exception as exc:  # mcap raises its own error types for corrupt files
        raise LogError(f"{path} is not a readable MCAP run log: {type(exc).__name__}: {exc}") from None
    return log


def iter_run_logs(log_dir: str | os.PathLike) -> Iterator[Path]:
    yield from sorted(Path(log_dir).glob("*.mcap"))


def encode_parameters(values: Mapping[str, Any]) -> dict[str, str]:
    """Parameter values as Metadata strings that keep their type (JSON)."""
    return {str(k): json.dumps(v) for k, v in sorted(values.items())}
