"""Writing one run log: ``<name>.mcap.part``, renamed to ``<name>.mcap`` once complete
(footer and CRCs written, data flushed to disk), so that every ``.mcap`` in a log
directory is whole."""
from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).
from .cdr import _fast_encoder, ros_type_name, to_plain
from .layout import _LATCHED_QOS_YAML, LATCHED_QOS, ROSBAG2_RECORD, ROSBAG2_VERSION, LogError
from .typesupport import _encoder, message_definition, type_hash


def log_file_name(when: _dt.datetime, request_id: str) -> str:
    """'<UTC time>_<request id>.mcap'; the time sorts chronologically and has no colons."""
    utc = when.astimezone(_dt.timezone.utc)
    return f"{utc.strftime('%Y%m%dT%H%M%S')}.{utc.microsecond:06d}Z_{request_id}.mcap"


@dataclass
class _Channel:
    id: int
    type_name: str
    encoder: Any  # the fast encoder, None if the type needs mcap_ros2's
    count: int = 0
    sequence: int = 0


def _why_not_writable(folder: Path, exc: OSError) -> str:
    """The reason a run log cannot be created in ``folder``: for "File exists" and
    "Not a directory", which part of the path is a file."""
    if isinstance(exc, (FileExistsError, NotADirectoryError)):
        for part in (folder, *folder.parents):
            if part.exists() and not part.is_dir():
                return f"{part} is a file, not a directory; set log_dir to a directory"
    return exc.strerror or str(exc)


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
            raise LogError(f"cannot write run log {self.path}: {_why_not_writable(self.path.parent, exc)}") from None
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
        ch = _Channel(channel_id, type_name, _fast_encoder(type_name))
        self._channels[topic] = ch
        return ch

    def write(self, topic: str, msg: Any, log_time_ns: int, type_name: str | None = None,
              data: bytes | None = None) -> None:
        """Append one message (an rclpy message, or a plain dict with ``type_name``);
        ``data``: its CDR bytes from :func:`encode`, if the caller has them already."""
        type_name = type_name or ros_type_name(msg)
        ch = self._channel(topic, type_name)
        if data is None and ch.encoder is not None and not isinstance(msg, Mapping):
            try:
                data = ch.encoder(msg)
            except Exception:  # an unexpected value type: mcap_ros2's encoder converts it
                data = None
        if data is None:
            data = _encoder(type_name)(to_plain(msg) if not isinstance(msg, Mapping) else msg)
        try:
            self._writer.add_message(
                channel_id=ch.id, log_time=int(log_time_ns), publish_time=int(log_time_ns),
                sequence=ch.sequence, data=data,
            )
        except OSError as exc:  # a chunk is flushed to the file: ENOSPC and the like
            raise LogError(f"cannot write run log {self.path}: {exc.strerror or exc}") from None
        ch.sequence += 1
        ch.count += 1
        self._times.append(int(log_time_ns))

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        try:
            self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})
        except OSError as exc:
            raise LogError(f"cannot write run log {self.path}: {exc.strerror or exc}") from None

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
        # JSON is YAML (1.2 flow style), which rosbag2 reads with yaml-cpp; PyYAML's
        # dumper cost 0.6 ms per run log, json 0.03 ms.
        return json.dumps(info)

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


def encode_parameters(values: Mapping[str, Any]) -> dict[str, str]:
    """Parameter values as Metadata strings that keep their type (JSON)."""
    return {str(k): json.dumps(v) for k, v in sorted(values.items())}
