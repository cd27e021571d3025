"""vi_planner.maps: map files, occupancy grids, the signed distance field and the seed search,
each checked against an independent computation written here."""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy import ndimage
from scipy.spatial import cKDTree

from vi_planner.core.errors import InvalidRequest, PlanningError
from vi_planner.maps import (DistanceField, MapError, NoPath, OccupancyGrid, SeedSearch,
                             find_seed_path, load_map, read_map_yaml)

MAPS = os.path.join(os.path.dirname(__file__), "data", "maps")


# -- independent helpers -------------------------------------------------------------------
def parse_pgm_bytes(path):
    """Width, height, maxval and pixels (row 0 = top) of a P5 file, decoded here."""
    raw = open(path, "rb").read()
    lines, pos = [], 0
    while len(lines) < 4:  # magic, width height, maxval: skip comment lines
        end = raw.index(b"\n", pos)
        line = raw[pos:end]
        pos = end + 1
        if not line.startswith(b"#"):
            lines.extend(line.split())
    assert lines[0] == b"P5"
    w, h, maxval = int(lines[1]), int(lines[2]), int(lines[3])
    pixels = np.frombuffer(raw[pos:pos + w * h], dtype=np.uint8).reshape(h, w)
    return w, h, maxval, pixels


def trinary_by_hand(v, negate, occ, free):
    p = v / 255.0 if negate else (255 - v) / 255.0
    if p <= free:
        return 0
    if p >= occ:
        return 100
    return -1


def box_distance(points, corners, size):
    """Distance from each point (n, 2) to the nearest square [c, c + size]^2, brute force."""
    points = np.atleast_2d(points)
    gx = np.maximum(np.maximum(corners[None, :, 0] - points[:, None, 0],
                               points[:, None, 0] - corners[None, :, 0] - size), 0)
    gy = np.maximum(np.maximum(corners[None, :, 1] - points[:, None, 1],
                               points[:, None, 1] - corners[None, :, 1] - size), 0)
    return np.hypot(gx, gy).min(axis=1)


def signed_distance_brute(grid, points, unknown_is_obstacle=True):
    """Exact signed distance to the obstacle squares; outside the map is an obstacle."""
    obst = (grid.data >= 65) | ((grid.data == -1) if unknown_is_obstacle else False)
    r = grid.resolution
    x0, y0 = grid.origin
    ii, jj = np.nonzero(obst)
    occ_corners = np.column_stack([x0 + jj * r, y0 + ii * r])
    fi, fj = np.nonzero(~obst)
    free_corners = np.column_stack([x0 + fj * r, y0 + fi * r])
    xmin, xmax, ymin, ymax = grid.extent
    p = np.atleast_2d(points)
    to_outside = np.minimum.reduce([p[:, 0] - xmin, xmax - p[:, 0], p[:, 1] - ymin, ymax - p[:, 1]])
    d_occ = box_distance(p, occ_corners, r) if len(occ_corners) else np.full(len(p), np.inf)
    d_occ = np.minimum(d_occ, np.maximum(to_outside, 0.0))
    d_free = box_distance(p, free_corners, r)
    return np.where(d_occ > 1e-12, d_occ, -d_free)  # 1e-12: coordinates rounded in x0 + j*r


class ObstacleChecker:
    """Exact distance from points to the obstacle cells of a grid (KD-tree + box distance)."""

    def __init__(self, grid):
        obst = (grid.data >= 65) | (grid.data == -1)
        ii, jj = np.nonzero(obst)
        self.r = grid.resolution
        x0, y0 = grid.origin
        self.corners = np.column_stack([x0 + jj * self.r, y0 + ii * self.r])
        self.tree = cKDTree(self.corners + self.r / 2)

    def clear(self, points, radius):
        """True for each point whose distance to every obstacle square is >= radius."""
        near = self.tree.query_ball_point(points, radius + self.r * math.sqrt(0.5) + 1e-9)
        ok = np.ones(len(points), bool)
        for k, idx in enumerate(near):
            if idx:
                ok[k] = box_distance(points[k], self.corners[idx], self.r)[0] >= radius - 1e-9
        return ok


def resample(points, spacing):
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(int(math.ceil(np.hypot(*(b - a)) / spacing)), 1)
        t = np.linspace(0, 1, n + 1)[1:, None]
        out.append(a + t * (b - a))
    return np.vstack(out)


def write_pgm(path, pixels, ascii=False, comment=True):
    pixels = np.asarray(pixels, dtype=np.uint8)
    h, w = pixels.shape
    head = ("P2" if ascii else "P5") + "\n" + ("# written by the test\n" if comment else "")
    head += f"{w} {h}\n255\n"
    with open(path, "wb") as f:
        f.write(head.encode())
        if ascii:
            f.write("\n".join(" ".join(str(v) for v in row) for row in pixels).encode() + b"\n")
        else:
            f.write(pixels.tobytes())


def write_yaml(path, **fields):
    doc = {"image": "m.pgm", "resolution": 0.1, "origin": [1.0, -2.0, 0.0], "negate": 0,
           "occupied_thresh": 0.65, "free_thresh": 0.196}
    doc.update(fields)
    for key in [k for k, v in doc.items() if v is None]:
        del doc[key]
    with open(path, "w") as f:
        f.write("\n".join(f"{k}: {json.dumps(v)}" for k, v in doc.items()) + "\n")
    return path


# -- isolation ---------------------------------------------------------------------------
def test_maps_import_and_work_without_rclpy():
    code = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name == "rclpy" or name.startswith("rclpy.") or name.endswith("_msgs"):
            raise ImportError(f"{name} is blocked in this test")
        return None
sys.meta_path.insert(0, _Block())
import numpy as np
import vi_planner.maps as maps
g = maps.OccupancyGrid(np.zeros((20, 20), np.int8), 0.1, (0.0, 0.0))
f = maps.DistanceField.build(g)
p = maps.SeedSearch(f, 0.2).find((0.5, 0.5), (1.5, 1.5))
v = float(f.casadi_function()(1.0, 1.0))
import json
print(json.dumps({"rclpy": "rclpy" in sys.modules, "points": len(p.points), "sdf": v}))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout.strip().splitlines()[-1])
    assert data["rclpy"] is False
    assert data["points"] == 2
    assert data["sdf"] == pytest.approx(1.0, abs=1e-9)  # 1 m from the nearest map edge


