"""A minimal OGC GeoPackage writer on the standard library's sqlite3 (no GDAL): feature and attribute tables.

GeoPackage 1.2 is an SQLite file with three bookkeeping tables (``gpkg_spatial_ref_sys``, ``gpkg_contents``,
``gpkg_geometry_columns``) and one table per layer whose geometry column holds a GeoPackage binary: an 8-byte
header ("GP", version, flags, srs id), an optional envelope, then the geometry's WKB (OGC GeoPackage 1.2.1,
"GeoPackage Binary"). That is all nuPlan's map reader (pyogrio / GDAL) needs, so exporting a map needs no GIS stack; reading
one back is :func:`read_gpkg_layer`. No spatial index is written (readers that want one build it).
"""
from __future__ import annotations

import os
import sqlite3
import struct
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import shapely

GPKG_APPLICATION_ID = 0x47504B47  # "GPKG"
GPKG_USER_VERSION = 10200  # 1.2.0
FIXED_TIMESTAMP = "2000-01-01T00:00:00.000Z"  # last_change: fixed, so an export does not depend on the wall clock
SQL_TYPES = {int: "INTEGER", float: "REAL", str: "TEXT"}


@dataclass(frozen=True)
class SpatialReference:
    srs_id: int
    name: str
    organization: str
    code: int
    wkt: str


@dataclass
class Layer:
    """One table: ``columns`` is ``[(name, python type)]``; each row is ``(fid, geometry or None, values...)``."""

    name: str
    columns: List[Tuple[str, type]]
    rows: List[tuple] = field(default_factory=list)
    geometry_type: Optional[str] = None  # "POLYGON", "LINESTRING", "GEOMETRY", ...; None: an attribute table


def geometry_blob(geometry, srs_id: int) -> bytes:
    """GeoPackage binary of a shapely geometry: header with an xy envelope, then little-endian WKB."""
    if geometry.is_empty:
        flags = 0b00010001  # empty, no envelope, little endian
        return b"GP" + struct.pack("<BBi", 0, flags, srs_id) + shapely.to_wkb(geometry, byte_order=1)
    min_x, min_y, max_x, max_y = geometry.bounds
    flags = 0b00000011  # envelope [minx, maxx, miny, maxy], little endian
    header = b"GP" + struct.pack("<BBi", 0, flags, srs_id) + struct.pack("<4d", min_x, max_x, min_y, max_y)
    return header + shapely.to_wkb(geometry, byte_order=1)


def geometry_from_blob(blob: bytes):
    """Inverse of :func:`geometry_blob` (any envelope kind); ValueError if ``blob`` is no GeoPackage geometry."""
    if blob[:2] != b"GP":
        raise ValueError("not a GeoPackage geometry blob (magic is not 'GP')")
    flags = blob[3]
    envelope_doubles = {0: 0, 1: 4, 2: 6, 3: 6, 4: 8}.get((flags >> 1) & 0b111)
    if envelope_doubles is None:
        raise ValueError(f"GeoPackage geometry blob with invalid envelope code {(flags >> 1) & 0b111}")
    return shapely.from_wkb(blob[8 + 8 * envelope_doubles:])


def _check_identifier(name: str) -> str:
    if not name.replace("_", "").isalnum():
        raise ValueError(f"GeoPackage table/column name {name!r}: only letters, digits and '_' are allowed")
    return name


