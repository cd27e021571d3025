"""Hostile map files and requests: what a map_server YAML may hold that the project had
not met, and requests at the edges of what planning in a map takes.  Each case is one
clear error (a MapError naming the file and the key, one line with exit code 2 from the
CLI) or a plan that the test checks itself; never a traceback."""
import subprocess
import sys
from pathlib import Path

import pytest

from vi_planner.core import InvalidRequest
from vi_planner.maps import MapError, load_map

ROOT = Path(__file__).resolve().parents[1]
KEYS = "resolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def write_map(folder: Path, text: str, name: str = "map.yaml") -> Path:
    """A 3 x 3 free map image m.pgm in ``folder`` and the YAML ``text`` next to it."""
    (folder / "m.pgm").write_bytes(b"P5\n3 3\n255\n" + bytes([254] * 9))
    path = folder / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, field, words", [
    # an integer beyond the doubles (yaml-cpp's as<double> cannot read it either)
    ("image: m.pgm\nresolution: 0.1\norigin: [1" + "0" * 400 + ", 0, 0]\nnegate: 0\n"
     "occupied_thresh: 0.65\nfree_thresh: 0.196\n", "origin", "finite numbers"),
    ("image: m.pgm\nresolution: -1" + "0" * 400 + "\norigin: [0, 0, 0]\nnegate: 0\n"
     "occupied_thresh: 0.65\nfree_thresh: 0.196\n", "resolution", "not finite"),
    # nested deeper than the YAML reader's recursion
    ("image: m.pgm\n" + KEYS + "extra: " + "[" * 3000 + "]" * 3000 + "\n", "map_yaml", "nested too deeply"),
    # a tagged value PyYAML cannot construct
    ("image: m.pgm\n" + KEYS + "extra: !!float abc\n", "map_yaml", "not valid YAML"),
    ("image: m.pgm\n" + KEYS + "extra: !!int 12abc\n", "map_yaml", "not valid YAML"),
])
def test_unreadable_yaml_values_are_a_map_error_naming_the_key(tmp_path, text, field, words):
    path = write_map(tmp_path, text)
    with pytest.raises(MapError) as info:
        load_map(str(path))
    assert info.value.field == field and words in str(info.value)
    assert isinstance(info.value, InvalidRequest)


def test_a_date_that_is_no_date_in_a_key_map_server_ignores_is_read(tmp_path):
    # yaml-cpp reads scalars as text: an extra key's value is never converted, so
    # map_server loads this map; PyYAML's date resolver would raise ValueError.
    path = write_map(tmp_path, "image: m.pgm\n" + KEYS + "saved: 2001-02-30\nstamp: 2026-13-45 25:61:00\n")
    grid = load_map(str(path))
    assert grid.data.tolist() == [[0] * 3] * 3 and grid.resolution == 0.1


def test_an_image_named_like_a_date_is_a_file_name(tmp_path):
    (tmp_path / "2001-01-01").write_bytes(b"P5\n1 2\n255\n\x00\xfe")
    (tmp_path / "map.yaml").write_text("image: 2001-01-01\n" + KEYS)
    assert load_map(str(tmp_path / "map.yaml")).data.tolist() == [[0], [100]]


@pytest.mark.parametrize("extra", [
    "origin: [1" + "0" * 400 + ", 0, 0]\n",
    "extra: " + "[" * 3000 + "]" * 3000 + "\n",
    "extra: !!float abc\n",
])
def test_the_cli_says_a_bad_map_file_in_one_line(tmp_path, extra):
    text = "image: m.pgm\n" + "".join(line + "\n" for line in KEYS.splitlines()
                                       if not (extra.startswith("origin") and line.startswith("origin")))
    path = write_map(tmp_path, text + extra)
    out = subprocess.run([sys.executable, "-m", "vi_planner.tools.cli", "plan", "--system", "unicycle",
                          "--map", str(path), "--start", "0.15,0.15,0", "--goal", "0.16,0.15,0"],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "Traceback" not in out.stderr
