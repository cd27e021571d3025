"""Reading a run log: CRCs validated, each channel's schema and ``topic_type_hash``
checked against the installed type before anything is decoded, the rosbag2 record's
message counts checked; every problem is a :class:`LogError` naming the file and the
channel or record."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import yaml
from mcap.reader import make_reader

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).
from mcap_ros2.decoder import DecoderFactory

from .layout import PARAMETERS_RECORD, REQUEST_RECORD, ROSBAG2_RECORD, LogError
from .typesupport import schema_problem, type_hash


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
        """The node parameters, decoded back to their types; LogError names a value
        that is not JSON."""
        out = {}
        for k, v in self.metadata.get(PARAMETERS_RECORD, {}).items():
            try:
                out[k] = json.loads(v)
            except ValueError as exc:
                raise LogError(f"{self.path}: parameter {k!r} in the {PARAMETERS_RECORD} record is not JSON "
                               f"({exc}): {v[:40]!r}") from None
        return out

    @property
    def request(self) -> dict[str, str]:
        return dict(self.metadata.get(REQUEST_RECORD, {}))


def _channel_problem(channel, schema) -> str | None:
    if schema is None:
        return "the channel has no schema"
    if channel.message_encoding != "cdr" or schema.encoding != "ros2msg":
        return (f"message encoding {channel.message_encoding!r} with schema encoding {schema.encoding!r}; "
                "a run log holds 'cdr' with 'ros2msg'")
    problem = schema_problem(schema.name, schema.data)
    if problem:
        return problem
    logged_hash = channel.metadata.get("topic_type_hash", "")
    installed_hash = type_hash(schema.name)
    if logged_hash and installed_hash and logged_hash != installed_hash:
        return f"topic_type_hash {logged_hash} differs from the installed type's {installed_hash}"
    return None


def _check_bag_counts(path: Path, log: RunLog) -> None:
    """The rosbag2 record's message counts against the messages in the file."""
    record = log.metadata.get(ROSBAG2_RECORD)
    if record is None:
        return
    where = f"{path}: the {ROSBAG2_RECORD} record's serialized_metadata"
    text = record.get("serialized_metadata", "")
    try:
        info = json.loads(text)  # what RunLogWriter writes (JSON is YAML), 20x faster to read
    except ValueError:
        info = None
    try:
        if info is None:
            info = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise LogError(f"{where} is not YAML: {' '.join(str(exc).split())}") from None
    try:
        counts = {t["topic_metadata"]["name"]: int(t["message_count"]) for t in info["topics_with_message_count"]}
    except (KeyError, TypeError, ValueError):
        raise LogError(f"{where} has no valid topics_with_message_count list") from None
    actual: dict[str, int] = {}
    for m in log.messages:
        actual[m.topic] = actual.get(m.topic, 0) + 1
    for topic in sorted(set(counts) | set(actual)):
        if counts.get(topic, 0) != actual.get(topic, 0):
            raise LogError(f"{where} says {counts.get(topic, 0)} message(s) on {topic}; "
                           f"the file holds {actual.get(topic, 0)}")


def read_run_log(path: str | os.PathLike) -> RunLog:
    """Read a run log with CRC validation; LogError says what is wrong with the file.

    Each channel's schema is checked against the installed message definition (and its
    ``topic_type_hash`` against the installed type hash) before a message is decoded,
    so an altered definition is reported instead of decoding to garbage; the rosbag2
    record's message counts must match the messages in the file.
    """
    path = Path(path)
    factory = DecoderFactory()
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            log = RunLog(path=path, profile=reader.get_header().profile)
            summary = reader.get_summary()
            if summary is not None:
                for ch in summary.channels.values():
                    log.channel_metadata[ch.topic] = dict(ch.metadata)
            decoders: dict[int, Callable[[bytes], Any]] = {}
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                decoder = decoders.get(channel.id)
                if decoder is None:
                    problem = _channel_problem(channel, schema)
                    if problem:
                        name = schema.name if schema is not None else "no schema"
                        raise LogError(f"{path}: channel {channel.topic} ({name}): {problem}")
                    decoder = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                try:
                    decoded = decoder(message.data)
                except Exception as exc:  # noqa: BLE001 - the CDR decoder's errors are of many types
                    raise LogError(f"{path}: channel {channel.topic} ({schema.name}): message {message.sequence} "
                                   f"does not decode: {type(exc).__name__}: {exc}") from None
                log.messages.append(LoggedMessage(channel.topic, schema.name, message.log_time, decoded))
            for record in reader.iter_metadata():
                log.metadata[record.name] = dict(record.metadata)
    except LogError:
        raise
    except OSError as exc:
        raise LogError(f"cannot read {path}: {exc.strerror or exc}") from None
    except Exception as exc:  # mcap raises its own error types for corrupt files
        raise LogError(f"{path} is not a readable MCAP run log: {type(exc).__name__}: {exc}") from None
    _check_bag_counts(path, log)
    return log