# -- the real maps -----------------------------------------------------------------------
@pytest.mark.parametrize("name, size, resolution, origin, free", [
    ("tb3_sandbox", (384, 384), 0.05, (-10.0, -10.0), 0.196),
    ("depot", (604, 307), 0.05, (0.0, 0.0), 0.25),
])
def test_real_maps_match_an_independent_decode(name, size, resolution, origin, free):
    grid = load_map(os.path.join(MAPS, f"{name}.yaml"))
    w, h, maxval, pixels = parse_pgm_bytes(os.path.join(MAPS, f"{name}.pgm"))
    assert (grid.width, grid.height) == size == (w, h)
    assert maxval == 255
    assert grid.resolution == resolution
    assert grid.origin == origin
    assert grid.frame_id == "map"
    assert grid.data.dtype == np.int8
    # every distinct grey level, and 500 random pixels, by the rule computed by hand
    rng = np.random.default_rng(7)
    rows = rng.integers(0, h, 500)
    cols = rng.integers(0, w, 500)
    for v in np.unique(pixels):
        r, c = np.argwhere(pixels == v)[0]
        rows = np.append(rows, r)
        cols = np.append(cols, c)
    for r, c in zip(rows, cols):
        want = trinary_by_hand(int(pixels[r, c]), False, 0.65, free)
        assert grid.data[h - 1 - r, c] == want, (r, c, pixels[r, c])
    # the three classes are all present and counted alike
    for v in np.unique(pixels):
        want = trinary_by_hand(int(v), False, 0.65, free)
        assert (grid.data[::-1] == want)[pixels == v].all()


# -- the map_server rules on synthetic images ---------------------------------------------
LEVELS = [0, 49, 50, 89, 90, 128, 150, 165, 166, 180, 191, 192, 205, 206, 254, 255]

# Expected cells for each grey level above, derived by hand from p = 1 - v/255 (or v/255
# with negate): trinary: p >= occ -> 100, p <= free -> 0, else -1; scale: in between,
# round(100 (p - free) / (occ - free)); raw: v if v <= 100 else -1.
CASES = [
    # mode, negate, occ, free, expected
    ("trinary", 0, 0.65, 0.196,
     [100, 100, 100, 100, -1, -1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0]),
    ("trinary", 1, 0.65, 0.196,
     [0, 0, -1, -1, -1, -1, -1, -1, 100, 100, 100, 100, 100, 100, 100, 100]),
    (None, 0, 0.65, 0.196,  # no mode key: trinary
     [100, 100, 100, 100, -1, -1, -1, -1, -1, -1, -1, -1, -1, 0, 0, 0]),
    # thresholds are inclusive: p = 1 at v = 0 is occupied with occ = 1, p = 0 free with free = 0
    ("trinary", 0, 1.0, 0.0,
     [100, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, 0]),
    ("scale", 0, 0.65, 0.25,
     # v=90: p=.6471 -> 99.26; 128: .4980 -> 62.01; 150: .4118 -> 40.44; 165: .3529 -> 25.74;
     # 166: .3490 -> 24.75; 180: .2941 -> 11.03; 191: .2510 -> 0.25; 192: p=.2471 <= free
     [100, 100, 100, 100, 99, 62, 40, 26, 25, 11, 0, 0, 0, 0, 0, 0]),
    ("scale", 1, 0.65, 0.25,
     # negate: p = v/255; 89: .3490 -> 24.75; 90: .3529 -> 25.74; 128: .5020 -> 62.99;
     # 150: .5882 -> 84.56; 165: p=.6471 -> 99.26; 64..65 not listed; 166 on: >= occ
     [0, 0, 0, 25, 26, 63, 85, 99, 100, 100, 100, 100, 100, 100, 100, 100]),
    ("raw", 0, 0.65, 0.196,
     [0, 49, 50, 89, 90, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1]),
    ("raw", 1, 0.65, 0.196,  # raw ignores negate
     [0, 49, 50, 89, 90, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1, -1]),
]


@pytest.mark.parametrize("ascii", [False, True], ids=["P5", "P2"])
@pytest.mark.parametrize("mode, negate, occ, free, expected", CASES)
def test_pixel_rules_by_hand(tmp_path, ascii, mode, negate, occ, free, expected):
    # two rows: the top one holds the levels, the bottom one is white (free unless negated)
    image = np.array([LEVELS, [255] * len(LEVELS)], dtype=np.uint8)
    write_pgm(tmp_path / "m.pgm", image, ascii=ascii)
    yaml_path = write_yaml(tmp_path / "map.yaml", mode=mode, negate=negate,
                           occupied_thresh=occ, free_thresh=free)
    grid = load_map(str(yaml_path), frame_id="world")
    assert (grid.width, grid.height) == (len(LEVELS), 2)
    assert grid.origin == (1.0, -2.0) and grid.resolution == 0.1 and grid.frame_id == "world"
    assert grid.data[1].tolist() == expected          # the image's top row is the map's top
    white = expected[-1]
    assert grid.data[0].tolist() == [white] * len(LEVELS)


def test_image_path_is_relative_to_the_yaml_and_absolute_paths_work(tmp_path):
    sub = tmp_path / "maps"
    sub.mkdir()
    write_pgm(sub / "m.pgm", [[0, 255]])
    rel = write_yaml(sub / "rel.yaml")
    absolute = write_yaml(tmp_path / "abs.yaml", image=str(sub / "m.pgm"))
    cwd = os.getcwd()
    os.chdir(tmp_path)  # the relative image is found from the YAML's folder, not the cwd
    try:
        assert load_map(str(rel)).data.tolist() == [[100, 0]]
    finally:
        os.chdir(cwd)
    assert load_map(str(absolute)).data.tolist() == [[100, 0]]
    assert read_map_yaml(str(rel))["image"] == str(sub / "m.pgm")


