"""Grey-level images for map files: a PGM reader (P5 binary and P2 ASCII, no
dependencies) and other formats through Pillow when it is installed."""
from __future__ import annotations

import os

import numpy as np

from .errors import MapError

_WHITESPACE = b" \t\r\n\v\f"


def _header_tokens(raw: bytes, count: int, source: str) -> tuple[list[int], int]:
    """The first ``count`` integers after the magic number, skipping ``#`` comments.

    Returns them and the offset just past the single whitespace byte that ends the last
    one (where P5 pixel data begins)."""
    pos, tokens = 2, []
    n = len(raw)
    while len(tokens) < count:
        while pos < n and (raw[pos] in _WHITESPACE or raw[pos] == ord("#")):
            if raw[pos] == ord("#"):
                while pos < n and raw[pos] not in b"\r\n":
                    pos += 1
            else:
                pos += 1
        start = pos
        while pos < n and raw[pos] not in _WHITESPACE and raw[pos] != ord("#"):
            pos += 1
        if start == pos:
            raise MapError(source, "image", "PGM header ends before width, height and maxval")
        word = raw[start:pos]
        if not word.isdigit():
            raise MapError(source, "image", f"PGM header field {word!r} is not an integer")
        tokens.append(int(word))
    return tokens, pos + 1


def read_pgm(path: str) -> np.ndarray:
    """A PGM file (P5 or P2, maxval up to 65535) as 8-bit grey levels, row 0 = top.

    Grey levels with a maxval other than 255 are scaled to 0..255 and rounded, as an
    8-bit image library does."""
    with open(path, "rb") as f:
        raw = f.read()
    magic = raw[:2]
    if magic not in (b"P5", b"P2"):
        raise MapError(path, "image", f"not a PGM file (magic {magic!r}, expected P5 or P2)")
    (width, height, maxval), offset = _header_tokens(raw, 3, path)
    if width <= 0 or height <= 0:
        raise MapError(path, "image", f"PGM size {width}x{height} is empty")
    if not 0 < maxval < 65536:
        raise MapError(path, "image", f"PGM maxval {maxval} is outside 1..65535")
    count = width * height
    if magic == b"P5":
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        need = count * dtype.itemsize
        if len(raw) - offset < need:
            raise MapError(path, "image", f"PGM data holds {len(raw) - offset} bytes, "
                           f"{width}x{height} pixels need {need}")
        values = np.frombuffer(raw, dtype=dtype, count=count, offset=offset).astype(np.int64)
    else:
        words = raw[offset - 1:].split()
        if len(words) < count:
            raise MapError(path, "image", f"P2 data holds {len(words)} values, "
                           f"{width}x{height} pixels need {count}")
        try:
            values = np.array([int(w) for w in words[:count]], dtype=np.int64)
        except ValueError as exc:
            raise MapError(path, "image", f"P2 data is not all integers ({exc})") from None
    if values.max(initial=0) > maxval:
        raise MapError(path, "image", f"a PGM pixel exceeds maxval {maxval}")
    if values.min(initial=0) < 0:
        raise MapError(path, "image", "a P2 pixel is negative; grey levels are 0..maxval")
    if maxval != 255:
        values = (values * 255 + maxval // 2) // maxval
    return values.astype(np.uint8).reshape(height, width)


def read_image(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    """The grey levels (uint8, row 0 = top) and the alpha channel (or None) of a map image.

    PGM is read without dependencies; other formats (PNG, BMP, ...) need Pillow. Colour
    images become grey by Pillow's ITU-R 601-2 luma."""
    if not os.path.isfile(path):
        raise MapError(path, "image", "file not found")
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic in (b"P5", b"P2"):
        return read_pgm(path), None
    try:
        from PIL import Image
    except ImportError:
        raise MapError(path, "image", "only PGM (P5/P2) images are read without Pillow; "
                       "install Pillow to read this format") from None
    try:
        with Image.open(path) as img:
            img.load()
            has_alpha = img.mode in ("LA", "RGBA", "PA") or "transparency" in img.info
            if img.mode in ("I;16", "I;16B", "I;16L", "I"):
                arr = np.asarray(img, dtype=np.int64)
                top = 65535 if img.mode.startswith("I;16") else max(int(arr.max(initial=0)), 1)
                return ((arr * 255 + top // 2) // top).clip(0, 255).astype(np.uint8), None
            if has_alpha:
                la = np.asarray(img.convert("RGBA").convert("LA"))
                return la[..., 0].copy(), la[..., 1].copy()
            return np.asarray(img.convert("L")).copy(), None
    except MapError:
        raise
    except Exception as exc:  # Pillow raises many types for unreadable files
        raise MapError(path, "image", f"cannot read the image ({exc})") from None
