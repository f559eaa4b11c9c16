"""Binary PCD reader/writer: NAVSIM's (6, N) layout and nuPlan's header rules (navsim-interface.md §4.3)."""
from __future__ import annotations

import numpy as np
import pytest

from navsim_ext.common.errors import DataError, MissingDataError
from navsim_ext.common.pcd import pcd_bytes, read_pcd, write_pcd


def _header(fields, sizes, types, n, data="binary", count=None, comment=True):
    count = count or ["1"] * len(fields)
    lines = (["# .PCD v0.7 - hand written"] if comment else []) + [
        "VERSION 0.7",
        "FIELDS " + " ".join(fields),
        "SIZE " + " ".join(map(str, sizes)),
        "TYPE " + " ".join(types),
        "COUNT " + " ".join(count),
        f"WIDTH {n}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {n}",
        f"DATA {data}",
    ]
    return ("\n".join(lines) + "\n").encode()


def test_round_trip_is_exact(tmp_path):
    points = np.random.default_rng(1).normal(size=(6, 37)).astype(np.float32)
    write_pcd(tmp_path / "a" / "b.pcd", points)
    loaded = read_pcd(tmp_path / "a" / "b.pcd")
    assert loaded.dtype == np.float32 and loaded.shape == (6, 37)
    np.testing.assert_array_equal(loaded, points)


def test_empty_cloud(tmp_path):
    write_pcd(tmp_path / "e.pcd", np.zeros((6, 0), np.float32))
    assert read_pcd(tmp_path / "e.pcd").shape == (6, 0)


def test_reads_mixed_types_extra_fields_and_any_field_order(tmp_path):
    # nuPlan-style record: float xyz, float intensity, uint16 ring, uint8 lidar_info, plus an extra float64 field
    fields = ["ring", "x", "y", "z", "intensity", "lidar_info", "timestamp"]
    dtype = np.dtype([("ring", "<u2"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                      ("lidar_info", "u1"), ("timestamp", "<f8")])
    records = np.zeros(2, dtype=dtype)
    records[0] = (7, 1.5, -2.0, 0.25, 10.0, 3, 123.0)
    records[1] = (63, -4.0, 8.0, 1.0, 255.0, 0, 456.0)
    blob = _header(fields, [2, 4, 4, 4, 4, 1, 8], ["U", "F", "F", "F", "F", "U", "F"], 2) + records.tobytes()
    (tmp_path / "m.pcd").write_bytes(blob)
    expected = np.array([[1.5, -4.0], [-2.0, 8.0], [0.25, 1.0], [10.0, 255.0], [7, 63], [3, 0]], np.float32)
    np.testing.assert_array_equal(read_pcd(tmp_path / "m.pcd"), expected)


def test_header_written_by_writer_follows_nuplan_layout():
    text = pcd_bytes(np.zeros((6, 3), np.float32)).split(b"DATA binary\n")[0].decode()
    keys = [line.split(" ")[0] for line in text.splitlines() if not line.startswith("#")]
    assert keys == ["VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS"]
    assert "FIELDS x y z intensity ring lidar_info" in text and "POINTS 3" in text


@pytest.mark.parametrize(
    "blob, message",
    [
        (_header(list("xyz") + ["intensity", "ring", "lidar_info"], [4] * 6, ["F"] * 6, 1, data="ascii"), "binary"),
        (_header(list("xyz") + ["intensity", "ring", "lidar_info"], [4] * 6, ["F"] * 6, 1,
                 count=["1", "1", "1", "1", "2", "1"]), "COUNT"),
        (_header(list("xyz") + ["intensity", "ring", "lidar_info"], [4] * 6, ["F"] * 6, 5) + b"\0" * 24, "bytes"),
        (_header(list("xyz") + ["intensity"], [4] * 4, ["F"] * 4, 1) + b"\0" * 16, "lidar_info"),
        (_header(list("xyz") + ["intensity", "ring", "lidar_info"], [4] * 6, ["F"] * 5 + ["Q"], 1), "TYPE"),
        (b"VERSION 0.7\nFIELDS x\n", "DATA"),
    ],
)
def test_bad_files_raise_naming_the_file(tmp_path, blob, message):
    path = tmp_path / "bad.pcd"
    path.write_bytes(blob)
    with pytest.raises(DataError) as info:
        read_pcd(path)
    assert str(path) in str(info.value) and message in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError) as info:
        read_pcd(tmp_path / "nope.pcd")
    assert isinstance(info.value, MissingDataError) and "nope.pcd" in str(info.value)


def test_writer_rejects_wrong_shape(tmp_path):
    with pytest.raises(ValueError, match=r"\(6, N\)"):
        write_pcd(tmp_path / "x.pcd", np.zeros((5, 3)))
