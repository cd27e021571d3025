"""Map files as map_server reads them, in the cases its readers (yaml-cpp, GraphicsMagick)
and Python's differ: numbers in the YAML file, PGM files with comments and odd headers.
No ROS."""
import numpy as np
import pytest

from test_maps import write_pgm
from vi_planner.maps import MapError, load_map

BASE = {"image": "m.pgm", "resolution": "0.1", "origin": "[1.0, -2.0, 0.0]", "negate": "0",
        "occupied_thresh": "0.65", "free_thresh": "0.196"}


def yaml_file(path, **fields):
    """A map YAML file with the fields written as given (the text, not a YAML dump)."""
    doc = {**BASE, **fields}
    path.write_text("".join(f"{k}: {v}\n" for k, v in doc.items()))
    return str(path)


def test_numbers_are_read_as_yaml_cpp_reads_their_text(tmp_path):
    """yaml-cpp's as<double> reads decimal text only (a C++ stream; checked with
    libstdc++): ``010`` is 10, where PyYAML's YAML 1.1 reads the octal 8; ``0x10``,
    ``1_000``, ``1:30`` and ``0b1`` (PyYAML's 16, 1000, 90 and 1) make map_server refuse
    the file.  as<int> (negate) takes 0x and 0 prefixes, and ``08`` is no integer."""
    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    path = tmp_path / "map.yaml"
    grid = load_map(yaml_file(path, resolution="010", origin="[010, -007, 0]"))
    assert grid.resolution == 10.0 and grid.origin == (10.0, -7.0)
    for text in ("0x10", "1_000", "1:30", "0b1", "' 0.1'"):
        with pytest.raises(MapError) as err:
            load_map(yaml_file(path, resolution=text))
        assert err.value.field == "resolution" and "is not a number as map_server reads it" in str(err.value)
    with pytest.raises(MapError) as err:
        load_map(yaml_file(path, origin="[0x10, 0, 0]"))
    assert err.value.field == "origin" and "[0x10, 0, 0] needs 3 finite numbers" in str(err.value)
    with pytest.raises(MapError) as err:
        load_map(yaml_file(path, free_thresh="0_1"))
    assert err.value.field == "free_thresh"
    assert load_map(yaml_file(path, negate="0x1")).data.tolist() == [[0, 100]]  # negate: black is free
    assert load_map(yaml_file(path, negate="00")).data.tolist() == [[100, 0]]
    with pytest.raises(MapError) as err:
        load_map(yaml_file(path, negate="08"))
    assert err.value.field == "negate" and "'08' is neither an integer nor a boolean" in str(err.value)


def test_p2_data_with_comments_reads_as_graphicsmagick_reads_it(tmp_path):
    """GraphicsMagick (map_server's reader) skips a comment in P2 data, from a "#" to the
    end of its line (CR or LF), also one holding digits; a "#" right after a value's
    digits only ends that value (checked with gm convert 1.3.40)."""
    pixels = [[0, 254, 205], [100, 255, 0]]
    write_pgm(tmp_path / "plain.pgm", pixels, ascii=True)
    want = load_map(yaml_file(tmp_path / "plain.yaml", image="plain.pgm")).data
    assert want.tolist() == [[-1, 0, 100], [100, 0, -1]]
    for body in (b"0 254 205 # 7 in a comment\n100 255 0\n", b"0 254 205\n#7\r100 255 0 # the end",
                 b"# first 1 2 3\n0 254 205#\n100 255 0\n"):
        (tmp_path / "m.pgm").write_bytes(b"P2\n# header\n3 2\n255\n" + body)
        assert load_map(yaml_file(tmp_path / "map.yaml")).data.tolist() == want.tolist(), body


