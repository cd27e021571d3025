"""Message definitions and type hashes from the installed interface files (rosbag2's
concatenated ``ros2msg`` definition, RIHS01 hashes), and the check of a logged schema
against the installed definition."""
from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).
from mcap_ros2._dynamic import serialize_dynamic

from .layout import _PRIMITIVES, LogError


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
