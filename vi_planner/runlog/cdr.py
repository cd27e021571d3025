"""CDR encoding of ROS messages without rclpy: encoders generated once per type from the
message definition (the same bytes as mcap_ros2's encoder, about 10x faster, and the
serialized form the rmw publishes), and messages as plain data."""
from __future__ import annotations

import functools
import struct
from typing import Any

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).
from .layout import LogError
from .typesupport import _split_type, message_definition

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
