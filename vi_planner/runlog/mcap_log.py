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
"""
from __future__ import annotations

import datetime as _dt
import functools
import json
import os
import queue
import re
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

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


# --------------------------------------------------------------------------- fast CDR

# Struct characters and sizes of the fixed-size primitives (CDR little endian, as the
# mcap_ros2 encoder writes them).
_PRIM_FMT = {
    "bool": ("?", 1), "byte": ("B", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4),
    "int64": ("q", 8), "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}


class _Unsupported(Exception):
    """A definition the fast encoder does not handle (wstring): use mcap_ros2's."""


def _u8(v):
    # rclpy hands `byte` fields out as bytes of length 1.
    return v[0] if isinstance(v, (bytes, bytearray)) else int(v)


def _u8s(values):
    return list(values) if isinstance(values, (bytes, bytearray)) else [_u8(v) for v in values]


def _msgdefs(type_name: str) -> dict:
    from mcap_ros2._dynamic import TimeDefinition, _for_each_msgdef

    defs = {"builtin_interfaces/Time": TimeDefinition, "builtin_interfaces/Duration": TimeDefinition}

    def add(name, short, spec):
        defs[name] = spec
        defs[short] = spec

    _for_each_msgdef(type_name, message_definition(type_name), add)
    return defs


class _EncoderSource:
    """Python source of one encoder function, generated from a message definition.

    The generated code writes exactly the bytes of mcap_ros2's CDR encoder (same
    alignment rules: each primitive aligned to its size, relative to the end of the
    4-byte encapsulation header; nothing written for empty sequences), but packs each
    run of consecutive fixed-size fields (nested messages flattened) with one
    precompiled ``struct.Struct`` per alignment residue, instead of one Python call
    per field.
    """

    def __init__(self, defs: dict):
        self.defs = defs
        self.lines: list[str] = []
        self.consts: dict[str, Any] = {"_u8": _u8, "_u8s": _u8s, "_struct": struct}
        self.run: list[tuple[str, int, str, int]] = []  # (struct char, size, expression, count)
        self.n = 0

    def name(self, prefix: str) -> str:
        self.n += 1
        return f"{prefix}{self.n}"

    def emit(self, indent: int, line: str) -> None:
        self.lines.append("    " * indent + line)

    def flush(self, indent: int) -> None:
        if not self.run:
            return
        structs = []
        for residue in range(8):
            fmt, offset = "<", residue
            for char, size, _, count in self.run:
                pad = -offset % size
                fmt += "x" * pad + (f"{count}{char}" if count != 1 else char)
                offset += pad + size * count
            structs.append(struct.Struct(fmt))
        values = ", ".join(expr for _, _, expr, _ in self.run)
        run_name = self.name("_RUN")
        if len({s.format for s in structs}) == 1:
            self.consts[run_name] = structs[0]
            self.emit(indent, f"b += {run_name}.pack({values})")
        else:
            self.consts[run_name] = tuple(structs)
            self.emit(indent, f"b += {run_name}[(len(b) - 4) & 7].pack({values})")
        self.run = []

    def length(self, indent: int, expr: str) -> None:
        """uint32 length prefix, aligned to 4 (len(b) - 4 and len(b) agree mod 4)."""
        self.flush(indent)
        self.consts.setdefault("_LEN", tuple(struct.Struct("<" + "x" * (-r % 4) + "I") for r in range(4)))
        self.emit(indent, f"b += _LEN[len(b) & 3].pack({expr})")

    def string(self, indent: int, expr: str) -> None:
        s = self.name("s")
        self.emit(indent, f"{s} = {expr}.encode()")
        self.length(indent, f"len({s}) + 1")
        self.emit(indent, f"b += {s}")
        self.emit(indent, 'b += b"\\0"')

    def sequence(self, indent: int, expr: str, t, name: str) -> str:
        """Length check or prefix of the array field ``expr`` and the head of the loop over
        it; returns the loop variable (the element's code goes at ``indent + 1``)."""
        seq = self.name("q")
        self.flush(indent)
        self.emit(indent, f"{seq} = {expr}")
        if t.is_fixed_size_array():
            self.emit(indent, f"if len({seq}) != {t.array_size}: raise ValueError('{name}')")
        else:
            if t.is_upper_bound:
                self.emit(indent, f"{seq} = {seq}[:{t.array_size}]")
            self.length(indent, f"len({seq})")
        item = self.name("e")
        self.emit(indent, f"for {item} in {seq}:")
        return item

    def message(self, spec, var: str, indent: int) -> None:
        if not spec.fields:
            self.run.append(("B", 1, "0", 1))  # ROS 2 gives empty messages one uint8
        for f in spec.fields:
            t = f.type
            expr = f"{var}.{f.name}"
            if t.type in ("wstring", "char"):  # rare; left to mcap_ros2's encoder
                raise _Unsupported(t.type)
            if not t.is_primitive_type():
                sub = self.defs[f"{t.pkg_name}/{t.type}"]
                if not t.is_array:
                    self.message(sub, expr, indent)
                    continue
                item = self.sequence(indent, expr, t, f.name)
                self.message(sub, item, indent + 1)
                self.flush(indent + 1)
                continue
            if t.type == "string":
                if not t.is_array:
                    self.flush(indent)
                    self.string(indent, expr)
                    continue
                item = self.sequence(indent, expr, t, f.name)
                self.string(indent + 1, item)
                continue
            char, size = _PRIM_FMT[t.type]
            conv = "_u8s" if t.type == "byte" else ""
            if not t.is_array:
                self.run.append((char, size, f"_u8({expr})" if t.type == "byte" else expr, 1))
            elif t.is_fixed_size_array():
                seq = self.name("q")
                self.flush(indent)
                self.emit(indent, f"{seq} = {conv}({expr})" if conv else f"{seq} = {expr}")
                self.emit(indent, f"if len({seq}) != {t.array_size}: raise ValueError('{f.name}')")
                self.run.append((char, size, f"*{seq}", t.array_size))
                self.flush(indent)
            else:
                seq = self.name("q")
                self.flush(indent)
                self.emit(indent, f"{seq} = {conv}({expr})" if conv else f"{seq} = {expr}")
                if t.is_upper_bound:
                    self.emit(indent, f"{seq} = {seq}[:{t.array_size}]")
                self.length(indent, f"len({seq})")
                self.emit(indent, f"if {seq}:")
                if size > 1:
                    self.emit(indent + 1, f'b += b"\\0" * ((4 - len(b)) & {size - 1})')
                self.emit(indent + 1, f"b += _struct.pack('<%d{char}' % len({seq}), *{seq})")


