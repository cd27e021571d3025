"""Command-line parsing shared by ``vi-planner plan``, ``vi-planner replay`` and the client.

:class:`ArgumentParser` is argparse's, with four rules of the project's tools:

- no abbreviations (``allow_abbrev=False``): ``--bound`` is never taken for ``--boundary``;
- an error is one line on stderr and exit code 2 (argparse's usage block is left to
  ``--help``);
- an option that takes one value accepts a value that starts with ``-`` and a digit,
  ``.``, ``inf`` or ``nan`` (``--goal -1,0,0``, ``--horizon -1e3``): argparse alone takes
  such a word for an option unless it is a plain negative number.  No option of these
  tools starts with ``-`` and a digit, so the word can only be the value;
- with ``refuse_repeated=True`` (``vi-planner plan``), an option that keeps one value
  (not a repeatable one) given twice is an error: ``--goal 1,0,0 --goal 2,0,0`` would
  otherwise plan to the last one without a word.  (Wrappers such as scripts/demo.sh
  rely on a later value replacing an earlier default, so it is not the default.)

:func:`writing_stdout` runs a command so that an output it cannot write (a full disk, a
closed pipe) is one line on stderr and exit code 2, as any other error.

Only argparse's public interface is used: the value is joined to its option as
``--goal=-1,0,0`` before parsing, the form argparse documents for such values.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import sys
from typing import Callable

#: A word that is a value even though it starts with "-": a number, or a list of numbers.
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser without abbreviations, with one-line errors and
    negative option values (see the module docstring)."""

    def __init__(self, *args, refuse_repeated: bool = False, **kwargs):
        self._one_value_options: set[str] = set()  # (before argparse adds --help)
        self._refuse_repeated = refuse_repeated
        self._single_options: dict[str, str] = {}  # option string -> its first spelling
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        action = super().add_argument(*args, **kwargs)
        if action.option_strings and action.nargs is None and kwargs.get("action", "store") in ("store", "append"):
            self._one_value_options.update(action.option_strings)
        if action.option_strings and kwargs.get("action", "store") == "store":
            self._single_options.update({o: action.option_strings[0] for o in action.option_strings})
        return action

    def parse_known_args(self, args=None, namespace=None):
        args = sys.argv[1:] if args is None else list(args)
        args = self._join_negative_values(args)
        if self._refuse_repeated:
            self._refuse_repeated_options(args)
        return super().parse_known_args(args, namespace)

    def _refuse_repeated_options(self, args: list[str]) -> None:
        seen: set[str] = set()
        for word in args:
            if word == "--":
                break
            option = self._single_options.get(word.split("=", 1)[0] if word.startswith("--") else word)
            if option in seen:
                self.error(f"argument {option}: given more than once; give it once")
            if option is not None:
                seen.add(option)

    def _join_negative_values(self, args: list[str]) -> list[str]:
        out: list[str] = []
        i = 0
        while i < len(args):
            word = args[i]
            if word == "--":
                out += args[i:]
                break
            if (word in self._one_value_options and i + 1 < len(args)
                    and _NEGATIVE_VALUE.match(args[i + 1])):
                out.append(f"{word}={args[i + 1]}")
                i += 2
                continue
            out.append(word)
            i += 1
        return out

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def finite_float(text: str) -> float:
    """An argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value



class _Output:
    """sys.stdout, remembering whether a write to it failed (then the OSError is about
    the output, not about something else the command did)."""

    def __init__(self, stream):
        self._stream, self.failed = stream, False

    def write(self, text):
        try:
            return self._stream.write(text)
        except OSError:
            self.failed = True
            raise

    def flush(self):
        try:
            self._stream.flush()
        except OSError:
            self.failed = True
            raise

    def __getattr__(self, name):
        return getattr(self._stream, name)


def writing_stdout(prog: str, run: Callable[[], int]) -> int:
    """``run()``'s exit code; when writing standard output fails (a full disk, a closed
    pipe), one line on stderr and exit code 2 instead of a traceback."""
    stdout = sys.stdout
    out = sys.stdout = _Output(stdout)
    try:
        code = run()
        out.flush()  # (a full disk shows here at the latest)
        return code
    except OSError as exc:
        if not out.failed:
            raise
        # Nothing more goes there, also not the interpreter's flush at exit.
        os.dup2(os.open(os.devnull, os.O_WRONLY), stdout.fileno())
        print(f"{prog}: cannot write to standard output: {exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        sys.stdout = stdout