def test_png_with_alpha_reads_like_map_server(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    gray = np.array([[0, 128, 255], [255, 0, 205]], dtype=np.uint8)
    alpha = np.array([[255, 255, 255], [0, 255, 254]], dtype=np.uint8)
    Image.fromarray(np.stack([gray, alpha], axis=-1), mode="LA").save(tmp_path / "m.png")
    Image.fromarray(gray, mode="L").save(tmp_path / "g.png")
    write_pgm(tmp_path / "m.pgm", gray)
    for mode in ("trinary", "scale"):
        la = load_map(str(write_yaml(tmp_path / "a.yaml", image="m.png", mode=mode)))
        plain = load_map(str(write_yaml(tmp_path / "b.yaml", image="g.png", mode=mode)))
        pgm = load_map(str(write_yaml(tmp_path / "c.yaml", image="m.pgm", mode=mode)))
        assert plain.data.tolist() == pgm.data.tolist()
        want = pgm.data.copy()
        want[::-1][alpha < 255] = -1                   # transparent pixels are unknown
        assert la.data.tolist() == want.tolist()
    raw = load_map(str(write_yaml(tmp_path / "d.yaml", image="m.png", mode="raw")))
    assert raw.data[::-1].tolist() == [[0, -1, -1], [-1, 0, -1]]  # raw ignores alpha


# -- image kinds other than 8-bit grey, as map_server's GraphicsMagick reads them -----------
# map_io (Jazzy) converts the image with Magick::Image::type(GrayscaleType) and reads the
# "I" channel as 8 bits: with GraphicsMagick's 16-bit quantum an 8-bit sample s is 257 s,
# a colour pixel's quantum is round(0.299 R + 0.587 G + 0.114 B) (Rec. 601 luma, not the
# channel mean), and a quantum q is the 8-bit level q // 257 (truncated).

def write_png_by_hand(path, width, height, bit_depth, colour_type, samples, trns=None):
    """A PNG written without Pillow (16-bit colour, low-bit grey with a tRNS key);
    ``samples`` are the rows' bytes (or 16-bit samples), ``trns`` the tRNS chunk's data."""
    import struct
    import zlib

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    rows = np.asarray(samples, dtype=">u2" if bit_depth == 16 else "u1").reshape(height, -1)
    raw = b"".join(b"\x00" + row.tobytes() for row in rows)
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                + (chunk(b"tRNS", trns) if trns is not None else b"")
                + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


# colour -> map_server's grey level, by hand: quantum = round(257 (0.299 R + 0.587 G +
# 0.114 B)), level = quantum // 257.
COLOURS = [
    ((0, 170, 0), 99),     # 25646.03 -> 25646 -> 99.79 -> 99 (Pillow's luma: 100; mean: 57)
    ((0, 153, 0), 89),     # 23081.40 -> 23081 -> 89.81 -> 89 (Pillow's luma: 90)
    ((255, 0, 0), 76),     # 19594.97 -> 19595 -> 76.25 -> 76
    ((0, 0, 255), 29),     # 7470.99 -> 7471 -> 29.07 -> 29
    ((40, 80, 120), 72),   # 18658.20 -> 18658 -> 72.60 -> 72 (Pillow's luma: 73)
    ((230, 230, 230), 230),  # grey keeps its level
]


def test_colour_and_palette_images_become_grey_by_graphicsmagicks_luma(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    rgb = np.array([[c for c, _ in COLOURS]], dtype=np.uint8)
    levels = [g for _, g in COLOURS]
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "rgb.png")
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "rgb.bmp")
    palette = Image.fromarray(np.arange(len(COLOURS), dtype=np.uint8)[None, :], mode="P")
    palette.putpalette([v for c, _ in COLOURS for v in c])
    palette.save(tmp_path / "p.png")
    opaque = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=-1)
    Image.fromarray(opaque, mode="RGBA").save(tmp_path / "rgba.png")
    # raw: the grey level itself when 0..100; trinary (occ 0.65): p = 1 - 89/255 = 0.651
    # is occupied, p = 1 - 99/255 = 0.612 unknown
    want_raw = [v if v <= 100 else -1 for v in levels]
    want_trinary = [100 if 1 - v / 255 >= 0.65 else 0 if 1 - v / 255 <= 0.196 else -1
                    for v in levels]
    assert want_raw == [99, 89, 76, 29, 72, -1] and want_trinary == [-1, 100, 100, 100, 100, 0]
    for name in ("rgb.png", "rgb.bmp", "p.png", "rgba.png"):
        raw = load_map(str(write_yaml(tmp_path / "a.yaml", image=name, mode="raw")))
        assert raw.data.tolist() == [want_raw], name
        tri = load_map(str(write_yaml(tmp_path / "b.yaml", image=name)))
        assert tri.data.tolist() == [want_trinary], name


def test_transparent_palette_and_colour_pixels_are_unknown(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    palette = Image.fromarray(np.array([[0, 1, 2]], dtype=np.uint8), mode="P")
    palette.putpalette([0, 0, 0, 0, 153, 0, 255, 255, 255])
    palette.save(tmp_path / "p.png", transparency=bytes([255, 254, 0]))  # tRNS alphas
    rgba = np.array([[[0, 0, 0, 255], [0, 153, 0, 254], [255, 255, 255, 0]]], np.uint8)
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "rgba.png")
    for name in ("p.png", "rgba.png"):
        for mode in ("trinary", "scale"):
            grid = load_map(str(write_yaml(tmp_path / "m.yaml", image=name, mode=mode)))
            assert grid.data.tolist() == [[100, -1, -1]], (name, mode)
        raw = load_map(str(write_yaml(tmp_path / "m.yaml", image=name, mode="raw")))
        assert raw.data.tolist() == [[0, 89, -1]]      # raw ignores alpha; green is 89


def test_16_bit_grey_levels_are_truncated_to_8_bits(tmp_path):
    # v // 257: 256 -> 0 (0.996), 25956 -> 100 (100.996), 65535 -> 255; a rounding
    # reader gives 1 and 101 instead
    values = [0, 256, 25956, 65535]
    want_raw = [[0, 0, 100, -1]]
    (tmp_path / "m.pgm").write_bytes(b"P5\n4 1\n65535\n" + np.array(values, ">u2").tobytes())
    (tmp_path / "a.pgm").write_text("P2\n4 1\n65535\n" + " ".join(map(str, values)) + "\n")
    for name in ("m.pgm", "a.pgm"):
        grid = load_map(str(write_yaml(tmp_path / "m.yaml", image=name, mode="raw")))
        assert grid.data.tolist() == want_raw, name
    Image = pytest.importorskip("PIL.Image")
    Image.fromarray(np.array([values], dtype=np.uint16)).save(tmp_path / "g.png")
    grid = load_map(str(write_yaml(tmp_path / "m.yaml", image="g.png", mode="raw")))
    assert grid.data.tolist() == want_raw
    # a tRNS grey value makes those pixels transparent, so unknown in trinary
    Image.fromarray(np.array([values], dtype=np.uint16)).save(tmp_path / "t.png", transparency=256)
    grid = load_map(str(write_yaml(tmp_path / "m.yaml", image="t.png")))
    assert grid.data.tolist() == [[100, -1, -1, 0]]    # p = 1, (transparent), 0.608, 0


def test_low_bit_grey_png_transparency_is_the_key_in_its_own_depth(tmp_path):
    pytest.importorskip("PIL.Image")
    # a 2-bit grey PNG 0, 3, 1, 3 (levels 0, 255, 85, 255) whose tRNS key is 3: the pixels
    # of value 3 are transparent, so unknown; 0 (p = 1) and 85 (p = 0.667) are occupied
    write_png_by_hand(tmp_path / "m.png", 4, 1, 2, 0, [0b00110111], trns=b"\x00\x03")
    grid = load_map(str(write_yaml(tmp_path / "m.yaml", image="m.png")))
    assert grid.data.tolist() == [[100, -1, 100, -1]]


