"""The obstacle rows of a map's distance field (:class:`~.field_rows.FieldRows`), compiled.

:class:`~.field_rows.FieldRows` evaluates the rows of a ``vi_planner.maps.DistanceField``
in numpy, ~1 ms per iteration at 99 stages, mostly interpreter overhead.  The C function
``vi_field_rows`` (``csrc/field_rows.c``, ``csrc/field_rows.h``) computes the same rows,
step for step: the field's B-spline with its clamping (``DistanceField.evaluate``), the
footprint placement, the reach term and the chain rule of ``FieldRows.__call__``, with
numpy's operations in numpy's order and no fused multiply-adds.  The one order that is
numpy's choice is einsum's over the 4 x 4 coefficient patch of the B-spline (summed here
row by row); on the tests' inputs the two agree bit for bit, and they are compared to
round-off.

The C side reads one :class:`FieldRowsData` struct (``FieldRowsData`` of the header,
defined by an X-macro field list); the library exports a table of its fields (name, kind,
offset by the C compiler), from which this module builds the ctypes structure and checks
every offset at load (:func:`.kernel.ctypes_struct`).  The compiled Newton loop links the
same source and calls ``vi_field_rows`` on :attr:`CompiledFieldRows.data`.

The library is built and cached like the kernel's (:func:`.compiled.compile_library`,
flags :data:`.kernel.CFLAGS`, ``-Werror`` when VI_PLANNER_REQUIRE_KERNEL=1, which also
turns a library that cannot be built into :class:`.kernel.KernelUnavailable`).
"""
from __future__ import annotations

import ctypes
import weakref

import numpy as np

from . import kernel
from .compiled import Unit, compile_library

SOURCES = ("field_rows.c",)
#: field_rows.h includes newton.h (the field table's types)
HEADERS = ("field_rows.h", "newton.h")
#: the fields of FieldRowsData that this module sets
FIELDS = {"coeffs", "coeff_rows", "coeff_cols", "ny", "nx", "x0", "y0", "resolution",
          "n", "ix", "iy", "iyaw", "count", "footprint", "eps"}

_I64, _PTR = ctypes.c_int64, ctypes.c_void_p


def sources() -> tuple[list[Unit], list[tuple[str, bytes]]]:
    """The C unit (with its flags) and headers of the field rows, read from the package."""
    flags = (*kernel.CFLAGS, "-Werror") if kernel.required() else kernel.CFLAGS
    units = [Unit(f, (kernel.SOURCE_DIR / f).read_bytes(), flags) for f in SOURCES]
    headers = [(f, (kernel.SOURCE_DIR / f).read_bytes()) for f in HEADERS]
    return units, headers


def struct_fields(lib) -> tuple[list[tuple[str, int, int]], int]:
    """The C library's description of FieldRowsData: [(name, kind, offset)], size."""
    fn = lib.vi_fieldrows_fields
    fn.restype = ctypes.POINTER(kernel._FieldRow)
    fn.argtypes = [ctypes.POINTER(_I64), ctypes.POINTER(_I64)]
    count, size = _I64(), _I64()
    rows = fn(ctypes.byref(count), ctypes.byref(size))
    if not rows:
        raise OSError("the field rows library does not describe FieldRowsData")
    return [(rows[i].name.decode(), rows[i].kind, rows[i].offset) for i in range(count.value)], size.value


class _Library:
    """The compiled field rows: the struct type and ``vi_field_rows``, or why there are none."""

    def __init__(self):
        self.rows = self.values = self.FieldRowsData = self.path = None
        try:
            units, headers = sources()
            path, note = compile_library("vi_field_rows", units, headers)
            if path is None:
                self.note = note
                return
            lib = ctypes.CDLL(str(path))
            self.FieldRowsData = kernel.ctypes_struct("FieldRowsData", *struct_fields(lib), FIELDS)
            fn = lib.vi_field_rows
            fn.restype = None
            fn.argtypes = [ctypes.POINTER(self.FieldRowsData), _I64, _PTR, _PTR, _PTR, _PTR, _PTR]
            values = lib.vi_field_values
            values.restype = None
            values.argtypes = [ctypes.POINTER(self.FieldRowsData), _I64, _PTR, _PTR]
            self.values = values
            self.rows, self.path, self.note = fn, path, note
        except (OSError, AttributeError, ValueError) as exc:
            self.rows = self.values = self.FieldRowsData = None
            self.note = f"loading the field rows library failed: {exc}"


_LIB: list[_Library] = []


def library() -> _Library:
    """The field rows library (built on first use, once per process).  Raises
    :class:`.kernel.KernelUnavailable` when VI_PLANNER_REQUIRE_KERNEL=1 and there is none."""
    if not _LIB:
        _LIB.append(_Library())
    lib = _LIB[0]
    if lib.rows is None and kernel.required():
        raise kernel.KernelUnavailable(f"{kernel.REQUIRE_ENV}=1, but the compiled field rows are unavailable: "
                                       f"{lib.note}")
    return lib


def _is_distance_field(field) -> bool:
    return all(hasattr(field, a) for a in ("coefficients", "lattice_origin", "resolution", "values"))


