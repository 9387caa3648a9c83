"""The map as GeoJSON (RFC 7946): a FeatureCollection of Point features, for floor-plan tools.

    {"type": "FeatureCollection",
     "features": [
       {"type": "Feature", "id": "L0001",
        "geometry": {"type": "Point", "coordinates": [3.0, 0.75]},
        "properties": {"id": "L0001", "theta": 1.2, "z": 2.8, "sigma_xy": 0.01,
                       "frame": "building"}}]}

Coordinates are the cross centre ``[x, y]`` in metres in the **building frame** (the map's world
frame: x, y on the floor, as the anchors define it), *not* WGS84 longitude/latitude, although
RFC 7946 says coordinates are WGS84. There is no ``crs`` member (RFC 7946 removed it); every
feature says ``properties.frame = "building"`` instead. A tool that takes planar (local,
metric) coordinates shows the crosses as they are; one that assumes WGS84 puts them near
longitude 0, latitude 0.

Properties: ``id`` (also the feature's ``id``), ``theta`` radians in [0, pi/2) (world direction
of one arm, modulo pi/2), ``z`` metres or null, ``sigma_xy`` metres or null: the square root of
the largest eigenvalue of the (x, y) covariance, the semi-major axis of the 1-sigma error
ellipse. The full covariance and the map's metadata are not carried. Floats keep full precision
(JSON numbers written with ``repr``).

Example:
    >>> from ceilnav.formats import Map
    >>> doc = map_to_geojson(Map.from_arrays([[1.0, 2.0, 0.5]]))
    >>> doc["features"][0]["geometry"], doc["features"][0]["properties"]["frame"]
    ({'type': 'Point', 'coordinates': [1.0, 2.0]}, 'building')
"""

from __future__ import annotations

import json

import numpy as np

from ceilnav.formats.atomic import atomic_write_text
from ceilnav.formats.landmark_map import Map, wrap_theta

FRAME = "building"


def sigma_xy(cov) -> np.ndarray:
    """(N,) sqrt of the largest eigenvalue of the (x, y) block of covariances (N, 3, 3); NaN
    where the covariance is absent."""
    cov = np.asarray(cov, float).reshape(-1, 3, 3)
    out = np.full(len(cov), np.nan)
    ok = np.all(np.isfinite(cov.reshape(-1, 9)), axis=1)
    if np.any(ok):
        xy = cov[ok][:, :2, :2]
        out[ok] = np.sqrt(np.maximum(np.linalg.eigvalsh(0.5 * (xy + xy.transpose(0, 2, 1)))[:, -1],
                                     0.0))
    return out


def _num(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def map_to_geojson(m: Map) -> dict:
    """The GeoJSON FeatureCollection (a dict) of a map's crosses."""
    if not np.all(np.isfinite(m.xyt)):
        raise ValueError("map xyt must be finite")
    sig = sigma_xy(m.cov)
    features = []
    for i, lid in enumerate(m.ids):
        features.append({
            "type": "Feature",
            "id": lid,
            "geometry": {"type": "Point",
                         "coordinates": [float(m.xyt[i, 0]), float(m.xyt[i, 1])]},
            "properties": {"id": lid, "theta": float(wrap_theta(m.xyt[i, 2])),
                           "z": _num(m.z[i]), "sigma_xy": _num(sig[i]), "frame": FRAME},
        })
    return {"type": "FeatureCollection", "features": features}


def geojson_text(m: Map) -> str:
    """The GeoJSON text (UTF-8 JSON, no NaN, full-precision floats)."""
    return json.dumps(map_to_geojson(m), indent=1, allow_nan=False, ensure_ascii=False) + "\n"


def write_geojson(path, m: Map, force: bool = False) -> None:
    """Write the map as GeoJSON, atomically."""
    atomic_write_text(path, geojson_text(m), force=force)
