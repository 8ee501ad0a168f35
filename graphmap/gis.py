"""GIS files, written one way: GeoPackage and RFC 7946 GeoJSON through GDAL (pyogrio).

Every GIS deliverable of graphmap (a method's ``centreline.gpkg`` / ``*.geojson``, later
the campaign summary) is a list of :class:`Layer` handed to :func:`write_layers`. The
rules that make a file open cleanly in QGIS, ArcGIS and anything fed by GDAL are kept
here, once:

- one geometry type per layer (``Point Z`` or ``LineString Z``; 2-D variants allowed);
- scalar attributes only (float, int, str; ``None``/NaN are nulls), no list values;
- attribute names of at most 10 ASCII characters, so that a Shapefile export keeps
  them unchanged (GDAL would launder longer names, with a warning);
- the CRS declared; GeoJSON is written with GDAL's ``RFC7946=YES`` (WGS 84, ``[lon,
  lat, h]``, no ``crs`` member) and takes exactly one layer (RFC 7946 has no layers);
- the file appears complete or not at all (written aside, renamed into place).

Geometries are passed as coordinate arrays (x, y[, z] in the CRS's axis order: easting,
northing, h or lon, lat, h) and packed to ISO WKB here: shapely, geopandas and pyarrow
are not needed for points and lines. Heights are not converted: graphmap's Z is always
the WGS 84 ellipsoidal height, and the layers say so in their description.
"""

from __future__ import annotations

import os
import struct
import uuid
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

GPKG = "GPKG"
GEOJSON = "GeoJSON"
DRIVERS = (GPKG, GEOJSON)
WGS84_3D = "EPSG:4979"  # WGS 84 lon/lat + ellipsoidal height, the CRS of graphmap's geodetic output
MAX_FIELD_NAME = 10  # the dBase (Shapefile) limit
GEOJSON_DECIMALS = 10  # decimals of GeoJSON coordinates: 1e-10 deg ~ 0.01 mm, as centreline.csv (RFC 7946's 7: 1 cm)

# ISO WKB geometry type codes and the coordinate dimension of each supported type
_WKB_TYPES = {"Point": (1, 2), "LineString": (2, 2), "Point Z": (1001, 3), "LineString Z": (1002, 3)}


class GisWarning(RuntimeError):
    """GDAL warned while writing a layer (a misconversion, a laundered name): graphmap's
    GIS files must write cleanly, so a warning is an error here."""


@dataclass(frozen=True)
class Layer:
    """One layer: ``geometries[i]`` is feature i's coordinates, shape (3,) for a ``Point Z``,
    (K, 3) with K >= 2 for a ``LineString Z`` (2 columns for the 2-D types); ``columns``
    maps an attribute name to one scalar value per feature (float, int, str, None;
    NaN and None are written as null). ``description`` goes to the GeoPackage's
    ``gpkg_contents`` (QGIS shows it) and the GeoJSON's ``description`` member.
    ``types`` fixes a column's type (``float``, ``int`` or ``str``) where the values
    cannot tell it (all null); otherwise it is inferred."""

    name: str
    geometry_type: str
    geometries: Sequence[np.ndarray]
    columns: Mapping[str, Sequence] = field(default_factory=dict)
    description: str = ""
    types: Mapping[str, type] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.geometry_type not in _WKB_TYPES:
            raise ValueError(f"layer {self.name!r}: geometry type {self.geometry_type!r} is not one of "
                             f"{', '.join(_WKB_TYPES)}")
        n = len(self.geometries)
        for c, v in self.columns.items():
            if not (c.isascii() and c.isidentifier() and len(c) <= MAX_FIELD_NAME):
                raise ValueError(f"layer {self.name!r}: attribute name {c!r} must be an ASCII identifier of at "
                                 f"most {MAX_FIELD_NAME} characters (a Shapefile export would rename it)")
            if len(v) != n:
                raise ValueError(f"layer {self.name!r}: attribute {c!r} has {len(v)} values for {n} features")
        for c, t in self.types.items():
            if c not in self.columns or t not in (float, int, str):
                raise ValueError(f"layer {self.name!r}: type {t!r} of {c!r}: not a column, or not float/int/str")