def test_rgb_png_with_a_transparent_colour_is_refused(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    rgb = np.array([[(10, 20, 30), (200, 200, 200)]], dtype=np.uint8)
    Image.fromarray(rgb, mode="RGB").save(tmp_path / "m.png", transparency=(10, 20, 30))
    with pytest.raises(MapError, match="image: an RGB PNG with a transparent colour"):
        load_map(str(write_yaml(tmp_path / "m.yaml", image="m.png")))


@pytest.mark.parametrize("colour_type, kind, per_pixel", [(2, "RGB", 3), (4, "grey+alpha", 2),
                                                          (6, "RGBA", 4)])
def test_16_bit_colour_or_alpha_png_is_refused(tmp_path, colour_type, kind, per_pixel):
    pytest.importorskip("PIL.Image")
    # Pillow keeps only the high byte of these samples: 65300 and 65535 both read as 255,
    # while map_server's alpha 65300 // 257 = 254 is transparent; so they are refused
    write_png_by_hand(tmp_path / "m.png", 2, 1, 16, colour_type, [65300] * (2 * per_pixel))
    with pytest.raises(MapError) as info:
        load_map(str(write_yaml(tmp_path / "m.yaml", image="m.png")))
    assert info.value.field == "image"
    assert f"16-bit {kind} PNG" in str(info.value) and "8-bit PNG" in str(info.value)


def test_unsupported_pixel_modes_are_refused(tmp_path):
    Image = pytest.importorskip("PIL.Image")
    Image.new("CMYK", (2, 1), (0, 0, 0, 255)).save(tmp_path / "m.tif")
    with pytest.raises(MapError, match="image: pixel mode 'CMYK' is not supported"):
        load_map(str(write_yaml(tmp_path / "m.yaml", image="m.tif")))


def test_scale_rounds_as_map_servers_float_arithmetic(tmp_path):
    # free 0.003, occ 0.603, v = 102: exactly, p = 0.6 and 100 (0.6 - 0.003) / 0.6 = 99.5.
    # map_io computes in float: p = 1 - 0.4f = 0.6f, Eigen turns the double span 0.6 into
    # 0.6f (not 0.603f - 0.003f = 0.59999996) and rounds with std::round:
    import struct

    def f32(x):
        return struct.unpack("f", struct.pack("f", x))[0]

    p = f32(1.0 - f32(102 / 255))
    x = f32(f32(f32(p - f32(0.003)) / f32(0.603 - 0.003)) * 100.0)
    assert x < 99.5 and math.floor(x + 0.5) == 99      # 99.49999, so 99 (not 100)
    write_pgm(tmp_path / "m.pgm", [[102]])
    grid = load_map(str(write_yaml(tmp_path / "m.yaml", mode="scale", free_thresh=0.003,
                                   occupied_thresh=0.603)))
    assert grid.data.tolist() == [[99]]


def test_pgm_reads_without_pillow_and_other_formats_say_so(tmp_path):
    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    (tmp_path / "m.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(30))
    code = ("import sys; sys.modules['PIL'] = None\n"
            "from vi_planner.maps import load_map, MapError\n"
            f"print(load_map({str(write_yaml(tmp_path / 'a.yaml'))!r}).data.tolist())\n"
            "try:\n"
            f"    load_map({str(write_yaml(tmp_path / 'b.yaml', image='m.png'))!r})\n"
            "except MapError as exc:\n"
            "    print(exc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0] == "[[100, 0]]"
    assert out[1].endswith("image: only PGM (P5/P2) images are read without Pillow; "
                           "install Pillow to read this format")


@pytest.mark.parametrize("fields, field, words", [
    ({"image": None}, "image", "missing"),
    ({"image": ""}, "image", "not a file name"),
    ({"image": "nothere.pgm"}, "image", "not found"),
    ({"resolution": None}, "resolution", "missing"),
    ({"resolution": -0.05}, "resolution", "not positive"),
    ({"resolution": "fine"}, "resolution", "not a number"),
    ({"origin": [0.0, 0.0]}, "origin", "3 numbers"),
    ({"origin": [0.0, "a", 0.0]}, "origin", "finite numbers"),
    ({"origin": [0.0, 0.0, 0.3]}, "origin", "yaw 0.3"),
    ({"negate": None}, "negate", "missing"),
    ({"negate": "maybe"}, "negate", "neither an integer nor a boolean"),
    ({"occupied_thresh": 1.5}, "occupied_thresh", "outside 0..1"),
    ({"free_thresh": None}, "free_thresh", "missing"),
    ({"free_thresh": 0.8}, "free_thresh", "above occupied_thresh"),
    ({"mode": "fancy"}, "mode", "trinary, scale, raw"),
])
def test_bad_yaml_fields_name_the_file_and_field(tmp_path, fields, field, words):
    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    path = write_yaml(tmp_path / "map.yaml", **fields)
    with pytest.raises(MapError) as info:
        load_map(str(path))
    err = info.value
    assert err.field == field
    assert err.source == str(path) or err.source.endswith("nothere.pgm")
    assert f": {field}: " in str(err) and words in str(err)
    assert isinstance(err, InvalidRequest) and isinstance(err, ValueError)


def test_yaml_scalars_read_as_map_server_reads_them(tmp_path):
    # map_server's yaml-cpp reads a scalar's text whatever its YAML type: 5e-2 and 1e+03
    # (strings to a YAML 1.1 parser; map_saver writes large origins so) are numbers, a
    # quoted number is a number, the mode is lower-cased, a quoted negate is read too.
    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    path = tmp_path / "map.yaml"
    path.write_text("image: m.pgm\nmode: Trinary\nresolution: 5e-2\norigin: [-1e+03, '2.5', 0]\n"
                    "negate: '1'\noccupied_thresh: '0.65'\nfree_thresh: 1.96e-1\n")
    grid = load_map(str(path))
    assert grid.resolution == 0.05 and grid.origin == (-1000.0, 2.5)
    assert grid.data.tolist() == [[0, 100]]           # negate: 1 (black free, white occupied)
    for mode, negate, want in (("SCALE", "false", [[100, 0]]), ("Raw", "No", [[0, -1]])):
        path.write_text(f"image: m.pgm\nmode: {mode}\nresolution: 0.1\norigin: [0, 0, 0]\n"
                        f"negate: '{negate}'\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
        assert load_map(str(path)).data.tolist() == want
    path.write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 1e-3]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    with pytest.raises(MapError, match="origin: yaw 0.001 rad is not supported"):
        load_map(str(path))


def test_negative_p2_pixels_are_refused(tmp_path):
    (tmp_path / "m.pgm").write_text("P2\n2 1\n255\n-2 255\n")
    with pytest.raises(MapError, match="image: a P2 pixel is negative"):
        load_map(str(write_yaml(tmp_path / "map.yaml")))


def test_pgm_with_another_maxval_reads_as_graphicsmagick_reads_it(tmp_path):
    # GraphicsMagick's pnm coder, by hand (16-bit quanta, level = quantum // 257):
    # fewer pixels than maxval: P5 takes the 16-bit sample v and rescales it by
    # 65535 / round(65535 * 1000 / 65535) = 65.535, rounded: 196 -> 12844.86 -> 12845 -> 49
    # (49.98), 392 -> 25689.72 -> 25690 -> 99 (99.96); rounding v * 255 / 1000 gives 50, 100
    (tmp_path / "m.pgm").write_bytes(b"P5\n# 16 bit\n4 1\n1000\n" +
                                     np.array([0, 196, 392, 1000], ">u2").tobytes())
    grid = load_map(str(write_yaml(tmp_path / "map.yaml", mode="raw")))
    assert grid.data.tolist() == [[0, 49, 99, -1]]
    grid = load_map(str(write_yaml(tmp_path / "map.yaml", mode="trinary")))
    assert grid.data.tolist() == [[100, 100, -1, 0]]   # p = 1, 0.808, 0.612, 0
    # P2, fewer pixels than maxval: round(65535 v / 15): 0 -> 0, 15 -> 65535
    (tmp_path / "m.pgm").write_text("P2\n# ascii\n2 1\n15\n0 15\n")
    assert load_map(str(write_yaml(tmp_path / "map.yaml"))).data.tolist() == [[100, 0]]
    # at least maxval pixels: a grey colormap v * (65535 // maxval). P2, maxval 100:
    # 20 -> 20 * 655 = 13100 -> 50 (50.97; rounding gives 51), 100 -> 65500 -> 254
    (tmp_path / "m.pgm").write_text("P2\n10 10\n100\n" + " ".join(["20"] * 99) + " 100\n")
    grid = load_map(str(write_yaml(tmp_path / "map.yaml", mode="raw")))
    assert grid.data[::-1].ravel().tolist() == [50] * 99 + [-1]
    # P5, maxval 15, 16 pixels: the colormap's 4369 v, rescaled again by
    # 65535 / round(65535 * 15 / 255) = 17: every level above 0 is white (free)
    (tmp_path / "m.pgm").write_bytes(b"P5\n16 1\n15\n" + bytes(range(16)))
    grid = load_map(str(write_yaml(tmp_path / "map.yaml", mode="trinary")))
    assert grid.data.tolist() == [[100] + [0] * 15]
    # maxval 1 in P5 is read as packed bits by GraphicsMagick: refused
    (tmp_path / "m.pgm").write_bytes(b"P5\n2 1\n1\n\x00\x01")
    with pytest.raises(MapError, match="image: a P5 PGM with maxval 1 is read .* as packed bits"):
        load_map(str(write_yaml(tmp_path / "map.yaml")))


def test_bad_files_give_the_typed_error(tmp_path):
    with pytest.raises(MapError, match="map_yaml: cannot read"):
        load_map(str(tmp_path / "missing.yaml"))
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(MapError, match="map_yaml: needs a mapping"):
        load_map(str(tmp_path / "list.yaml"))
    (tmp_path / "m.pgm").write_bytes(b"P5\n4 4\n255\n" + bytes(5))
    with pytest.raises(MapError, match="image: PGM data holds 5 bytes"):
        load_map(str(write_yaml(tmp_path / "map.yaml")))
    (tmp_path / "m.pgm").write_bytes(b"P7\n")
    with pytest.raises(MapError, match="image:"):
        load_map(str(write_yaml(tmp_path / "map.yaml")))


# -- grids from message fields -----------------------------------------------------------
def test_grid_from_occupancy_grid_fields_is_row_major_from_the_bottom():
    data = [0, 100, -1, 0, 0, 100]   # width 3, height 2
    g = OccupancyGrid.from_msg_fields(data, 3, 2, 0.5, (1.0, 2.0, 0.0), (0, 0, 0, 1), "odom")
    assert g.data.tolist() == [[0, 100, -1], [0, 0, 100]]
    assert (g.width, g.height, g.frame_id) == (3, 2, "odom")
    assert g.extent == (1.0, 2.5, 2.0, 3.0)
    assert g.obstacle_mask().tolist() == [[False, True, True], [False, False, True]]
    assert g.obstacle_mask(unknown_is_obstacle=False).tolist() == [[False, True, False], [False, False, True]]
    with pytest.raises(MapError, match="origin.orientation: a rotated map origin"):
        OccupancyGrid.from_msg_fields(data, 3, 2, 0.5, (0, 0, 0), (0, 0, math.sin(0.2), math.cos(0.2)))
    with pytest.raises(MapError, match="data: holds 6 cells, width\\*height is 4"):
        OccupancyGrid.from_msg_fields(data, 2, 2, 0.5)
    with pytest.raises(MapError, match="data: cell .* has value 101"):
        OccupancyGrid.from_msg_fields([101, 0], 2, 1, 0.5)
    with pytest.raises(MapError, match="resolution: 0.0 m is not positive"):
        OccupancyGrid.from_msg_fields([0, 0], 2, 1, 0.0)
    assert not g.data.flags.writeable


def test_grid_from_costmap_uses_the_lethal_threshold():
    cost = [0, 128, 252, 253, 254, 255]
    g = OccupancyGrid.from_costmap(cost, 6, 1, 0.05)
    assert g.data.tolist() == [[0, 0, 0, 0, 100, -1]]
    g = OccupancyGrid.from_costmap(cost, 6, 1, 0.05, lethal_cost=253)
    assert g.data.tolist() == [[0, 0, 0, 100, 100, -1]]
    with pytest.raises(MapError, match="lethal_cost"):
        OccupancyGrid.from_costmap(cost, 6, 1, 0.05, lethal_cost=0)


# -- the distance field ------------------------------------------------------------------
def small_grid(seed=3, shape=(14, 17), res=0.1):
    rng = np.random.default_rng(seed)
    data = np.zeros(shape, np.int8)
    data[rng.random(shape) < 0.12] = 100
    data[2:5, 3:9] = 100                # a block
    data[9, 10] = -1                   # one unknown cell
    return OccupancyGrid(data, res, (-0.3, 0.7))


def lattice_points(field):
    ny, nx = field.lattice_shape
    x0, y0 = field.lattice_origin
    yy, xx = np.mgrid[0:ny, 0:nx]
    return np.column_stack([x0 + xx.ravel() * field.resolution, y0 + yy.ravel() * field.resolution])


def test_distance_field_is_exact_on_the_corner_lattice():
    grid = small_grid()
    field = DistanceField.build(grid)
    pts = lattice_points(field)
    want = signed_distance_brute(grid, pts)
    assert_allclose(field.values.ravel(), want, atol=1e-12)
    assert (field.values > 0).any() and (field.values < 0).any()
    # unknown as free: the unknown cell and the outside no longer count
    field2 = DistanceField.build(grid, unknown_is_obstacle=False)
    inside = (pts[:, 0] >= grid.extent[0]) & (pts[:, 0] <= grid.extent[1]) & \
             (pts[:, 1] >= grid.extent[2]) & (pts[:, 1] <= grid.extent[3])
    obst = grid.data >= 65
    ii, jj = np.nonzero(obst)
    corners = np.column_stack([grid.origin[0] + jj * 0.1, grid.origin[1] + ii * 0.1])
    d = box_distance(pts[inside], corners, 0.1)
    got = field2.values.ravel()[inside]
    assert_allclose(np.maximum(got, 0), d, atol=1e-12)


def test_interpolation_matches_scipy_and_the_true_distance():
    grid = small_grid()
    field = DistanceField.build(grid)
    pts = lattice_points(field)
    assert_allclose(field.evaluate(pts), field.values.ravel(), atol=1e-9)  # interpolating
    rng = np.random.default_rng(0)
    xmin, xmax, ymin, ymax = field.bounds
    q = np.column_stack([rng.uniform(xmin, xmax, 400), rng.uniform(ymin, ymax, 400)])
    # the same cubic spline, evaluated by scipy
    coords = np.vstack([(q[:, 1] - field.lattice_origin[1]) / field.resolution,
                        (q[:, 0] - field.lattice_origin[0]) / field.resolution])
    ref = ndimage.map_coordinates(field.values, coords, order=3, mode="mirror")
    assert_allclose(field.evaluate(q), ref, atol=1e-9)
    # close to the exact signed distance: within 0.6 cell here
    err = np.abs(field.evaluate(q) - signed_distance_brute(grid, q))
    assert err.max() < 0.6 * grid.resolution
    assert np.median(err) < 0.1 * grid.resolution


def test_gradient_matches_finite_differences_and_casadi():
    ca = pytest.importorskip("casadi")
    grid = small_grid()
    field = DistanceField.build(grid)
    rng = np.random.default_rng(1)
    xmin, xmax, ymin, ymax = field.bounds
    q = np.column_stack([rng.uniform(xmin + 0.01, xmax - 0.01, 200),
                         rng.uniform(ymin + 0.01, ymax - 0.01, 200)])
    val, grad, hess = field.evaluate(q, gradient=True, hessian=True)
    assert_allclose(val, field.evaluate(q))
    h = 1e-6
    fd = np.column_stack([
        (field.evaluate(q + [h, 0]) - field.evaluate(q - [h, 0])) / (2 * h),
        (field.evaluate(q + [0, h]) - field.evaluate(q - [0, h])) / (2 * h)])
    assert_allclose(grad, fd, atol=1e-6)
    gx = [field.evaluate(q + d, gradient=True)[1] for d in ([h, 0], [-h, 0], [0, h], [0, -h])]
    fd2 = np.stack([(gx[0] - gx[1]) / (2 * h), (gx[2] - gx[3]) / (2 * h)], axis=1)
    assert_allclose(hess, fd2, atol=1e-4 / grid.resolution)
    assert_allclose(hess, np.swapaxes(hess, 1, 2))
    f = field.casadi_function()
    x, y = ca.MX.sym("x"), ca.MX.sym("y")
    df = ca.Function("df", [x, y], [f(x, y), ca.gradient(f(x, y), ca.vertcat(x, y))])
    dfm = df.map(len(q))
    v_ca, g_ca = dfm(q[:, 0], q[:, 1])
    assert_allclose(np.asarray(v_ca).ravel(), val, atol=1e-9)
    assert_allclose(np.asarray(g_ca).T, grad, atol=1e-8)
    with pytest.raises(ValueError, match="finite"):
        field.evaluate([[np.nan, 0.0]])
    # outside the lattice the value is clamped (no zero from the spline's support)
    outside = np.array([[xmax + 1.0, ymin - 1.0]])
    assert float(f(xmax + 1.0, ymin - 1.0)) == pytest.approx(field.evaluate(outside)[0])
    assert field.evaluate(outside)[0] == pytest.approx(field.values[0, -1], abs=1e-9)


def test_cell_point_and_segment_clearances_are_exact():
    grid = small_grid(seed=5)
    field = DistanceField.build(grid)
    r = grid.resolution
    # each cell's square against every obstacle square, with 21x21 samples of the square
    obst = grid.obstacle_mask()
    ii, jj = np.nonzero(obst)
    s = np.linspace(0, r, 21)
    for i, j in [(0, 0), (7, 1), (6, 12), (12, 15), (13, 0), (10, 6)]:
        if obst[i, j]:
            assert field.cell_clearance[i, j] == 0
            continue
        x0, y0 = grid.origin[0] + j * r, grid.origin[1] + i * r
        sq = np.array([[x0 + a, y0 + b] for a in s for b in s])
        d = signed_distance_brute(grid, sq).min()
        assert field.cell_clearance[i, j] == pytest.approx(d, abs=1e-12)
    rng = np.random.default_rng(2)
    xmin, xmax, ymin, ymax = grid.extent
    pts = np.column_stack([rng.uniform(xmin, xmax, 300), rng.uniform(ymin, ymax, 300)])
    want = np.maximum(signed_distance_brute(grid, pts), 0)  # the outside counts too
    assert_allclose(field.point_clearance(pts), want, atol=1e-12)
    for _ in range(30):
        a, b = pts[rng.integers(300, size=2)]
        dense = np.linspace(0, 1, 4001)[:, None] * (b - a) + a
        sampled = np.maximum(signed_distance_brute(grid, dense), 0).min()
        exact = field.segment_clearance(a, b)
        assert exact <= sampled + 1e-12
        assert exact >= sampled - np.hypot(*(b - a)) / 4000  # within the sample spacing
    poly = pts[:12]
    dense = resample(poly, 0.001)
    sampled = np.maximum(signed_distance_brute(grid, dense), 0).min()
    assert sampled - 0.001 <= field.polyline_clearance(poly) <= sampled + 1e-12
    assert field.polyline_clearance(poly[:1]) == pytest.approx(field.point_clearance(poly[:1])[0])
    free_pts = pts[field.point_clearance(pts) > 0.02]
    values = []
    for _ in range(40):                 # short random walks of 2..6 points from free points
        steps = rng.normal(size=(rng.integers(1, 6), 2)) * 0.06
        poly = np.vstack([free_pts[rng.integers(len(free_pts))], np.zeros((len(steps), 2))])
        poly[1:] = poly[0] + np.cumsum(steps, axis=0)
        dense = resample(poly, 0.001)
        sampled = np.maximum(signed_distance_brute(grid, dense), 0).min()
        got = field.polyline_clearance(poly)
        assert sampled - 0.001 <= got <= sampled + 1e-12
        assert got == pytest.approx(min(field.segment_clearance(a, b) for a, b in zip(poly[:-1], poly[1:])))
        values.append(got)
    assert sum(v > 0 for v in values) >= 10 and sum(v == 0 for v in values) >= 3
    # a long segment whose ends are far from the block and whose middle passes 5 cm below it
    data = np.zeros((60, 60), np.int8)
    data[20:40, 25:35] = 100            # x in [2.5, 3.5], y in [2.0, 4.0]
    block = DistanceField.build(OccupancyGrid(data, 0.1, (0.0, 0.0)), unknown_is_obstacle=False)
    assert block.polyline_clearance([[0.5, 1.95], [5.5, 1.95], [5.5, 5.5]]) == pytest.approx(0.05)
    assert block.polyline_clearance([[0.5, 1.95], [5.5, 2.05]]) == 0.0


# -- the seed search ---------------------------------------------------------------------
def random_queries(grid, checker, radius, count, rng):
    """Pairs of points with clearance >= radius by the test's own check; at least half of
    them with the straight segment blocked."""
    free = np.argwhere(grid.data == 0)
    blocked, open_ = [], []
    while len(blocked) < count // 2 + count % 2 or len(blocked) + len(open_) < count:
        cells = free[rng.integers(len(free), size=2)]   # uniform in the free cells
        p = grid.cell_centres(cells[:, 0], cells[:, 1]) + rng.uniform(-0.5, 0.5, (2, 2)) * grid.resolution
        if not checker.clear(p, radius).all():
            continue
        straight_ok = checker.clear(resample(p, 0.01), radius).all()
        (open_ if straight_ok else blocked).append(p)
    need_open = count - len(blocked)
    return blocked + open_[:max(need_open, 0)]


@pytest.mark.parametrize("name", ["tb3_sandbox", "depot"])
def test_seed_paths_on_real_maps_keep_the_clearance(name):
    grid = load_map(os.path.join(MAPS, f"{name}.yaml"))
    field = DistanceField.build(grid)
    radius = 0.25                       # a 0.2 m footprint and 5 cm clearance
    search = SeedSearch(field, radius)
    checker = ObstacleChecker(grid)
    rng = np.random.default_rng(11)
    found = bounded = 0
    # the test's own shortest 8-connected paths over the cells the search may use
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    trav = search.traversable
    h, w = trav.shape
    ids = np.arange(h * w).reshape(h, w)
    edges = []
    for di, dj, cost in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2))):
        a = ids[:h - di, max(-dj, 0):w - max(dj, 0)]
        b = ids[di:, max(dj, 0):w - max(-dj, 0)]
        ok = trav.ravel()[a] & trav.ravel()[b]
        edges.append((a[ok], b[ok], np.full(int(ok.sum()), cost * grid.resolution)))
    rows, cols, costs = (np.concatenate(x) for x in zip(*edges))
    graph = coo_matrix((costs, (rows, cols)), shape=(h * w, h * w)).tocsr()
    for start, goal in random_queries(grid, checker, radius, 20, rng):
        try:
            path = search.find(start, goal)
        except NoPath as exc:       # a start in a pocket of the map, closed or narrow
            assert exc.status == "no path" and ("different free regions" in exc.reason
                                                or "joined only through passages narrower" in exc.reason)
            lab, _ = ndimage.label(search.traversable, structure=np.ones((3, 3)))
            continue
        found += 1
        assert_allclose(path.points[0], start)
        assert_allclose(path.points[-1], goal)
        seg = np.diff(path.points, axis=0)
        assert path.length == pytest.approx(np.hypot(seg[:, 0], seg[:, 1]).sum())
        assert path.length >= np.hypot(*(goal - start)) - 1e-12
        (si, sj), (gi, gj) = (np.floor((p[::-1] - grid.origin[::-1]) / grid.resolution).astype(int)
                              for p in (start, goal))
        if trav[si, sj] and trav[gi, gj]:  # no legs: within the A* weight of the shortest
            shortest = dijkstra(graph, indices=si * w + sj, directed=False)[gi * w + gj]
            assert path.length <= search.heuristic_weight * shortest + 1.5 * grid.resolution
            bounded += 1
        dense = resample(path.points, 0.01)
        assert checker.clear(dense, radius).all(), "a seed path comes closer than the radius"
        pts, headings = path.sample(50)
        assert_allclose(pts[0], start) and assert_allclose(pts[-1], goal)
        assert headings.shape == (50,)
    assert found >= 15
    assert bounded >= 10


