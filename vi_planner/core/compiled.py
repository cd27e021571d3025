"""Compiled stage functions and the Newton kernel's library (:mod:`.kernel`), cached on
disk.

The stage function is the only CasADi code evaluated in the planner's inner loop; the
interpreted SX virtual machine is ~3.5x slower than the same function compiled by gcc.
Compilation takes ~0.2 s, so the shared library is cached:

- location: ``$VI_PLANNER_CACHE`` if set, else ``$XDG_CACHE_HOME/vi_planner``, else
  ``~/.cache/vi_planner``;
- key: SHA-256 of the generated C source, the compiler command and the CasADi version,
  so any change of the system, its parameters, the discretisation or the toolchain
  builds a new library (old ones are never reused, and may be deleted at any time).

Without a working C compiler the interpreted function is used; nothing else changes.
When compiling fails, the note says so with the compiler's own error output.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
import shutil
import subprocess
import tempfile
import threading
from pathlib import Path
from typing import NamedTuple

import casadi as ca

CFLAGS = ("-O2", "-shared", "-fPIC")
#: Object files of a library (see :func:`compile_library`): the stage functions' flags
#: without ``-shared``, so that the same C compiles to the same machine code.
OBJECT_FLAGS = ("-O2", "-fPIC")
#: The compiler's error output kept in a note (its end, where the error usually is).
STDERR_CHARS = 2000


def cache_dir() -> Path:
    env = os.environ.get("VI_PLANNER_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vi_planner"


def compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def _source(fn: ca.Function, folder: str) -> bytes:
    cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    cg.add(fn)
    cg.generate(folder + os.sep)
    return (Path(folder) / f"{fn.name()}.c").read_bytes()


def _build(src_path: Path, target: Path, cc: str, tmp: str, flags=CFLAGS) -> None:
    """Compile ``src_path`` to the shared library ``target`` (published atomically:
    concurrent builders of the same key never see half a file)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp_so = Path(tmp) / "out.so"
    subprocess.run([cc, *flags, "-o", str(tmp_so), str(src_path)], check=True, capture_output=True, timeout=120)
    _publish(tmp_so, target)


def _publish(tmp_so: Path, target: Path) -> None:
    """Copy ``tmp_so`` to ``target`` atomically, through a staging file of its own (two
    threads or processes building the same key each stage their copy)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    staged = target.parent / f".{target.name}.{os.getpid()}.{threading.get_ident()}.{secrets.token_hex(4)}.tmp"
    fd = os.open(staged, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # (the umask applies, as to a copy)
    try:
        with os.fdopen(fd, "wb") as out, open(tmp_so, "rb") as src:
            shutil.copyfileobj(src, out)
        os.replace(staged, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(staged)
        raise


def failure(exc: BaseException) -> str:
    """What went wrong in a compiler run, with the compiler's error output."""
    err = getattr(exc, "stderr", None)
    if isinstance(err, bytes):
        err = err.decode(errors="replace")
    err = (err or "").strip()
    if len(err) > STDERR_CHARS:
        err = "..." + err[-STDERR_CHARS:]
    return f"{exc}" + (f"; compiler output:\n{err}" if err else "")


class Unit(NamedTuple):
    """One C source file of a library, and its own compiler flags."""

    filename: str
    source: bytes
    flags: tuple = ()


def compile_library(name: str, units, headers=(), link_flags=()) -> tuple[Path | None, str]:
    """The shared library of the C files ``units`` (each compiled with OBJECT_FLAGS and
    its own flags, next to the ``headers``, (filename, bytes) pairs), from cache when
    possible, or None; and a note saying what happened (with the compiler's error output
    when compiling failed).  The key covers every file, flag and the compiler."""
    cc = compiler()
    if cc is None:
        return None, "no C compiler found"
    digest = hashlib.sha256(" ".join((cc, *OBJECT_FLAGS, *link_flags)).encode())
    for fname, data in headers:
        digest.update(f"\0{fname}\0".encode() + data)
    for unit in units:
        digest.update(f"\0{unit.filename}\0{' '.join(unit.flags)}\0".encode() + unit.source)
    target = cache_dir() / f"{name}_{digest.hexdigest()[:20]}.so"
    if target.exists():
        return target, f"compiled (cached {target})"
    with tempfile.TemporaryDirectory(prefix="vi_planner_cg_") as tmp:
        for fname, data in headers:
            (Path(tmp) / fname).write_bytes(data)
        objects = []
        try:
            for unit in units:
                (Path(tmp) / unit.filename).write_bytes(unit.source)
                obj = str(Path(tmp) / (unit.filename + ".o"))
                subprocess.run([cc, *OBJECT_FLAGS, *unit.flags, "-c", "-o", obj, unit.filename],
                               cwd=tmp, check=True, capture_output=True, timeout=120)
                objects.append(obj)
            tmp_so = Path(tmp) / "out.so"
            subprocess.run([cc, "-shared", "-o", str(tmp_so), *objects, *link_flags],
                           cwd=tmp, check=True, capture_output=True, timeout=120)
            _publish(tmp_so, target)
        except (OSError, subprocess.SubprocessError) as exc:
            return None, f"compiling failed: {failure(exc)}"
    return target, f"compiled to {target}"


class StageCode(NamedTuple):
    """The C code of a stage function, renamed so that its name is unique to the code."""

    name: str
    source: bytes


def stage_code(fn: ca.Function, cc: str | None = None) -> StageCode:
    """The generated C source of ``fn`` under the name ``<name>_<key>``, the key being the
    SHA-256 of its code, the compiler command (``cc``, default :func:`compiler`) and the
    CasADi version.  The key is part of the symbol name, so that libraries of different
    systems loaded into one process can never resolve to each other's code."""
    cc = cc or compiler() or ""
    with tempfile.TemporaryDirectory(prefix="vi_planner_cg_") as tmp:
        key = hashlib.sha256(
            _source(fn, tmp) + " ".join((cc, *CFLAGS)).encode() + ca.__version__.encode()
        ).hexdigest()[:20]
        name = f"{fn.name()}_{key}"
        sx_in = fn.sx_in()
        renamed = ca.Function(name, sx_in, fn.call(sx_in), fn.name_in(), fn.name_out())
        return StageCode(name, _source(renamed, tmp))


def compile_function(fn: ca.Function, code: StageCode | None = None) -> tuple[ca.Function, str]:
    """``fn`` compiled (from cache when possible) and a note saying what happened
    (``code``: its :func:`stage_code`, when already generated).

    Returns the interpreted ``fn`` itself, with the reason, when compiling fails."""
    cc = compiler()
    if cc is None:
        return fn, "interpreted (no C compiler found)"
    code = code or stage_code(fn, cc)
    name = code.name
    target = cache_dir() / f"{name}.so"
    if not target.exists():
        with tempfile.TemporaryDirectory(prefix="vi_planner_cg_") as tmp:
            src_path = Path(tmp) / f"{name}.c"
            src_path.write_bytes(code.source)
            try:
                _build(src_path, target, cc, tmp)
            except (OSError, subprocess.SubprocessError) as exc:
                return fn, f"interpreted (compiling failed: {failure(exc)})"
        note = f"compiled to {target}"
    else:
        note = f"compiled (cached {target})"
    try:
        return ca.external(name, str(target)), note
    except RuntimeError as exc:  # a corrupt or foreign cache entry
        return fn, f"interpreted (loading {target} failed: {exc})"
