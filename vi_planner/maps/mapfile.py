"""map_server map files: a YAML description plus an image (PGM, or PNG etc. with Pillow).

The rules are those of nav2_map_server's map_io (ROS 2 Jazzy):

- ``image`` (required): the image file, relative to the YAML file's folder unless absolute;
- ``resolution`` (required): metres per pixel;
- ``origin`` (required): [x, y, yaw] of the lower-left pixel's lower-left corner; only
  yaw = 0 is supported here;
- ``negate`` (required): 0/1 or false/true;
- ``occupied_thresh``, ``free_thresh`` (required): thresholds on the occupancy p;
- ``mode`` (optional): ``trinary`` (default), ``scale`` or ``raw``.

For a grey level v (0..255), p = 1 - v/255, or v/255 with ``negate`` (in float32, as
map_io computes it). ``trinary``: p >= occupied_thresh gives 100, p <= free_thresh gives
0 (checked last, so it wins), anything else -1. ``scale``: as trinary, but a p strictly
between the thresholds gives round(100 (p - free_thresh) / (occupied_thresh -
free_thresh)). In both, a pixel with alpha < 255 is unknown. ``raw``: the grey level
itself when it is 0..100, otherwise -1. The image's first row is the map's top row.
"""
from __future__ import annotations

import functools
import math
import os
import re
from typing import Callable

import numpy as np

from .errors import MapError
from .grid import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from .image import image_size, read_image
from .memory import available_memory, too_large

MODES = ("trinary", "scale", "raw")


#: The words yaml-cpp's ``as<bool>`` reads (map_server reads ``negate`` as an integer,
#: then as a boolean).
_BOOL_WORDS = {w: value for value, words in ((True, ("y", "yes", "true", "on")),
                                             (False, ("n", "no", "false", "off")))
               for word in words for w in (word, word.upper(), word.capitalize())}


#: A number as yaml-cpp's ``as<double>`` reads a scalar's text (a C++ stream in the classic
#: locale, the whole text consumed): decimal digits, one point, an exponent, trailing
#: white space; no hexadecimal, underscores, sexagesimal or leading space.  So ``010`` is
#: 10 (PyYAML's YAML 1.1 reads the octal 8), and ``0x10``, ``1_000`` and ``1:30`` are no
#: numbers (PyYAML's 16, 1000 and 90).
_CPP_DOUBLE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?[ \t\n\v\f\r]*\Z")
#: yaml-cpp's own spellings of infinity and NaN, read after the stream failed.
_CPP_SPECIAL = {**{w: math.inf for w in (".inf", ".Inf", ".INF", "+.inf", "+.Inf", "+.INF")},
                **{w: -math.inf for w in ("-.inf", "-.Inf", "-.INF")},
                **{w: math.nan for w in (".nan", ".NaN", ".NAN")}}
#: An integer as yaml-cpp's ``as<int>`` reads it: the base from the prefix (0x
#: hexadecimal, 0 octal), within a C++ int.
_CPP_INT = re.compile(r"([+-]?)(?:0[xX]([0-9a-fA-F]+)|(0[0-7]*)|([1-9][0-9]*))[ \t\n\v\f\r]*\Z")


def _cpp_double(text: str) -> float | None:
    """A scalar's text as yaml-cpp's ``as<double>`` reads it, or None where it fails."""
    if _CPP_DOUBLE.match(text):
        return float(text)
    return _CPP_SPECIAL.get(text)


def _cpp_int(text: str) -> int | None:
    """A scalar's text as yaml-cpp's ``as<int>`` reads it, or None where it fails."""
    m = _CPP_INT.match(text)
    if m is None:
        return None
    sign, hexa, octal, decimal = m.groups()
    value = int(hexa, 16) if hexa is not None else int(octal, 8) if octal is not None else int(decimal)
    value = -value if sign == "-" else value
    return value if -2**31 <= value < 2**31 else None