def test_dijkstras_grid_graph_is_the_8_connected_graph_of_the_traversable_cells():
    from vi_planner.maps.search import _grid_graph

    rng = np.random.default_rng(5)
    trav = rng.random((23, 31)) < 0.7
    graph, ids, cells = _grid_graph(trav)
    assert_allclose(trav.nonzero(), cells.T)
    assert (ids[trav] == np.arange(len(cells))).all() and (ids[~trav] == -1).all()
    want = np.zeros((len(cells), len(cells)))   # by hand: every pair of neighbouring cells
    for a, (i, j) in enumerate(cells):
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ii, jj = i + di, j + dj
                if (di or dj) and 0 <= ii < 23 and 0 <= jj < 31 and trav[ii, jj]:
                    want[a, ids[ii, jj]] = math.hypot(di, dj)
    got = graph.toarray()
    assert_allclose(got + got.T, want)          # one edge per pair, Dijkstra runs undirected
    assert (np.triu(got, 1) == got).all()


def test_seed_path_uses_a_gap_only_when_it_is_wide_enough():
    data = np.zeros((60, 60), np.int8)
    data[:, 30] = 100                   # a wall at x in [3.0, 3.1)
    data[26:34, 30] = 0                 # a gap 0.8 m wide, y in [2.6, 3.4)
    grid = OccupancyGrid(data, 0.1, (0.0, 0.0))
    field = DistanceField.build(grid)
    start, goal = (1.0, 1.0), (5.0, 1.0)
    path = SeedSearch(field, 0.25).find(start, goal)
    dense = resample(path.points, 0.01)
    assert ObstacleChecker(grid).clear(dense, 0.25).all()
    crossing = dense[np.argmin(np.abs(dense[:, 0] - 3.05))]
    assert 2.85 <= crossing[1] <= 3.15  # through the gap, 0.25 m from its lower edge or more
    with pytest.raises(NoPath) as info:  # a disc of 0.82 m does not fit through 0.8 m
        SeedSearch(field, 0.41).find(start, goal)
    assert info.value.status == "no path"
    assert "different free regions for a clearance of 0.410 m" in str(info.value)
    assert isinstance(info.value, PlanningError)
    # A disc of 0.76 m fits through 0.8 m, but no cell of 0.1 m whose whole square keeps
    # 0.38 m lies in the gap (that needs 2 x 0.38 + 0.1 = 0.86 m): the message says so.
    assert DistanceField.build(grid).point_clearance([(3.05, 3.0)])[0] >= 0.38
    with pytest.raises(NoPath) as info:
        SeedSearch(field, 0.38).find(start, goal)
    assert "joined only through passages narrower than 2 x 0.380 m + one cell (0.1 m)" in str(info.value)
    assert "finer resolution" in str(info.value)