@functools.lru_cache(maxsize=None)
def _fast_encoder(type_name: str):
    """A compiled encoder for rclpy messages of ``type_name``, or None if unsupported."""
    defs = _msgdefs(type_name)
    pkg, _, name = _split_type(type_name)
    src = _EncoderSource(defs)
    try:
        src.message(defs[f"{pkg}/{name}"], "m", 1)
    except (_Unsupported, KeyError):
        return None
    src.flush(1)
    code = "def encode(m):\n    b = bytearray(b'\\x00\\x01\\x00\\x00')\n" + "\n".join(src.lines) + "\n    return bytes(b)\n"
    namespace = dict(src.consts)
    exec(compile(code, f"<cdr encoder {type_name}>", "exec"), namespace)
    encode = namespace["encode"]
    encode.source = code
    return encode


def encode(msg: Any, type_name: str | None = None) -> bytes | None:
    """CDR bytes of an rclpy message by the fast encoder; None if it cannot do the type.

    The bytes are the serialized form the rmw layer uses as well (same layout as Fast
    CDR; padding is zero, and nothing trails the last field), so they can be
    published as they are (``Publisher.publish(bytes)``).
    """
    encoder = _fast_encoder(type_name or ros_type_name(msg))
    if encoder is None:
        return None
    try:
        return encoder(msg)
    except Exception:  # an unexpected value type; the caller falls back
        return None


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


def _run_logs(log_dir: Path) -> list[tuple[str, int]]:
    """(name, size) of the run logs in ``log_dir`` (``<UTC time>Z_<id>.mcap``), oldest first."""
    out = []
    try:
        with os.scandir(log_dir) as entries:
            for e in entries:
                if e.name.endswith(".mcap") and "Z_" in e.name:
                    try:
                        out.append((e.name, e.stat(follow_symlinks=False).st_size))
                    except OSError:
                        pass  # removed meanwhile
    except OSError:
        return []
    out.sort()
    return out


def prune(log_dir: str | os.PathLike, keep: int = 0, max_bytes: int = 0) -> list[Path]:
    """Delete the oldest run logs until at most ``keep`` remain and they take at most
    ``max_bytes`` (0: no limit).  The newest log is never deleted, so a single log
    larger than ``max_bytes`` stays until the next one is written."""
    if keep <= 0 and max_bytes <= 0:
        return []
    log_dir = Path(log_dir)
    files = _run_logs(log_dir)
    count, total = len(files), sum(size for _, size in files)
    removed = []
    for name, size in files[:-1]:
        if (keep <= 0 or count <= keep) and (max_bytes <= 0 or total <= max_bytes):
            break
        try:
            (log_dir / name).unlink()
            removed.append(log_dir / name)
        except FileNotFoundError:
            pass  # someone else removed it
        except OSError:
            continue  # not ours to remove: it still counts
        count, total = count - 1, total - size
    return removed


def remove_stale_parts(log_dir: str | os.PathLike, older_than: float = 60.0) -> list[Path]:
    """Delete ``*.mcap.part`` files not modified for ``older_than`` seconds: left by a
    process killed while writing (a live writer finishes its file within a second)."""
    removed = []
    now = time.time()
    try:
        parts = list(Path(log_dir).glob("*.mcap.part"))
    except OSError:
        return removed
    for part in parts:
        try:
            if now - part.stat().st_mtime > older_than:
                part.unlink()
                removed.append(part)
        except OSError:
            pass
    return removed


