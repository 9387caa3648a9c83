"""The map: surveyed ceiling crosses in the world frame (YAML, ``format: ceilnav.map``).

    format: ceilnav.map
    version: 1
    landmarks:
      - {id: L0000, x: 1.25, y: -0.5, theta: 0.3}
      - {id: L0001, x: 3.0, y: 0.75, theta: 1.2, z: 2.8,
         cov: [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-5]]}

x, y metres on the floor plane; theta radians, the world direction of one arm modulo pi/2, stored
in [0, pi/2) (any finite theta is accepted on read and wrapped with ``wrap_quarter``); z optional,
the cross's height above the floor in metres; cov optional, the 3x3 covariance of (x, y, theta)
(symmetric and positive semi-definite). Ids are unique strings (integers are read as strings).
Other top-level keys (metadata) are kept in ``Map.extra``; other landmark keys are ignored.

Example:
    >>> import numpy as np
    >>> m = Map.from_arrays(np.array([[1.0, 2.0, 0.3], [3.0, 4.0, -0.1]]))
    >>> m.ids, len(m), round(float(m.xyt[1, 2]), 4)
    (['L0000', 'L0001'], 2, 1.4708)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import yaml

from ceilnav.model.angles import QUARTER, wrap_quarter
from ceilnav.errors import FormatError
from ceilnav.formats.atomic import atomic_write_text
from ceilnav.formats.validate import (MISSING, check_covariance, check_format, describe,
                                      expect_list, expect_mapping, expect_matrix, expect_number,
                                      load_yaml_mapping)

MAP_FORMAT = "ceilnav.map"
MAP_VERSION = 1
_RESERVED = ("format", "version", "landmarks")


def wrap_theta(theta) -> np.ndarray:
    """wrap_quarter, with the float edge case ``-1e-20 % (pi/2) == pi/2`` mapped to 0."""
    w = np.asarray(wrap_quarter(np.asarray(theta, float)), float)
    return np.where(w >= QUARTER, 0.0, w)


@dataclass(eq=False)
class Map:
    """Crosses of a map.

    ids:  N unique strings.
    xyt:  (N, 3) x, y (metres), theta (radians, in [0, pi/2)).
    z:    (N,) height above the floor (metres), NaN where absent.
    cov:  (N, 3, 3) covariance of (x, y, theta), NaN where absent.
    extra: other top-level keys of the file (metadata), written back by write_map.
    """

    ids: list[str]
    xyt: np.ndarray
    z: np.ndarray
    cov: np.ndarray
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.ids = [str(i) for i in self.ids]
        self.xyt = np.asarray(self.xyt, float).reshape(-1, 3)
        n = len(self.xyt)
        self.z = np.asarray(self.z, float).reshape(n)
        self.cov = np.asarray(self.cov, float).reshape(n, 3, 3)
        if len(self.ids) != n:
            raise ValueError(f"{len(self.ids)} ids for {n} landmarks")
        if len(set(self.ids)) != n:
            raise ValueError("landmark ids must be unique")

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def from_arrays(cls, xyt, z=None, cov=None, ids=None, extra=None) -> "Map":
        """A map from (N, 3) xyt, optional (N,) z and (N, 3, 3) cov; ids default L0000, L0001...

        theta is wrapped into [0, pi/2).
        """
        xyt = np.array(xyt, float).reshape(-1, 3)
        n = len(xyt)
        xyt[:, 2] = wrap_theta(xyt[:, 2])
        z = np.full(n, np.nan) if z is None else np.array(z, float).reshape(n)
        cov = np.full((n, 3, 3), np.nan) if cov is None else np.array(cov, float).reshape(n, 3, 3)
        ids = [f"L{i:04d}" for i in range(n)] if ids is None else list(ids)
        return cls(ids=ids, xyt=xyt, z=z, cov=cov, extra=dict(extra or {}))


def read_map(path) -> Map:
    """Read and validate a map file; theta wrapped into [0, pi/2)."""
    doc = load_yaml_mapping(path)
    check_format(doc, path, MAP_FORMAT, MAP_VERSION)
    items = expect_list(doc.get("landmarks", MISSING), path, "landmarks")
    n = len(items)
    ids, xyt = [], np.empty((n, 3))
    z, cov = np.full(n, np.nan), np.full((n, 3, 3), np.nan)
    first_line = {}
    for i, item in enumerate(items):
        key = f"landmarks[{i}]"
        item = expect_mapping(item, path, key)
        lid = item.get("id", MISSING)
        if isinstance(lid, bool) or not isinstance(lid, (str, int)) or lid == "":
            raise FormatError(path, f"{key}.id", "a non-empty string", describe(lid))
        lid = str(lid)
        if lid in first_line:
            raise FormatError(path, f"{key}.id", "a unique id",
                              f"{lid!r} again (first at landmarks[{first_line[lid]}])")
        first_line[lid] = i
        ids.append(lid)
        for j, name in enumerate(("x", "y", "theta")):
            xyt[i, j] = expect_number(item.get(name, MISSING), path, f"{key}.{name}")
        zi = expect_number(item.get("z"), path, f"{key}.z", allow_null=True)
        if zi is not None:
            z[i] = zi
        if item.get("cov") is not None:
            c = expect_matrix(item["cov"], path, f"{key}.cov")
            check_covariance(c, path, f"{key}.cov")
            cov[i] = c
    xyt[:, 2] = wrap_theta(xyt[:, 2])
    extra = {k: v for k, v in doc.items() if k not in _RESERVED}
    return Map(ids=ids, xyt=xyt, z=z, cov=cov, extra=extra)


def map_to_yaml(m: Map, extra: dict | None = None) -> str:
    """The YAML text of a map (floats at full precision)."""
    meta = {**m.extra, **(extra or {})}
    clash = [k for k in meta if k in _RESERVED]
    if clash:
        raise ValueError(f"extra keys may not be {clash}")
    xyt = m.xyt.copy()
    if not np.all(np.isfinite(xyt)):
        raise ValueError("map xyt must be finite")
    xyt[:, 2] = wrap_theta(xyt[:, 2])
    landmarks = []
    for i, lid in enumerate(m.ids):
        item = {"id": lid, "x": float(xyt[i, 0]), "y": float(xyt[i, 1]), "theta": float(xyt[i, 2])}
        if np.isfinite(m.z[i]):
            item["z"] = float(m.z[i])
        if np.all(np.isfinite(m.cov[i])):
            item["cov"] = [[float(c) for c in row] for row in m.cov[i]]
        elif np.any(np.isfinite(m.cov[i])):
            raise ValueError(f"landmark {lid}: cov is partly NaN")
        landmarks.append(item)
    head = yaml.safe_dump({"format": MAP_FORMAT, "version": MAP_VERSION}, sort_keys=False)
    body = yaml.safe_dump({"landmarks": landmarks}, sort_keys=False, default_flow_style=None,
                          width=100)
    tail = yaml.safe_dump(meta, sort_keys=False, default_flow_style=False) if meta else ""
    return head + body + tail


def write_map(path, m: Map, force: bool = False, extra: dict | None = None) -> None:
    """Write a map atomically; ``extra`` (and ``m.extra``) become further top-level keys."""
    atomic_write_text(path, map_to_yaml(m, extra), force=force)
