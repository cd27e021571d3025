"""What a log directory keeps: the run logs in it, the oldest deleted beyond a count or a
size, and the ``.part`` files a killed process left behind."""
from __future__ import annotations

import os
import re
import time
from pathlib import Path
from typing import Iterator

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).


#: The name of a run log (:func:`~vi_planner.runlog.writer.log_file_name`): only such
#: files are counted and deleted, not other recordings kept in the same directory.
RUN_LOG_NAME = re.compile(r"\d{8}T\d{6}\.\d{6}Z_[^/]+\.mcap")


def _run_logs(log_dir: Path) -> list[tuple[str, int]]:
    """(name, size) of the run logs in ``log_dir`` (``<UTC time>Z_<id>.mcap``), oldest first."""
    out = []
    try:
        with os.scandir(log_dir) as entries:
            for e in entries:
                if RUN_LOG_NAME.fullmatch(e.name) and e.is_file(follow_symlinks=False):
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


def iter_run_logs(log_dir: str | os.PathLike) -> Iterator[Path]:
    yield from sorted(Path(log_dir).glob("*.mcap"))