def why_not_compiled(fields) -> str:
    """Why the rows of ``fields`` have no compiled evaluation ("" when they have one)."""
    fields = list(fields)
    if len(fields) != 1:
        return f"{len(fields)} fields: the compiled rows evaluate exactly one"
    if not _is_distance_field(fields[0]):
        return (f"the field ({type(fields[0]).__name__}) is no B-spline distance field "
                f"(coefficients, lattice_origin, resolution, values)")
    ny, nx = np.shape(fields[0].values)
    if ny < 2 or nx < 2:
        return f"the field's lattice ({ny} x {nx}) has fewer than 2 points along an axis"
    lib = library()
    return "" if lib.rows is not None else lib.note


class CompiledFieldRows:
    """The rows of one distance field, one per footprint circle: :class:`.field_rows.FieldRows`
    evaluated by ``vi_field_rows``.  :attr:`data` is the C struct (for a C caller); every
    array it points at is kept alive by this object."""

    def __init__(self, system, field, footprint: np.ndarray, eps: float):
        lib = library()
        if lib.rows is None:
            raise OSError(f"the compiled field rows are unavailable: {lib.note}")
        pose = system.pose_coordinates
        self.n = int(system.n)
        self.fields = [field]
        self.footprint = np.ascontiguousarray(np.asarray(footprint, dtype=np.float64).reshape(-1, 3))
        self.eps = float(eps)
        self.labels = [f"obstacle field 0 footprint {j}" for j in range(len(self.footprint))]
        self.count = len(self.labels)
        self.coefficients = np.ascontiguousarray(field.coefficients, dtype=np.float64)
        ny, nx = np.shape(field.values)
        if self.coefficients.shape != (ny + 2, nx + 2):
            raise ValueError(f"field coefficients {self.coefficients.shape}: expected (ny + 2, nx + 2) = "
                             f"({ny + 2}, {nx + 2}) for the lattice {ny} x {nx}")
        x0, y0 = field.lattice_origin
        self.ix, self.iy, self.iyaw = pose["x"], pose["y"], pose.get("yaw")
        iyaw = self.iyaw
        self._rows, self._values = lib.rows, lib.values
        self.data = lib.FieldRowsData(
            coeffs=self.coefficients.ctypes.data, coeff_rows=ny + 2, coeff_cols=nx + 2, ny=ny, nx=nx,
            x0=float(x0), y0=float(y0), resolution=float(field.resolution),
            n=self.n, ix=pose["x"], iy=pose["y"], iyaw=-1 if iyaw is None else iyaw,
            count=self.count, footprint=self.footprint.ctypes.data, eps=self.eps)

    def evaluate(self, points) -> np.ndarray:
        """The field's value (m) at points (n, 2), as ``DistanceField.evaluate(points)``."""
        P = np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=np.float64)))
        if P.ndim != 2 or P.shape[1] != 2:
            raise ValueError(f"points need shape (n, 2), got {P.shape}")
        d = np.empty(len(P))
        self._values(ctypes.byref(self.data), len(P), P.ctypes.data, d.ctypes.data)
        if np.isnan(d).any():
            raise ValueError("points must be finite (x, y) in metres")
        return d

    @property
    def function(self) -> int:
        """The address of ``vi_field_rows`` (the ``field_rows`` a C caller calls on
        :attr:`data`)."""
        return ctypes.cast(self._rows, _PTR).value

    def __call__(self, zst: np.ndarray, mult: np.ndarray):
        """(g (S, R), J (S, R, 3n), Hessian of mult . g (S, 3n, 3n)) at the stage inputs."""
        zst = np.ascontiguousarray(zst, dtype=np.float64)
        mult = np.ascontiguousarray(mult, dtype=np.float64)
        S, n3, R = len(zst), 3 * self.n, self.count
        if zst.shape != (S, n3) or mult.shape != (S, R):  # (C would run out of bounds)
            raise ValueError(f"stage inputs {zst.shape} and multipliers {mult.shape}: expected "
                             f"({S}, {n3}) and ({S}, {R})")
        g, J, H = np.empty((S, R)), np.empty((S, R, n3)), np.empty((S, n3, n3))
        self._rows(ctypes.byref(self.data), S, zst.ctypes.data, mult.ctypes.data, g.ctypes.data, J.ctypes.data,
                   H.ctypes.data)
        if np.isnan(g).any():  # a footprint centre that is not finite (as DistanceField.evaluate says)
            raise ValueError("points must be finite (x, y) in metres")
        return g, J, H


def compiled_field_rows(system, fields, footprint: np.ndarray, eps: float) -> CompiledFieldRows | None:
    """The compiled rows of ``fields`` when there is exactly one field, a B-spline
    distance field, and the library builds; else None (:func:`why_not_compiled` says why)."""
    if why_not_compiled(fields):
        return None
    return CompiledFieldRows(system, list(fields)[0], footprint, eps)


_VALUES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def field_values(field):
    """An object whose ``evaluate(points)`` is ``field.evaluate(points)`` (the value),
    compiled: one per field object, kept while the field lives; ``field`` itself when
    it cannot be compiled."""
    try:
        found = _VALUES.get(field)
    except TypeError:  # (not weakly referenceable)
        return field
    if found is None:
        if why_not_compiled([field]):
            return field
        found = _VALUES[field] = CompiledFieldRows(_PointSystem, field, np.zeros((0, 3)), 0.0)
    return found


class _PointSystem:
    """The coordinates of a point in the plane (the field's value needs no system)."""
    n = 2
    pose_coordinates = {"x": 0, "y": 1}
