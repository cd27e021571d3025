"""Where the compiled loop finds LAPACK: the very library scipy's LAPACK wrappers call.

The numpy loop factors its banded matrices with ``scipy.linalg.lapack`` (dgbsv, dgbtrf,
dgbtrs, dpbtrf); the compiled loop (:mod:`.kernel`) must call the same routines of the
same library to take the same steps, bit for bit.  This module is the one place that
knows where that library is; the lookup, in order:

1. the OpenBLAS that scipy's wheels bundle: ``<site-packages>/scipy.libs/
   libscipy_openblas*.so`` (the library ``scipy/linalg/_flapack*.so`` is linked
   against), whose LAPACK symbols carry the prefix ``scipy_`` (``scipy_dgbtrf_``);
2. a system LAPACK (``ctypes.util.find_library``: ``openblas``, then ``lapack``) with
   the plain Fortran names (``dgbtrf_``), which a scipy built by a distribution links.

The routines are called with the Fortran calling convention and 32-bit integers (scipy's
LP64 build; an ILP64 library, e.g. numpy's ``libscipy_openblas64_``, is never chosen).
The test suite checks that the library found here is the one scipy has loaded.
"""
from __future__ import annotations

import ctypes
import ctypes.util
from pathlib import Path
from typing import NamedTuple

#: The routines the kernel calls.
ROUTINES = ("dgbsv", "dgbtrs", "dpbtrf", "dgbtrf")


def _scipy_bundle() -> list[tuple[Path, str]]:
    import scipy

    libs = Path(scipy.__file__).resolve().parent.parent / "scipy.libs"
    return [(path, "scipy_") for path in sorted(libs.glob("libscipy_openblas-*.so*"))]


def _system() -> list[tuple[str, str]]:
    found = (ctypes.util.find_library(name) for name in ("openblas", "lapack"))
    return [(path, "") for path in found if path]


class Routines(NamedTuple):
    addresses: dict  #: routine name -> function address
    path: str  #: the library they are in


def find() -> Routines:
    """The addresses of ROUTINES in the first library of the lookup that exports them
    all; raises OSError when none does."""
    tried = []
    for path, prefix in [*_scipy_bundle(), *_system()]:
        try:
            lib = ctypes.CDLL(str(path))
            found = {name: ctypes.cast(getattr(lib, f"{prefix}{name}_"), ctypes.c_void_p).value for name in ROUTINES}
        except (OSError, AttributeError) as exc:
            tried.append(f"{path}: {exc}")
            continue
        return Routines(found, str(path))
    raise OSError("no LAPACK with " + ", ".join(ROUTINES) + " found"
                  + (f" (tried {'; '.join(tried)})" if tried else " (no scipy.libs bundle, no system LAPACK)"))
