"""Binary PCD reader and writer for NAVSIM's merged LiDAR clouds.

Reader rules follow nuPlan's ``LidarPointCloud.from_buffer(buf, "pcd")`` (navsim-interface.md §4.3): header
lines ``VERSION FIELDS SIZE TYPE COUNT WIDTH HEIGHT VIEWPOINT POINTS DATA`` (``#`` comments skipped), every
COUNT must be 1, DATA must be ``binary``, records use a structured dtype from TYPE (I/U/F) and SIZE (bytes),
and the fields ``x y z intensity ring lidar_info`` are returned as a ``(6, N)`` float32 array.
"""
from __future__ import annotations

import io
import os
from typing import BinaryIO, Dict, List, Union

import numpy as np

from navsim_ext.common.errors import DataError, MissingDataError

PCD_FIELDS = ("x", "y", "z", "intensity", "ring", "lidar_info")
_REQUIRED_HEADER_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_TYPE_CODES = {"I": "i", "U": "u", "F": "f"}


def _parse_header(lines: List[str], source: str) -> Dict[str, List[str]]:
    header: Dict[str, List[str]] = {}
    for line in lines:
        if line.startswith("#") or len(line) < 2:
            continue
        key, _, value = line.partition(" ")
        header[key] = value.split()
    missing = [k for k in _REQUIRED_HEADER_KEYS if k not in header]
    if missing:
        raise DataError(f"PCD {source}: header lacks {missing}")
    if header["DATA"] != ["binary"]:
        raise DataError(f"PCD {source}: only DATA binary is supported, got DATA {' '.join(header['DATA'])}")
    if any(c != "1" for c in header["COUNT"]):
        raise DataError(f"PCD {source}: every COUNT must be 1, got {header['COUNT']}")
    n_fields = len(header["FIELDS"])
    if not (len(header["SIZE"]) == len(header["TYPE"]) == len(header["COUNT"]) == n_fields):
        raise DataError(f"PCD {source}: FIELDS/SIZE/TYPE/COUNT have different lengths")
    return header


def _record_dtype(header: Dict[str, List[str]], source: str) -> np.dtype:
    parts = []
    for name, size, type_code in zip(header["FIELDS"], header["SIZE"], header["TYPE"]):
        if type_code not in _TYPE_CODES:
            raise DataError(f"PCD {source}: field {name} has unknown TYPE {type_code!r} (expected I, U or F)")
        parts.append((name, f"<{_TYPE_CODES[type_code]}{int(size)}"))
    return np.dtype(parts)


def read_pcd_buffer(stream: BinaryIO, source: str = "<buffer>") -> np.ndarray:
    """Parse a binary PCD from a byte stream. Returns ``(6, N)`` float32 (x, y, z, intensity, ring, lidar_info)."""
    lines: List[str] = []
    while True:
        raw = stream.readline()
        if not raw:
            raise DataError(f"PCD {source}: header ended before a DATA line")
        try:
            line = raw.decode("utf-8").strip()
        except UnicodeDecodeError as err:
            raise DataError(f"PCD {source}: header is not text ({err})") from err
        lines.append(line)
        if line.startswith("DATA"):
            break
    header = _parse_header(lines, source)
    dtype = _record_dtype(header, source)
    num_points = int(header["POINTS"][0])
    payload = stream.read(num_points * dtype.itemsize)
    if len(payload) != num_points * dtype.itemsize:
        raise DataError(
            f"PCD {source}: header says {num_points} points ({num_points * dtype.itemsize} bytes) "
            f"but only {len(payload)} bytes follow"
        )
    records = np.frombuffer(payload, dtype=dtype, count=num_points)
    missing = [f for f in PCD_FIELDS if f not in records.dtype.names]
    if missing:
        raise DataError(f"PCD {source}: fields {missing} missing (has {list(records.dtype.names)})")
    return np.stack([records[f].astype(np.float32) for f in PCD_FIELDS], axis=0)


def read_pcd(path: Union[str, os.PathLike]) -> np.ndarray:
    """Read a binary PCD file into a ``(6, N)`` float32 array (NAVSIM's ``Lidar.lidar_pc`` layout)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise MissingDataError(f"LiDAR file not found: {path}")
    with open(path, "rb") as handle:
        return read_pcd_buffer(io.BytesIO(handle.read()), source=path)


def pcd_bytes(points: np.ndarray) -> bytes:
    """Encode a ``(6, N)`` cloud as binary PCD bytes (all six fields float32, one record per point)."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[0] != len(PCD_FIELDS):
        raise ValueError(f"points must have shape (6, N) = {PCD_FIELDS} x N, got {points.shape}")
    num_points = points.shape[1]
    header = "\n".join(
        [
            "# .PCD v0.7 - Point Cloud Data file format",
            "VERSION 0.7",
            "FIELDS " + " ".join(PCD_FIELDS),
            "SIZE " + " ".join(["4"] * len(PCD_FIELDS)),
            "TYPE " + " ".join(["F"] * len(PCD_FIELDS)),
            "COUNT " + " ".join(["1"] * len(PCD_FIELDS)),
            f"WIDTH {num_points}",
            "HEIGHT 1",
            "VIEWPOINT 0 0 0 1 0 0 0",
            f"POINTS {num_points}",
            "DATA binary",
        ]
    )
    # (6, N) -> (N, 6) row-major little-endian float32 records
    body = np.ascontiguousarray(points.T, dtype="<f4").tobytes()
    return header.encode("utf-8") + b"\n" + body


def write_pcd(path: Union[str, os.PathLike], points: np.ndarray) -> None:
    """Write a ``(6, N)`` cloud to ``path`` as binary PCD (parent folders are created)."""
    data = pcd_bytes(points)
    parent = os.path.dirname(os.fspath(path))
    if parent:
        os.makedirs(parent, exist_ok=True)
    with open(path, "wb") as handle:
        handle.write(data)