def test_a_pgm_header_that_lies_about_the_size_is_refused_as_such(tmp_path):
    """A P5 header announcing more pixels than the file holds is refused saying the file
    is truncated or its header wrong, before its size is weighed against the memory
    (3e6 x 2e6 cells were refused as too large for the memory, as if the map were real)."""
    for header in (b"P5\n3000000 2000000\n255\n", b"P5\n3 2\n65535\n", b"P5\n3 2\n255"):
        (tmp_path / "m.pgm").write_bytes(header + bytes(6 if header.endswith(b"\n") else 0))
        with pytest.raises(MapError) as err:
            load_map(yaml_file(tmp_path / "map.yaml"))
        assert err.value.field == "image"
        assert "the file is truncated or its header's size is wrong" in str(err.value), str(err.value)
        assert "-1 bytes" not in str(err.value)


def test_an_empty_or_unknown_or_damaged_image_says_what_it_is(tmp_path):
    pytest.importorskip("PIL")
    (tmp_path / "m.pgm").write_bytes(b"")
    with pytest.raises(MapError, match="image: the file is empty"):
        load_map(yaml_file(tmp_path / "map.yaml"))
    (tmp_path / "m.pgm").write_bytes(b"P7\nWIDTH 1\nHEIGHT 1\nDEPTH 1\nMAXVAL 255\nENDHDR\n\x00")
    with pytest.raises(MapError, match="image: is not an image format this reader knows .*save the map as PGM or PNG"):
        load_map(yaml_file(tmp_path / "map.yaml"))
    (tmp_path / "m.pgm").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00")
    with pytest.raises(MapError, match="image: is a truncated or damaged PNG"):
        load_map(yaml_file(tmp_path / "map.yaml"))


def test_a_map_beyond_the_numbers_or_too_far_for_its_cells_is_refused_naming_the_field(tmp_path):
    """A map whose far corner overflows (cells of 1e307 m, an origin of 1.7e308) ended the
    CLI in an OverflowError traceback (the map's centre); one 1e20 m from its frame's
    origin, where doubles are 16 km apart, loaded and refused every start as outside
    the map x [1e20, 1e20).  Both are the map file's errors now."""
    import subprocess
    import sys

    write_pgm(tmp_path / "m.pgm", np.full((20, 20), 254))
    cases = {"resolution": dict(resolution="1e307"), "origin": dict(origin="[1.7e308, 0, 0]")}
    for field, fields in cases.items():
        with pytest.raises(MapError) as err:
            load_map(yaml_file(tmp_path / "map.yaml", **fields))
        assert err.value.field == field and "reach beyond the largest number" in str(err.value)
        assert err.value.source == str(tmp_path / "map.yaml")
    with pytest.raises(MapError) as err:
        load_map(yaml_file(tmp_path / "map.yaml", origin="[1e20, 0, 0]"))
    assert err.value.field == "origin" and "the map lies 1e+20 m from its frame's origin" in str(err.value)
    assert load_map(yaml_file(tmp_path / "map.yaml", origin="[1e9, -1e9, 0]")).origin == (1e9, -1e9)
    run = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle", "--map",
                          yaml_file(tmp_path / "map.yaml", resolution="1e307"), "--start", "1,1,0", "--goal", "2,1,0"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "resolution: 20x20 cells of 1e+307 m" in run.stderr


def test_a_map_wider_than_the_planner_supports_says_so_not_that_the_model_varies():
    """A map of 384 cells of 1e6 m is 3.84e8 m wide: for the unicycle (translation
    invariant in x and y) the message blamed its model ("not translation-invariant in x
    (its translation_symmetries: x, y)"); it names the map's size and resolution."""
    from vi_planner.core import BoundaryState, InvalidRequest, Planner, get_system
    from vi_planner.maps import OccupancyGrid
    from vi_planner.maps.planning import MapPlanner, MapSettings, PreparedMap

    prepared = PreparedMap(OccupancyGrid(np.zeros((8, 384), np.int8), 1e6, (0.0, 0.0)))
    mp = MapPlanner(Planner(get_system("unicycle"), 20), prepared)
    with pytest.raises(InvalidRequest) as err:
        mp.plan(BoundaryState([1e8, 1e6, 0.0]), BoundaryState([2e8, 1e6, 0.0]), 10.0, MapSettings())
    assert err.value.field == "map"
    assert "is 3.84e+08 m long along x (384 cells of 1e+06 m)" in str(err.value)
    assert "check the map's resolution" in str(err.value) and "translation-invariant" not in str(err.value)


