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