def test_seed_search_parameters_are_checked():
    field = DistanceField.build(OccupancyGrid(np.zeros((5, 5), np.int8), 0.1, (0, 0)))
    with pytest.raises(InvalidRequest, match="radius: -0.1 must be"):
        SeedSearch(field, -0.1)
    with pytest.raises(InvalidRequest, match="heuristic_weight: 0.5 must be >= 1"):
        SeedSearch(field, 0.1, heuristic_weight=0.5)
    with pytest.raises(InvalidRequest, match="start: .*two finite numbers"):
        SeedSearch(field, 0.1).find((float("nan"), 0.2), (0.3, 0.3))


def test_seed_search_refuses_points_in_collision_with_their_clearance():
    data = np.zeros((40, 40), np.int8)
    data[10:20, 10:20] = 100
    grid = OccupancyGrid(data, 0.1, (0.0, 0.0))
    search = SeedSearch(DistanceField.build(grid), 0.2)
    with pytest.raises(InvalidRequest) as info:
        search.find((1.5, 0.9), (3.5, 3.5))       # 0.1 m below the block
    assert info.value.field == "start"
    assert "clearance 0.100 m" in str(info.value) and "needs 0.200 m" in str(info.value)
    with pytest.raises(InvalidRequest) as info:
        search.find((0.5, 3.5), (1.5, 1.5))       # inside the block
    assert info.value.field == "goal" and "inside an obstacle" in str(info.value)
    with pytest.raises(InvalidRequest, match="start: .* outside the map"):
        search.find((-1.0, 0.5), (3.5, 3.5))
    # a start 0.23 m from the block, in a cell that is not clear as a whole: the exact
    # leg check still lets it out, and the path keeps 0.2 m
    path = find_seed_path(search.field, (1.5, 0.77), (1.5, 2.3), 0.2)
    assert ObstacleChecker(grid).clear(resample(path.points, 0.005), 0.2).all()