def test_a_yaml_file_in_latin_1_or_utf_16_reads_as_yaml_cpp_reads_it(tmp_path):
    """yaml-cpp passes bytes that are no UTF-8 through (a Latin-1 comment, or a file name
    in Latin-1 bytes) and reads UTF-16 and UTF-32 with a byte order mark; such files were
    refused as "not a UTF-8 text file (an image?)"."""
    import os

    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    body = "".join(f"{k}: {v}\n" for k, v in BASE.items())
    (tmp_path / "latin1.yaml").write_bytes("# Karte f\u00fcr Halle 3\n".encode("latin-1") + body.encode())
    (tmp_path / "utf16.yaml").write_text(body, encoding="utf-16")     # (with its BOM)
    (tmp_path / "utf32.yaml").write_text(body, encoding="utf-32")
    for name in ("latin1", "utf16", "utf32"):
        assert load_map(str(tmp_path / f"{name}.yaml")).data.tolist() == [[100, 0]], name
    name = b"karte_f\xfcr.pgm"  # (a file name in Latin-1 bytes, not UTF-8)
    os.rename(tmp_path / "m.pgm", os.path.join(os.fsencode(tmp_path), name))
    (tmp_path / "named.yaml").write_bytes(body.replace("m.pgm", "@").encode().replace(b"@", name))
    assert load_map(str(tmp_path / "named.yaml")).data.tolist() == [[100, 0]]