class LogQueue:
    """Finishes run logs in one background thread, in the order they were submitted.

    A job is a callable that writes and closes one run log.  ``submit`` blocks while
    ``maxsize`` jobs are waiting, so a slow disk slows the caller down instead of
    letting memory grow (back-pressure).  A job may wait for a ``gate`` event (the
    node sets it once the service response is sent, so that the response is not
    delayed by the log being written).  :meth:`drain` waits until every submitted
    job is done (the node calls it before it exits on SIGINT).  Failures are kept for
    :meth:`take_failures` and passed to ``on_error``; the thread never dies of one.
    """

    #: Longest wait for a gate; a response that is never sent does not hold logs back.
    GATE_TIMEOUT = 0.5

    def __init__(self, maxsize: int = 32, on_error: Callable[[str], None] | None = None):
        self.maxsize = int(maxsize)
        self._jobs: queue.Queue = queue.Queue(self.maxsize)
        self._on_error = on_error
        self._failures: list[str] = []
        self._failures_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="vi_planner_log", daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[], Any], gate: threading.Event | None = None) -> None:
        """Queue one job; blocks while the queue is full."""
        self._jobs.put((job, gate))

    def pending(self) -> int:
        """Jobs submitted and not finished yet."""
        return self._jobs.unfinished_tasks

    def _run(self) -> None:
        while True:
            item = self._jobs.get()
            try:
                if item is None:
                    return
                job, gate = item
                if gate is not None:
                    gate.wait(self.GATE_TIMEOUT)
                job()
            except Exception as exc:  # noqa: BLE001 - one bad log must not stop the others
                self._fail(str(exc) or type(exc).__name__)
            finally:
                self._jobs.task_done()

    def _fail(self, reason: str) -> None:
        with self._failures_lock:
            self._failures.append(reason)
        if self._on_error is not None:
            try:
                self._on_error(reason)
            except Exception:  # noqa: BLE001
                pass

    def take_failures(self) -> list[str]:
        """The failures since the last call, oldest first."""
        with self._failures_lock:
            out, self._failures = self._failures, []
        return out

    def drain(self, timeout: float | None = None) -> bool:
        """Wait until every submitted job is done; False if ``timeout`` passed first."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._jobs.all_tasks_done:
            while self._jobs.unfinished_tasks:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._jobs.all_tasks_done.wait(remaining)
        return True

    def close(self, timeout: float | None = None) -> bool:
        """Drain, then stop the thread; False if the jobs did not finish in time."""
        done = self.drain(timeout)
        if done:
            self._jobs.put(None)
            self._thread.join(timeout)
        return done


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


def _definition_sections(text: str, type_name: str) -> dict[str, list[str]]:
    """A concatenated .msg definition as {"pkg/Type": its field and constant lines}, with
    comments, blank lines and spacing removed: what decoding depends on."""
    pkg, _, name = _split_type(type_name)
    sections: dict[str, list[str]] = {}
    current = sections.setdefault(f"{pkg}/{name}", [])
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or set(line) == {"="}:
            continue
        if line.startswith("MSG:"):
            parts = line[4:].strip().split("/")
            current = sections.setdefault(f"{parts[0]}/{parts[-1]}", [])
            continue
        current.append(" ".join(line.split()))
    return sections


@functools.lru_cache(maxsize=None)
def _installed_sections(type_name: str) -> dict[str, list[str]]:
    return _definition_sections(message_definition(type_name), type_name)


@functools.lru_cache(maxsize=256)  # run logs of one node share their schemas
def schema_problem(type_name: str, data: bytes) -> str | None:
    """Why a logged ros2msg schema cannot be trusted for decoding ``type_name`` (the
    definition differs from the installed one, in a field's type or name, ...); None if
    it is the installed definition up to comments and spacing."""
    if not data:
        return "the schema is empty"
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        return f"the schema is not UTF-8 text ({exc.reason} at byte {exc.start})"
    try:
        installed = _installed_sections(type_name)
    except LogError as exc:
        return f"no installed definition to check the schema against: {exc}"
    logged = _definition_sections(text, type_name)
    for section, want in installed.items():
        have = logged.get(section)
        if have is None:
            return f"the schema differs from the installed definition: it does not define {section}"
        for a, b in zip(have, want):
            if a != b:
                return f"the schema differs from the installed definition: {section} has {a!r}, installed {b!r}"
        if len(have) != len(want):
            extra = have[len(want)] if len(have) > len(want) else want[len(have)]
            which = "has the extra line" if len(have) > len(want) else "lacks the line"
            return f"the schema differs from the installed definition: {section} {which} {extra!r}"
    extra = sorted(set(logged) - set(installed))
    if extra:
        return f"the schema differs from the installed definition: it also defines {', '.join(extra)}"
    return None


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


def iter_run_logs(log_dir: str | os.PathLike) -> Iterator[Path]:
    yield from sorted(Path(log_dir).glob("*.mcap"))


def encode_parameters(values: Mapping[str, Any]) -> dict[str, str]:
    """Parameter values as Metadata strings that keep their type (JSON)."""
    return {str(k): json.dumps(v) for k, v in sorted(values.items())}