def test_shortcuts_pull_tight_around_a_corner_without_cutting_it():
    data = np.zeros((60, 60), np.int8)
    data[20:40, 25:35] = 100            # a block x in [2.5, 3.5], y in [2.0, 4.0]
    grid = OccupancyGrid(data, 0.1, (0.0, 0.0))
    radius = 0.3
    path = SeedSearch(DistanceField.build(grid), radius).find((1.0, 3.0), (5.0, 3.0))
    dense = resample(path.points, 0.002)
    checker = ObstacleChecker(grid)
    assert checker.clear(dense, radius).all()
    # the path hugs the block: vertices sit at cell centres, so its smallest clearance is
    # within half a cell (and a little) of the radius
    assert not checker.clear(dense, radius + 0.06).all()
    assert len(path.points) <= 5


def test_a_line_one_centimetre_too_close_is_not_taken():
    data = np.zeros((60, 60), np.int8)
    data[20:40, 25:35] = 100            # a block x in [2.5, 3.5], y in [2.0, 4.0]
    grid = OccupancyGrid(data, 0.1, (0.0, 0.0))
    radius = 0.32
    start, goal = np.array([1.0, 1.69]), np.array([5.0, 1.69])  # the line keeps 0.31 m
    checker = ObstacleChecker(grid)
    assert not checker.clear(resample(np.array([start, goal]), 0.01), radius).all()
    path = SeedSearch(DistanceField.build(grid), radius).find(start, goal)
    assert len(path.points) > 2
    assert checker.clear(resample(path.points, 0.005), radius).all()