def _as_float(v, text: str | None = None) -> float | None:
    """A YAML scalar as map_server's yaml-cpp ``as<double>`` reads it, or None.

    yaml-cpp reads the scalar's text whatever its YAML type: with the ``text`` written in
    the file, that text (:func:`_cpp_double`; ``5e-2`` and ``1e+03``, strings to PyYAML,
    whose YAML 1.1 floats need a dot and a signed exponent, are numbers, and map_saver
    writes such numbers).  Without it (a value PyYAML merged in with ``<<``), the value
    as PyYAML constructed it."""
    if text is not None:
        return _cpp_double(text)
    if isinstance(v, bool):
        return None
    if isinstance(v, (int, float)):
        try:
            return float(v)
        except OverflowError:  # (an integer beyond the doubles: not finite)
            return math.inf if v > 0 else -math.inf
    if isinstance(v, str):
        try:
            return float(v.strip())
        except ValueError:
            return None
    return None


@functools.lru_cache(maxsize=1)
def _text_loader():
    """PyYAML's safe loader without its timestamp resolver: map_server's yaml-cpp reads
    every scalar as text, so a date-like value of a key it ignores (``stamp: 2001-02-30``)
    is no error there, while PyYAML would construct (and fail on) a date."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    Loader.yaml_implicit_resolvers = {
        first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:timestamp"]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
    return Loader


#: Byte order marks yaml-cpp reads (UTF-32 before UTF-16: FF FE 00 00 starts both).
_BOMS = ((b"\x00\x00\xfe\xff", "utf-32-be"), (b"\xff\xfe\x00\x00", "utf-32-le"), (b"\xfe\xff", "utf-16-be"),
         (b"\xff\xfe", "utf-16-le"), (b"\xef\xbb\xbf", "utf-8"))
#: A byte that is no UTF-8 (yaml-cpp passes it through) is read as U+F780 + (byte - 0x80),
#: a private-use character PyYAML accepts, and given back as that byte in the image's
#: file name (:func:`_file_name`).
_RAW_BYTE = 0xF700


#: The most a map YAML file is read of (map_server's are a few hundred bytes).
YAML_BYTES = 16 * 2**20


def _read_text(path: str) -> tuple[str, bool]:
    """The text of a YAML file as yaml-cpp reads it: UTF-8, or UTF-16/32 with a byte order
    mark; bytes that are no UTF-8 pass through (a Latin-1 comment or file name), as
    private-use characters.  Also whether any did."""
    if os.path.exists(path) and not os.path.isfile(path):  # (a FIFO or a device would block or never end)
        raise MapError(path, "map_yaml", "is not a regular file; give the map's YAML file")
    with open(path, "rb") as f:
        raw = f.read(YAML_BYTES + 1)
    if len(raw) > YAML_BYTES:
        raise MapError(path, "map_yaml", f"is larger than {YAML_BYTES // 2**20} MiB, which no map YAML file is; give "
                       "the map's YAML file, whose image key names the image")
    for bom, codec in _BOMS:
        if raw.startswith(bom):
            try:
                return raw[len(bom):].decode(codec), False
            except UnicodeDecodeError:
                break
    try:
        return raw.decode("utf-8"), False
    except UnicodeDecodeError:
        text = raw.decode("utf-8", errors="surrogateescape")
        return text.translate({0xDC00 + b: _RAW_BYTE + b for b in range(0x80, 0x100)}), True


def _file_name(text: str) -> str:
    """A file name read by :func:`_read_text`: its passed-through bytes as the bytes they
    were (surrogate escapes, which os functions encode back to them)."""
    return text.translate({_RAW_BYTE + b: 0xDC00 + b for b in range(0x80, 0x100)})


#: The keys map_server reads.
MAP_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode")


def _scalar_texts(text: str, path: str = "") -> dict:
    """The top-level scalars of a map YAML file as the text they are written in (yaml-cpp
    reads ``image: 2020`` as the file name "2020" and ``mode: off`` as "off", where PyYAML
    constructs an int and a bool), and a sequence of scalars (``origin``) as the list of
    their texts (None for an item that is no scalar).

    A key of map_server's given twice is a MapError: Jazzy's yaml-cpp (0.8) reads the
    first, later ones refuse the file, and PyYAML keeps the last."""
    import yaml

    node = yaml.compose(text, Loader=_text_loader())
    if not isinstance(node, yaml.MappingNode):
        return {}
    texts, lines = {}, {}
    for k, v in node.value:
        if not isinstance(k, yaml.ScalarNode):
            continue
        if k.value in MAP_KEYS and k.value in lines:
            raise MapError(path, k.value, f"is given twice (lines {lines[k.value]} and {k.start_mark.line + 1}); "
                           "map_server's yaml-cpp reads the first one (newer releases refuse the file): keep one")
        lines[k.value] = k.start_mark.line + 1
        if isinstance(v, yaml.ScalarNode):
            texts[k.value] = v.value
        elif isinstance(v, yaml.SequenceNode):
            texts[k.value] = [item.value if isinstance(item, yaml.ScalarNode) else None for item in v.value]
        else:
            texts[k.value] = None  # (a mapping: no text; but the key is in the file itself)
    return texts


def _number(path, doc, texts, key):
    if key not in doc:
        raise MapError(path, key, "is missing (map_server requires it)")
    text = texts.get(key)
    text = text if isinstance(text, str) else None
    v = _as_float(doc[key], text)
    shown = doc[key] if text is None else text
    if v is None:
        raise MapError(path, key, f"{shown!r} is not a number as map_server reads it (a decimal such as 0.05 or 5e-2)")
    if not math.isfinite(v):
        raise MapError(path, key, f"{shown!r} is not finite")
    return v


def read_map_yaml(path: str) -> dict:
    """The checked fields of a map YAML file: ``image`` (resolved path), ``resolution``,
    ``origin`` (x, y), ``negate`` (bool), ``occupied_thresh``, ``free_thresh``, ``mode``."""
    import yaml

    path = os.path.expanduser(str(path))
    try:
        text, raw_bytes = _read_text(path)
        doc = yaml.load(text, Loader=_text_loader())  # (a SafeLoader)
    except MapError:
        raise
    except OSError as exc:
        raise MapError(path, "map_yaml", f"cannot read the file ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        if "\x00" in text or raw_bytes:  # (binary: an image given as the map file?)
            raise MapError(path, "map_yaml", "is not a UTF-8 text file (an image?); give the map's YAML file, "
                           "whose image key names the image") from None
        raise MapError(path, "map_yaml", f"is not valid YAML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise MapError(path, "map_yaml", "is not valid YAML for map_server (nested too deeply to read)") from None
    except (ValueError, TypeError, OverflowError) as exc:  # a tagged value PyYAML cannot construct (!!float abc)
        raise MapError(path, "map_yaml", f"is not valid YAML ({type(exc).__name__}: {str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise MapError(path, "map_yaml", "needs a mapping of map_server keys (image, resolution, ...)")

    texts = _scalar_texts(text, path)
    for key in MAP_KEYS:
        if key in doc and key not in texts:
            raise MapError(path, key, "is given only through a YAML merge key (<<), which map_server's yaml-cpp "
                           "does not read; write the key in the file itself")
    image = doc.get("image")
    if image is None:
        raise MapError(path, "image", "is missing (map_server requires it)")
    if isinstance(image, (bool, int, float)):  # (a number or a word PyYAML reads as one: the text)
        image = texts.get("image", image)
    if not isinstance(image, str) or not image:
        raise MapError(path, "image", f"{image!r} is not a file name")
    if raw_bytes:
        image = _file_name(image)
    if not os.path.isabs(image):
        image = os.path.join(os.path.dirname(path) or ".", image)

    resolution = _number(path, doc, texts, "resolution")
    if resolution <= 0:
        raise MapError(path, "resolution", f"{resolution} m/pixel is not positive")

    origin = doc.get("origin")
    if origin is None:
        raise MapError(path, "origin", "is missing (map_server requires it)")
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise MapError(path, "origin", f"{origin!r} needs 3 numbers [x, y, yaw]")
    items = texts.get("origin")
    items = items if isinstance(items, list) and len(items) == len(origin) else [None] * len(origin)
    numbers = [_as_float(v, text) for v, text in zip(origin, items)]
    if any(v is None or not math.isfinite(v) for v in numbers):
        shown = "[" + ", ".join(text if text is not None else repr(v) for v, text in zip(origin, items)) + "]"
        raise MapError(path, "origin", f"{shown} needs 3 finite numbers [x, y, yaw] as map_server reads them "
                       "(decimals such as -10.0 or 5e-2)")
    origin = numbers
    if abs(math.remainder(origin[2], 2.0 * math.pi)) > 1e-12:  # (a whole turn, 2 pi, is axis-aligned too)
        raise MapError(path, "origin", f"yaw {origin[2]} rad is not supported; only "
                       "axis-aligned maps (yaw 0) are: rotate the image and set yaw to 0")

    if "negate" not in doc:
        raise MapError(path, "negate", "is missing (map_server requires it)")
    negate = doc["negate"]
    text = texts.get("negate")
    if isinstance(text, str) or isinstance(negate, str):  # (yaml-cpp reads the text as an integer, then a boolean)
        word = text if isinstance(text, str) else negate.strip()
        number = _cpp_int(word)
        negate = number if number is not None else _BOOL_WORDS.get(word, word)
    if not isinstance(negate, (bool, int)):
        raise MapError(path, "negate", f"{negate!r} is neither an integer nor a boolean")

    occ_t = _number(path, doc, texts, "occupied_thresh")
    free_t = _number(path, doc, texts, "free_thresh")
    for key, v in (("occupied_thresh", occ_t), ("free_thresh", free_t)):
        if not 0.0 <= v <= 1.0:
            raise MapError(path, key, f"{v} is outside 0..1")
    if free_t > occ_t:
        raise MapError(path, "free_thresh", f"{free_t} is above occupied_thresh {occ_t}")

    mode = doc.get("mode", "trinary")
    if isinstance(mode, (bool, int, float)):
        mode = texts.get("mode", mode)
    if isinstance(mode, str):
        mode = mode.lower()  # (map_server lower-cases it: "Trinary" is trinary)
    if mode not in MODES:
        raise MapError(path, "mode", f"{mode!r} is not one of {', '.join(MODES)}")
    return {"image": image, "resolution": resolution, "origin": (float(origin[0]), float(origin[1])),
            "negate": bool(negate), "occupied_thresh": occ_t, "free_thresh": free_t, "mode": mode}


def occupancy_from_image(gray: np.ndarray, alpha: np.ndarray | None, *, mode: str = "trinary",
                         negate: bool = False, occupied_thresh: float = 0.65,
                         free_thresh: float = 0.25) -> np.ndarray:
    """map_server's pixel rule: grey levels (uint8, row 0 = top) to occupancy values
    (int8, row 0 = top; the caller flips)."""
    gray = np.asarray(gray, dtype=np.uint8)
    if mode == "raw":
        return np.where(gray <= OCCUPIED, gray.astype(np.int16), UNKNOWN).astype(np.int8)
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {MODES}")
    p = gray.astype(np.float32) / np.float32(255.0)
    if not negate:
        p = np.float32(1.0) - p
    occ_t, free_t = np.float32(occupied_thresh), np.float32(free_thresh)
    out = np.full(gray.shape, UNKNOWN, dtype=np.int8)
    out[p >= occ_t] = OCCUPIED
    out[p <= free_t] = FREE
    if mode == "scale":
        between = (p > free_t) & (p < occ_t)
        if between.any():
            # Eigen converts each double operand to float: the span is the double
            # difference rounded once, not the difference of the rounded thresholds.
            span = np.float32(occupied_thresh - free_thresh)
            scaled = (p[between] - free_t) / span * np.float32(100.0)
            # Eigen's round() is std::round, half away from zero: floor(x + 0.5) in
            # float64 (exact for a float32 x), not in float32 (which rounds 0.49999997 up)
            out[between] = np.floor(scaled.astype(np.float64) + 0.5).astype(np.int8)
    if alpha is not None:
        out[np.asarray(alpha) < 255] = UNKNOWN
    return out


def load_map(yaml_path: str, frame_id: str = "map",
             available: Callable[[], int | None] = available_memory) -> OccupancyGrid:
    """Load a map_server map (YAML + image) as an :class:`OccupancyGrid` in ``frame_id``.
    An image too large to read and prepare in the memory ``available()`` (bytes, None:
    not checked) is a :class:`MapError` before its pixels are read."""
    meta = read_map_yaml(yaml_path)
    width, height = image_size(meta["image"])
    why = too_large(width, height, available())
    if why is not None:
        raise MapError(meta["image"], "image", f"{why}; use a smaller map or a coarser resolution")
    gray, alpha = read_image(meta["image"])
    cells = occupancy_from_image(gray, alpha, mode=meta["mode"], negate=meta["negate"],
                                 occupied_thresh=meta["occupied_thresh"],
                                 free_thresh=meta["free_thresh"])
    try:
        return OccupancyGrid(cells[::-1], meta["resolution"], meta["origin"], frame_id)
    except MapError as exc:  # (the grid's own rules: an origin too far for its cells, ...; name the file)
        raise MapError(yaml_path, exc.field, exc.reason) from None