def test_a_key_given_twice_or_only_through_a_merge_key_is_refused(tmp_path):
    """Jazzy's yaml-cpp (0.8) reads the first of two equal keys (later releases refuse the
    file), PyYAML the last: resolution 0.1 then 0.5 was a map of 0.5 m cells here and of
    0.1 m cells in map_server.  yaml-cpp has no merge keys (<<): map_server misses a key
    given only through one, which PyYAML merged in."""
    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    path = tmp_path / "map.yaml"
    path.write_text("".join(f"{k}: {v}\n" for k, v in BASE.items()) + "resolution: 0.5\n")
    with pytest.raises(MapError) as err:
        load_map(str(path))
    assert err.value.field == "resolution" and "is given twice (lines 2 and 7)" in str(err.value)
    path.write_text("defaults: &d {negate: 0, occupied_thresh: 0.65, free_thresh: 0.196}\n<<: *d\n"
                    "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    with pytest.raises(MapError) as err:
        load_map(str(path))
    assert err.value.field == "negate" and "only through a YAML merge key" in str(err.value)
    path.write_text("r: &r 0.1\n" + "".join(f"{k}: {v}\n" for k, v in {**BASE, "resolution": "*r"}.items()))
    assert load_map(str(path)).resolution == 0.1  # (an alias is read, as yaml-cpp reads it)


def png_header_only(path, width, height):
    """A grey 8-bit PNG whose header says width x height (its data is a stub: the size is
    read from the header, and a map too large is refused before its pixels are)."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\x00")) + chunk(b"IEND", b""))


def test_a_png_of_many_pixels_is_weighed_against_the_memory_without_a_warning(tmp_path):
    """Above 89 M pixels Pillow warns (DecompressionBombWarning: a second line on the
    CLI's stderr, or, as an error, "cannot read the image"), above 179 M it refuses
    ("could be decompression bomb DOS attack"): the map's size is weighed against the
    memory instead, and a refusal says to use a smaller map."""
    import warnings

    pytest.importorskip("PIL")
    png_header_only(tmp_path / "m.png", 9500, 9500)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(MapError) as err:
            load_map(yaml_file(tmp_path / "map.yaml", image="m.png"), available=lambda: 10**9)
    assert "9500x9500 cells would need about" in str(err.value)
    png_header_only(tmp_path / "m.png", 14000, 14000)
    with pytest.raises(MapError) as err:
        load_map(yaml_file(tmp_path / "map.yaml", image="m.png"))
    assert err.value.field == "image" and "use a smaller map or a coarser resolution" in str(err.value)
    assert "pixels, more than Pillow reads" in str(err.value)


def test_an_image_name_with_a_line_break_is_named_on_one_line(tmp_path):
    """A block scalar keeps its final line break (``image: >`` then the name): map_server
    looks for "m.pgm\\n" and fails, and so do we, but the message named the file with the
    break in it: two lines on the CLI's stderr."""
    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    with pytest.raises(MapError) as err:
        load_map(yaml_file(tmp_path / "map.yaml", image=">\n  m.pgm"))
    assert err.value.field == "image" and "file not found" in str(err.value)
    assert "\n" not in str(err.value) and "m.pgm\\n" in str(err.value)


def test_a_damaged_tiff_is_one_refusal_without_pillows_warnings(tmp_path):
    """Pillow warns about damaged TIFF tags ("Tag data larger than file"), lines on the
    CLI's stderr around its one-line refusal; they are silenced while it reads a map."""
    import warnings

    Image = pytest.importorskip("PIL.Image")
    Image.fromarray(np.array([[0, 254, 205], [100, 255, 0]], np.uint8)).save(tmp_path / "m.tif")
    data = bytearray((tmp_path / "m.tif").read_bytes())
    data[14:18] = b"\xff\xff\xff\xff"   # (the first tag's count: far more data than the file holds)
    (tmp_path / "m.tif").write_bytes(bytes(data))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with pytest.raises(MapError) as err:
            load_map(yaml_file(tmp_path / "map.yaml", image="m.tif"))
    assert err.value.field == "image"
    assert [str(w.message) for w in caught] == []


def test_a_fifo_a_device_or_a_huge_file_as_the_map_file_is_refused_without_a_hang(tmp_path):
    """A FIFO as the map YAML blocked the read for ever (a node's map parameter, the CLI's
    --map); a device or a file of many megabytes is no map YAML either."""
    import os

    fifo = tmp_path / "map.yaml"
    os.mkfifo(fifo)
    for path, words in ((str(fifo), "is not a regular file"), ("/dev/zero", "is not a regular file"),
                        (str(tmp_path), "is not a regular file")):
        with pytest.raises(MapError) as err:
            load_map(path)
        assert err.value.field == "map_yaml" and words in str(err.value), str(err.value)
        assert "is not valid YAML" not in str(err.value)
    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:
        f.write(b"image: m.pgm\n# " + b"x" * (17 * 2**20) + b"\n")
    with pytest.raises(MapError, match="map_yaml: is larger than 16 MiB"):
        load_map(str(big))
    write_pgm(tmp_path / "m.pgm", [[0, 255]])
    os.mkfifo(tmp_path / "image.pgm")
    with pytest.raises(MapError, match="image: is not a regular file"):
        load_map(yaml_file(tmp_path / "ok.yaml", image="image.pgm"))


def test_a_p5_file_is_read_to_its_last_sample_not_to_its_end(tmp_path):
    """Bytes after a P5 file's samples were read too (the whole file, 200 MB here, for
    6 pixels), past the memory check, which weighs the header's size."""
    import tracemalloc

    with open(tmp_path / "m.pgm", "wb") as f:
        f.write(b"P5\n3 2\n255\n" + bytes([0, 254, 205, 100, 255, 0]))
        f.truncate(200 * 2**20)  # (a sparse tail)
    tracemalloc.start()
    try:
        grid = load_map(yaml_file(tmp_path / "map.yaml"))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert grid.data[::-1].tolist() == [[100, 0, -1], [-1, 0, 100]]
    assert peak < 20 * 2**20, f"{peak / 2**20:.0f} MiB allocated to read 6 pixels"