def wkb(geometry_type: str, coords) -> bytes:
    """ISO WKB (little-endian) of one Point/LineString[ Z] from its coordinates."""
    code, dim = _WKB_TYPES[geometry_type]
    a = np.asarray(coords, dtype="<f8")
    if geometry_type.startswith("Point"):
        if a.shape != (dim,):
            raise ValueError(f"a {geometry_type} needs {dim} coordinates, got shape {a.shape}")
        head = struct.pack("<BI", 1, code)
    else:
        if a.ndim != 2 or a.shape[1] != dim or len(a) < 2:
            raise ValueError(f"a {geometry_type} needs (K >= 2, {dim}) coordinates, got shape {a.shape}")
        head = struct.pack("<BII", 1, code, len(a))
    if not np.isfinite(a).all():
        raise ValueError(f"a {geometry_type} with non-finite coordinates")
    return head + np.ascontiguousarray(a).tobytes()


def _column(name: str, values: Sequence, kind: type | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """A scalar column as pyogrio takes it: (values, null mask or None)."""
    vals = [v.item() if isinstance(v, np.generic) else v for v in values]
    for v in vals:
        if isinstance(v, (list, tuple, dict, set, np.ndarray)):
            raise TypeError(f"attribute {name!r}: {type(v).__name__} value; GIS attributes are scalars")
    null = [v is None or (isinstance(v, float) and np.isnan(v)) for v in vals]
    vals = [None if n else v for v, n in zip(vals, null)]
    present = [v for v in vals if v is not None]
    if kind is str or (kind is None and present and all(isinstance(v, str) for v in present)):
        if not all(isinstance(v, str) for v in present):
            raise TypeError(f"attribute {name!r}: a str column with non-str values")
        return np.array(vals, dtype=object), None  # None -> null
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        kinds = sorted({type(v).__name__ for v in present})
        raise TypeError(f"attribute {name!r}: mixed or unsupported value types {kinds}")
    mask = np.array(null, dtype=bool)
    if kind is int or (kind is None and present and all(isinstance(v, int) for v in present)):
        if not all(isinstance(v, int) for v in present):
            raise TypeError(f"attribute {name!r}: an int column with non-int values")
        out = np.array([0 if v is None else int(v) for v in vals], dtype=np.int64)
        return out, (mask if mask.any() else None)
    out = np.array([np.nan if v is None else float(v) for v in vals], dtype=np.float64)
    return out, None  # NaN -> null (nan_as_null)


def _layer_options(driver: str, layer: Layer) -> dict[str, str]:
    if driver == GEOJSON:
        opts = {"RFC7946": "YES", "WRITE_NAME": "YES", "COORDINATE_PRECISION": str(GEOJSON_DECIMALS),
                "SIGNIFICANT_FIGURES": "15"}  # attribute doubles: 15 digits, no 3297835.1233000001
    else:
        opts = {}
    if layer.description:
        opts["DESCRIPTION"] = layer.description
    return opts


def write_layers(path: str | Path, driver: str, crs: str, layers: Sequence[Layer]) -> Path:
    """Write ``layers`` to ``path`` with GDAL's ``driver`` (``"GPKG"`` or ``"GeoJSON"``),
    coordinates in ``crs`` (as pyproj/GDAL accept it, e.g. ``"EPSG:32651"``; GeoJSON:
    WGS 84, normally :data:`WGS84_3D`). The file is built aside and renamed over
    ``path``. A GDAL warning while writing raises :class:`GisWarning`. Returns ``path``."""
    import pyogrio.raw  # GDAL: imported when a GIS file is written

    path = Path(path)
    if driver not in DRIVERS:
        raise ValueError(f"driver {driver!r} is not one of {', '.join(DRIVERS)}")
    if not layers:
        raise ValueError("no layers to write")
    if driver == GEOJSON and len(layers) != 1:
        raise ValueError("a GeoJSON file holds one layer (RFC 7946 has no layers): write one file per layer")
    names = [lay.name for lay in layers]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate layer names in {names}")
    tmp = path.with_name(f".{path.stem}.tmp-{uuid.uuid4().hex[:8]}{path.suffix}")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for i, lay in enumerate(layers):
                geoms = np.array([wkb(lay.geometry_type, g) for g in lay.geometries], dtype=object)
                cols = [_column(c, v, lay.types.get(c)) for c, v in lay.columns.items()]
                pyogrio.raw.write(
                    str(tmp), geoms, [v for v, _ in cols], list(lay.columns), field_mask=[m for _, m in cols],
                    layer=lay.name, driver=driver, geometry_type=lay.geometry_type, crs=crs,
                    append=i > 0, layer_options=_layer_options(driver, lay), promote_to_multi=False)
        gdal = [w for w in caught if issubclass(w.category, RuntimeWarning)]
        for w in caught:
            if w not in gdal:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if gdal:
            raise GisWarning(f"{path.name}: GDAL warned: " + "; ".join(str(w.message) for w in gdal))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