def write_gpkg(path: str, layers: Sequence[Layer], srs: SpatialReference) -> str:
    """Write ``layers`` (all in ``srs``) to a new GeoPackage at ``path`` (replaced if it exists); returns ``path``."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if os.path.exists(path):
        os.remove(path)
    con = sqlite3.connect(path)
    try:
        con.execute(f"PRAGMA application_id = {GPKG_APPLICATION_ID}")
        con.execute(f"PRAGMA user_version = {GPKG_USER_VERSION}")
        con.execute("CREATE TABLE gpkg_spatial_ref_sys (srs_name TEXT NOT NULL, srs_id INTEGER NOT NULL PRIMARY KEY, "
                    "organization TEXT NOT NULL, organization_coordsys_id INTEGER NOT NULL, definition TEXT NOT NULL, "
                    "description TEXT)")
        # the three rows the standard requires, then the layers' own system
        con.executemany("INSERT INTO gpkg_spatial_ref_sys VALUES (?, ?, ?, ?, ?, ?)", [
            ("Undefined cartesian SRS", -1, "NONE", -1, "undefined", None),
            ("Undefined geographic SRS", 0, "NONE", 0, "undefined", None),
            ("WGS 84 geodetic", 4326, "EPSG", 4326, WGS84_WKT, None),
            (srs.name, srs.srs_id, srs.organization, srs.code, srs.wkt, None)])
        con.execute("CREATE TABLE gpkg_contents (table_name TEXT NOT NULL PRIMARY KEY, data_type TEXT NOT NULL, "
                    "identifier TEXT UNIQUE, description TEXT DEFAULT '', last_change DATETIME NOT NULL, "
                    "min_x DOUBLE, min_y DOUBLE, max_x DOUBLE, max_y DOUBLE, srs_id INTEGER)")
        con.execute("CREATE TABLE gpkg_geometry_columns (table_name TEXT NOT NULL, column_name TEXT NOT NULL, "
                    "geometry_type_name TEXT NOT NULL, srs_id INTEGER NOT NULL, z TINYINT NOT NULL, m TINYINT NOT NULL, "
                    "PRIMARY KEY (table_name, column_name))")
        for layer in layers:
            _write_layer(con, layer, srs.srs_id)
        con.commit()
    finally:
        con.close()
    return path


def _write_layer(con: sqlite3.Connection, layer: Layer, srs_id: int) -> None:
    name = _check_identifier(layer.name)
    columns = [(_check_identifier(c), SQL_TYPES[t]) for c, t in layer.columns]
    geometry_sql = [f"geom {layer.geometry_type}"] if layer.geometry_type else []
    ddl = ", ".join(["fid INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL"] + geometry_sql + [f"{c} {t}" for c, t in columns])
    con.execute(f'CREATE TABLE "{name}" ({ddl})')
    width = 1 + (1 if layer.geometry_type else 0) + len(columns)
    rows, bounds = [], []
    for row in layer.rows:
        fid, geometry, *values = row
        if len(values) != len(columns):
            raise ValueError(f"layer {name}: row {fid} has {len(values)} values for {len(columns)} columns")
        if layer.geometry_type:
            rows.append((int(fid), geometry_blob(geometry, srs_id), *values))
            if not geometry.is_empty:
                bounds.append(geometry.bounds)
        else:
            rows.append((int(fid), *values))
    con.executemany(f'INSERT INTO "{name}" VALUES ({", ".join("?" * width)})', rows)
    extent = ((min(b[0] for b in bounds), min(b[1] for b in bounds), max(b[2] for b in bounds),
               max(b[3] for b in bounds)) if bounds else (None, None, None, None))
    kind = "features" if layer.geometry_type else "attributes"
    con.execute("INSERT INTO gpkg_contents VALUES (?, ?, ?, '', ?, ?, ?, ?, ?, ?)",
                (name, kind, name, FIXED_TIMESTAMP, *extent, srs_id if layer.geometry_type else None))
    if layer.geometry_type:
        con.execute("INSERT INTO gpkg_geometry_columns VALUES (?, 'geom', ?, ?, 0, 0)",
                    (name, layer.geometry_type, srs_id))


def read_gpkg_layer(path: str, name: str) -> Tuple[List[str], List[tuple]]:
    """``(column names, rows)`` of one table, geometry blobs decoded to shapely; KeyError naming file and table."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        tables = {r[0] for r in con.execute("SELECT table_name FROM gpkg_contents")}
        if name not in tables:
            raise KeyError(f"{path}: no layer {name!r} (has {sorted(tables)})")
        cursor = con.execute(f'SELECT * FROM "{_check_identifier(name)}" ORDER BY fid')
        columns = [d[0] for d in cursor.description]
        rows = [tuple(geometry_from_blob(v) if c == "geom" and v is not None else v for c, v in zip(columns, r))
                for r in cursor]
    finally:
        con.close()
    return columns, rows


_WGS84_GEOGCS = ('GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,298.257223563,AUTHORITY["EPSG","7030"]],'
                 'AUTHORITY["EPSG","6326"]],PRIMEM["Greenwich",0,AUTHORITY["EPSG","8901"]],UNIT["degree",'
                 '0.0174532925199433,AUTHORITY["EPSG","9122"]]')
WGS84_WKT = _WGS84_GEOGCS + ',AXIS["Latitude",NORTH],AXIS["Longitude",EAST],AUTHORITY["EPSG","4326"]]'


def utm_north(zone: int) -> SpatialReference:
    """WGS 84 / UTM zone ``zone`` N (EPSG 326zz) with its WKT1 definition."""
    if not 1 <= zone <= 60:
        raise ValueError(f"UTM zone {zone}: must be 1..60")
    code = 32600 + zone
    wkt = (f'PROJCS["WGS 84 / UTM zone {zone}N",{_WGS84_GEOGCS},AUTHORITY["EPSG","4326"]],'
           f'PROJECTION["Transverse_Mercator"],PARAMETER["latitude_of_origin",0],'
           f'PARAMETER["central_meridian",{6 * zone - 183}],PARAMETER["scale_factor",0.9996],'
           f'PARAMETER["false_easting",500000],PARAMETER["false_northing",0],UNIT["metre",1,AUTHORITY["EPSG","9001"]],'
           f'AXIS["Easting",EAST],AXIS["Northing",NORTH],AUTHORITY["EPSG","{code}"]]')
    return SpatialReference(code, f"WGS 84 / UTM zone {zone}N", "EPSG", code, wkt)