@pytest.mark.slow
def test_benchmark_script_runs_and_writes_its_json(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, os.path.join(root, "benchmarks", "maps.py"), "--quick",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=300,
                         cwd=root)
    assert out.returncode == 0, out.stderr
    res = json.loads((tmp_path / "maps.json").read_text())
    assert res["field"]["grid"]["cells"] == 1674 * 1006
    for key in ("baseline_edt_ms", "transform_ms", "transform_cpu_ms", "spline_prefilter_ms",
                "casadi_function_ms", "search_preparation_ms"):
        assert res["field"][key]["n"] >= 1 and res["field"][key]["median"] > 0
    assert [s["map"] for s in res["search"]] == ["tb3_sandbox", "depot"]
    for s in res["search"]:
        assert s["queries"] == 20 and s["find_ms"]["n"] == 20
    assert "transform (mask + EDT)" in out.stdout


def test_a_map_image_too_large_for_the_memory_is_refused_before_it_is_read(tmp_path):
    """The image's size is read from its header; a map whose reading and preparation
    would need more than the memory available is a MapError naming both, before its
    pixels are read (the available memory is injected; the default reads MemAvailable)."""
    from vi_planner.maps import memory

    image = tmp_path / "big.pgm"
    image.write_bytes(b"P5\n# a comment\n3000 2000\n255\n" + bytes(3000 * 2000))
    yaml = tmp_path / "big.yaml"
    yaml.write_text("image: big.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    need = 3000 * 2000 * memory.PREPARE_BYTES_PER_CELL
    with pytest.raises(MapError) as err:
        load_map(str(yaml), available=lambda: need // 2)
    assert err.value.field == "image" and "3000x2000 cells would need about 0.894 GiB" in str(err.value)
    assert "use a smaller map or a coarser resolution" in str(err.value)
    assert load_map(str(yaml), available=lambda: need).width == 3000
    # a header claiming more pixels than the data holds is the data's error, whatever the memory
    image.write_bytes(b"P5 200000 200000 255\n" + bytes(16))
    for available in (lambda: None, memory.available_memory):
        with pytest.raises(MapError) as err:
            load_map(str(yaml), available=available)
        assert "PGM data holds 16 bytes" in str(err.value)
    with open(image, "r+b") as f:  # (a sparse file of the size the header says)
        f.truncate(21 + 200000 * 200000)
    with pytest.raises(MapError) as err:
        load_map(str(yaml))  # (this machine: 4e10 cells do not fit)
    assert "200000x200000 cells would need" in str(err.value)


def test_the_cli_refuses_a_map_too_large_in_one_line(tmp_path):
    image = tmp_path / "huge.pgm"
    with open(image, "wb") as f:  # (a sparse file: the header is read, not the pixels)
        f.write(b"P5 300000 300000 255\n")
        f.truncate(21 + 300000 * 300000)
    (tmp_path / "huge.yaml").write_text("image: huge.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\n"
                                        "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    run = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle",
                          "--map", str(tmp_path / "huge.yaml"), "--start", "1,1,0", "--goal", "2,1,0"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "300000x300000 cells would need" in run.stderr


def test_scalars_yaml_cpp_reads_as_text_are_read_as_text(tmp_path):
    """map_server's yaml-cpp reads every scalar as the text written: ``image: 2020`` names
    the file "2020", and ``mode: off`` is the (unknown) mode "off", not PyYAML's int and
    bool."""
    (tmp_path / "2020").write_bytes(b"P5 4 3 255\n" + bytes([254] * 12))
    base = "resolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    (tmp_path / "year.yaml").write_text("image: 2020\n" + base)
    grid = load_map(str(tmp_path / "year.yaml"))
    assert (grid.width, grid.height) == (4, 3) and (grid.data == 0).all()
    (tmp_path / "off.yaml").write_text("image: 2020\nmode: off\n" + base)
    with pytest.raises(MapError) as err:
        load_map(str(tmp_path / "off.yaml"))
    assert err.value.field == "mode" and "'off' is not one of trinary, scale, raw" in str(err.value)
