"""Grey-level images for map files, as nav2_map_server's GraphicsMagick (16-bit quantum)
reads them: a PGM reader (P5 binary and P2 ASCII, no dependencies) and other formats
through Pillow when it is installed.

map_server converts the image to grey with GraphicsMagick (``type(GrayscaleType)``, then
the ``"I"`` channel as 8 bits) and reads the alpha channel (``"A"``) of the original. With
16-bit quanta that is: an 8-bit sample s is the quantum 257 s; a colour pixel's grey
quantum is floor(0.299 R + 0.587 G + 0.114 B + 0.5), summed in float32 (Rec. 601 luma,
not the channel mean); a quantum q becomes the 8-bit level q // 257 (truncated, so a
16-bit grey level v gives v // 257, not a rounded v / 257)."""
from __future__ import annotations

import contextlib
import math
import os
import re
import warnings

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
            raise MapError(source, "image", f"PGM header field {word.decode('latin-1')!r} is not an integer")
        tokens.append(int(word))
    return tokens, pos + 1


def read_pgm(path: str) -> np.ndarray:
    """A PGM file (P5 or P2, maxval up to 65535) as 8-bit grey levels, row 0 = top, as
    map_server's GraphicsMagick reads it (:func:`pgm_quanta`, then // 257)."""
    with open(path, "rb") as f:
        raw = f.read(PGM_HEADER_BYTES)
        magic = raw[:2]
        if magic not in (b"P5", b"P2"):
            raise MapError(path, "image", f"not a PGM file (magic {magic!r}, expected P5 or P2)")
        raw, (width, height, maxval), offset = _pgm_header(f, raw, path)
        if magic == b"P5" and 0 < maxval < 65536 and width > 0 and height > 0:
            # (the samples only: what follows them, however long, is not read)
            raw += f.read(max(0, offset + width * height * (2 if maxval > 255 else 1) - len(raw)))
        else:
            raw += f.read()
    if width <= 0 or height <= 0:
        raise MapError(path, "image", f"PGM size {width}x{height} is empty")
    if not 0 < maxval < 65536:
        raise MapError(path, "image", f"PGM maxval {maxval} is outside 1..65535")
    count = width * height
    if magic == b"P5" and maxval == 1:
        raise MapError(path, "image", "a P5 PGM with maxval 1 is read by map_server's "
                       "GraphicsMagick as packed bits, not bytes; save it with maxval 255")
    if magic == b"P5":
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        _check_p5_size(path, len(raw), offset, width, height, maxval)
        values = np.frombuffer(raw, dtype=dtype, count=count, offset=offset).astype(np.int64)
    else:
        # GraphicsMagick reads each P2 value skipping what precedes its digits, and a "#"
        # met there starts a comment to the end of the line (a "#" right after a value's
        # digits only ends that value, as after maxval).
        body = raw[offset:] if raw[offset - 1:offset] == b"#" else raw[offset - 1:]
        if b"#" in body:
            body = _P2_COMMENT.sub(b" ", body).replace(b"#", b" ")
        words = body.split()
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
    quanta = pgm_quanta(values, maxval, binary=magic == b"P5")
    return (quanta // 257).astype(np.uint8).reshape(height, width)


#: A comment in P2 data: a "#" not right after a digit, to the end of its line (a "#"
#: right after a digit only ends the value, as a space would).
_P2_COMMENT = re.compile(rb"(?<![0-9])#[^\r\n]*")


def _check_p5_size(path: str, size: int, offset: int, width: int, height: int, maxval: int) -> None:
    """A MapError unless a P5 file of ``size`` bytes, whose pixels start at ``offset``,
    holds the width x height samples its header announces."""
    need = width * height * (2 if maxval > 255 else 1)
    if size - offset < need:
        raise MapError(path, "image", f"PGM data holds {max(size - offset, 0)} bytes, {width}x{height} pixels "
                       f"need {need}: the file is truncated or its header's size is wrong")


def pgm_quanta(values: np.ndarray, maxval: int, binary: bool) -> np.ndarray:
    """GraphicsMagick's 16-bit quanta for the PGM levels ``values`` (all the image's
    pixels) with this maxval, as its coders/pnm.c reads them.

    An image with at least maxval pixels is read through a grey colormap of maxval + 1
    entries, v * (65535 // maxval) (an integer division: with maxval 100 white is 65500,
    level 254); a smaller one scales directly: round(65535 v / maxval) for P2, the sample
    itself (257 v for 8-bit samples) for P5. P5 then rescales a maxval other than 255 or
    65535 once more, by 65535 / round(65535 maxval / 255) (8-bit samples) or
    65535 / maxval (16-bit), rounding and clamping to 65535 (so through the colormap,
    with maxval 15, every level above 0 is white)."""
    values = np.asarray(values, dtype=np.int64)
    if maxval <= values.size:
        quanta = values * (65535 // maxval)
    elif binary:
        quanta = values * 257 if maxval <= 255 else values
    else:
        return np.floor(65535.0 * values / maxval + 0.5).astype(np.int64)
    if binary:
        sample_max = math.floor(65535.0 * maxval / (255 if maxval <= 255 else 65535) + 0.5)
        if sample_max != 65535:
            scaled = (65535.0 / sample_max) * quanta
            quanta = np.where(scaled > 65535.0, 65535.0, np.floor(scaled + 0.5)).astype(np.int64)
    return quanta


#: Rec. 601 luma of each 8-bit level as GraphicsMagick's GRAY transform tabulates it:
#: float32 weight x float32 16-bit quantum (257 s).
_LUMA_TABLES = tuple(np.float32(w) * (np.arange(256, dtype=np.float32) * np.float32(257))
                     for w in ("0.299", "0.587", "0.114"))

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def magick_gray(rgb: np.ndarray) -> np.ndarray:
    """8-bit grey levels of 8-bit RGB pixels (``[..., 3]``) as map_server gets them.

    The three table entries are summed in float32, rounded to the 16-bit quantum
    (floor(x + 0.5), clamped to 0..65535) and truncated to 8 bits (// 257). A grey
    pixel (R = G = B) keeps its level."""
    rgb = np.asarray(rgb, dtype=np.uint8)
    red, green, blue = (table[rgb[..., i]] for i, table in enumerate(_LUMA_TABLES))
    total = (red + green) + blue
    quantum = np.floor(np.clip(total.astype(np.float64), 0.0, 65535.0) + 0.5)
    quantum = np.minimum(quantum, 65535.0).astype(np.int64)
    return (quantum // 257).astype(np.uint8)


def _png_header(path: str) -> tuple[int, int, bytes | None] | None:
    """A PNG file's bit depth, colour type and tRNS chunk (or None) from the chunks before
    its image data, or None if the file is not a PNG."""
    with open(path, "rb") as f:
        head = f.read(26)
        if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
            return None
        depth, colour, trns = head[24], head[25], None
        f.seek(33)  # past IHDR's data and CRC
        while True:
            chunk = f.read(8)
            if len(chunk) < 8 or chunk[4:8] in (b"IDAT", b"IEND"):
                return depth, colour, trns
            length = int.from_bytes(chunk[:4], "big")
            if chunk[4:8] == b"tRNS":
                trns = f.read(length)
                f.seek(4, os.SEEK_CUR)
            else:
                f.seek(length + 4, os.SEEK_CUR)


def _transparent_where(values: np.ndarray, key) -> np.ndarray:
    """Alpha 0 where a pixel equals the tRNS key, 255 elsewhere."""
    return np.where(values == key, 0, 255).astype(np.uint8)


#: Bytes of a PGM read to find its size (the header, comments included, is shorter
#: in any map_server file; a longer one is read whole).
PGM_HEADER_BYTES = 1 << 16


def _pgm_header(f, raw: bytes, path: str):
    """(the bytes read, (width, height, maxval), the pixels' offset) of the PGM file ``f``
    whose first PGM_HEADER_BYTES are ``raw``; a longer header reads the rest of the file."""
    try:
        return (raw, *_header_tokens(raw, 3, path))
    except MapError:
        if len(raw) < PGM_HEADER_BYTES:
            raise
        raw += f.read()
        return (raw, *_header_tokens(raw, 3, path))


def image_size(path: str) -> tuple[int, int]:
    """(width, height) of a map image from its header alone, before its pixels are read."""
    if not os.path.isfile(path):
        raise MapError(path, "image", "is not a regular file" if os.path.exists(path) else "file not found")
    with open(path, "rb") as f:
        head = f.read(PGM_HEADER_BYTES)
        if head[:2] in (b"P5", b"P2"):
            _, (width, height, maxval), offset = _pgm_header(f, head, path)
            if head[:2] == b"P5" and 0 < maxval < 65536:  # (a header that lies about the size: say so)
                _check_p5_size(path, os.fstat(f.fileno()).st_size, offset, width, height, maxval)
            return width, height
    if not head:
        raise MapError(path, "image", "the file is empty; give a PGM or PNG map image")
    Image = _pillow(path)
    try:
        with _quiet(Image), Image.open(path) as img:  # (lazy: the header only)
            return img.size
    except Exception as exc:  # Pillow raises many types for unreadable files
        if isinstance(exc, Image.DecompressionBombError):
            raise MapError(path, "image", _too_many_pixels(Image)) from None
        if head.startswith(_PNG_SIGNATURE):
            raise MapError(path, "image", f"is a truncated or damaged PNG (its header cannot be read: {exc}); "
                           "save the map again") from None
        if isinstance(exc, Image.UnidentifiedImageError):
            raise MapError(path, "image", "is not an image format this reader knows (it reads PGM P2/P5 and, "
                           "through Pillow, PNG, BMP, TIFF, JPEG, ...): save the map as PGM or PNG") from None
        raise MapError(path, "image", f"cannot read the image ({exc})") from None


@contextlib.contextmanager
def _quiet(Image):
    """Pillow's warnings silenced while it reads a map: its DecompressionBombWarning (above
    89 M pixels; the map's size is weighed against the memory before its pixels are read,
    load_map) and those of damaged files ("Corrupt EXIF data", ...), which would print
    lines around the one line a refusal is; what cannot be read is a MapError."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _too_many_pixels(Image) -> str:
    """Why an image Pillow refuses as a decompression bomb is refused."""
    return (f"has more than {2 * Image.MAX_IMAGE_PIXELS} pixels, more than Pillow reads (twice its "
            "MAX_IMAGE_PIXELS) and more than a map this planner prepares in the memory of most machines; use a "
            "smaller map or a coarser resolution")


def _pillow(path: str):
    """Pillow's Image module, or the MapError for a non-PGM image without Pillow."""
    try:
        from PIL import Image
    except ImportError:
        raise MapError(path, "image", "only PGM (P5/P2) images are read without Pillow; "
                       "install Pillow to read this format") from None
    return Image


def read_image(path: str) -> tuple[np.ndarray, np.ndarray | None]:
    """The grey levels (uint8, row 0 = top) and the alpha channel (or None) of a map image.

    PGM is read without dependencies; other formats (PNG, BMP, ...) need Pillow. Colour
    and palette images become grey by :func:`magick_gray` (GraphicsMagick's Rec. 601
    luma); 16-bit grey levels v become v // 257. A 16-bit PNG with colour or alpha
    channels is refused: Pillow keeps only the high byte of its samples, from which
    map_server's grey levels and alpha cannot be recovered exactly."""
    if not os.path.isfile(path):
        raise MapError(path, "image", "is not a regular file" if os.path.exists(path) else "file not found")
    with open(path, "rb") as f:
        magic = f.read(2)
    if magic in (b"P5", b"P2"):
        return read_pgm(path), None
    Image = _pillow(path)
    png = _png_header(path)
    if png is not None and png[0] == 16 and png[1] in (2, 4, 6):
        kind = {2: "RGB", 4: "grey+alpha", 6: "RGBA"}[png[1]]
        raise MapError(path, "image", f"16-bit {kind} PNG cannot be read as map_server "
                       "reads it (Pillow keeps only the high byte of each sample); save it "
                       "as an 8-bit PNG or a 16-bit grey PNG without alpha")
    if png is not None and png[1] == 2 and png[2] is not None:
        raise MapError(path, "image", "an RGB PNG with a transparent colour (tRNS) is not "
                       "read as map_server reads it (its GraphicsMagick honours only a black "
                       "key); give the PNG an alpha channel instead")
    if png is not None and png[1] == 0 and png[2] is not None and len(png[2]) >= 2:
        # the grey key in the file's own bit depth, as 8-bit (or 16-bit) levels
        grey_key = int.from_bytes(png[2][:2], "big")
        if png[0] < 8:
            grey_key *= 255 // (2 ** png[0] - 1)
    else:
        grey_key = None
    try:
        with _quiet(Image), Image.open(path) as img:
            img.load()
            mode, key = img.mode, img.info.get("transparency")
            if png is not None and png[1] == 0:
                key = grey_key  # (Pillow gives a low-bit key unscaled, or scaled for 1 bit)
            if mode in ("I;16", "I;16B", "I;16L") or (mode == "I" and png is not None):
                levels = np.asarray(img, dtype=np.int64)
                alpha = None if key is None else _transparent_where(levels, key)
                return (levels // 257).astype(np.uint8), alpha
            if mode in ("1", "L"):
                levels = np.asarray(img.convert("L")).copy()
                alpha = None if key is None else _transparent_where(levels, key)
                return levels, alpha
            if mode == "LA":
                la = np.asarray(img)
                return la[..., 0].copy(), la[..., 1].copy()
            if mode in ("P", "PA", "RGB", "RGBA", "RGBX"):
                rgba = np.asarray(img.convert("RGBA"))
                has_alpha = mode in ("PA", "RGBA") or key is not None
                return magick_gray(rgba[..., :3]), (rgba[..., 3].copy() if has_alpha else None)
    except Exception as exc:  # Pillow raises many types for unreadable files
        if isinstance(exc, Image.DecompressionBombError):
            raise MapError(path, "image", _too_many_pixels(Image)) from None
        raise MapError(path, "image", f"cannot read the image ({exc})") from None
    raise MapError(path, "image", f"pixel mode {mode!r} is not supported; save the map as "
                   "8-bit grey, RGB or RGBA (or 16-bit grey PNG)")
