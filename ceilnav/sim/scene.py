"""A ceiling to render: cross markers, height steps and the distractors a real ceiling has.

Everything is in world metres (x, y on the floor, z up). A ceiling is a base plane at ``base_z``
plus axis-aligned rectangular regions with a height of their own: a region lower than the base is a
bulkhead (a box hanging from the ceiling, its side walls hide what is behind it), a higher one is a
recess (seen through its opening in the base plane). Every shape lies on the surface that contains
its centre; crosses carry their own height ``z`` (normally that surface's height).

Distractors: a tile grid (thin lines every ``tile_size``, whose intersections are thin crosses),
rectangular light panels (bright), round fixtures (small discs) and cables (long thin dark lines).

Example:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> scene = CeilingScene.random(rng, np.array([[0.0, 0.0, 0.3], [1.0, 0.5, 1.2]]), z=2.8)
    >>> scene.crosses.shape, scene.z.tolist(), scene.polarity
    ((2, 3), [2.8, 2.8], 'dark')
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

POLARITIES = ("dark", "bright")

#: grey levels (0..255) per polarity: dark crosses on a light ceiling, bright (retroreflective) on dark
LEVELS = {
    "dark": dict(background=200.0, marker=40.0, tile_line=150.0, light=252.0, fixture=235.0,
                 fixture_ring=120.0, cable=55.0, wall=165.0),
    "bright": dict(background=50.0, marker=225.0, tile_line=95.0, light=252.0, fixture=150.0,
                   fixture_ring=80.0, cable=20.0, wall=35.0),
}


@dataclass(frozen=True)
class CeilingRegion:
    """An axis-aligned rectangle [x0, x1] x [y0, y1] of ceiling at height z (metres)."""

    x0: float
    y0: float
    x1: float
    y1: float
    z: float

    def __post_init__(self):
        if not (self.x1 > self.x0 and self.y1 > self.y0):
            raise ValueError(f"region needs x0 < x1 and y0 < y1, got {self}")

    def contains(self, xy) -> np.ndarray:
        """(N,) True where points xy (N, 2) lie inside the rectangle."""
        xy = np.atleast_2d(xy)
        return ((xy[:, 0] >= self.x0) & (xy[:, 0] <= self.x1)
                & (xy[:, 1] >= self.y0) & (xy[:, 1] <= self.y1))

    @property
    def corners(self) -> np.ndarray:
        """(4, 2) corners, counter-clockwise."""
        return np.array([[self.x0, self.y0], [self.x1, self.y0], [self.x1, self.y1], [self.x0, self.y1]])


@dataclass
class CeilingScene:
    """Crosses and distractors on a ceiling.

    crosses:   (N, 3) x, y, theta (theta = direction of one arm, modulo pi/2).
    z:         (N,) height of each cross above the floor, metres.
    arm_length / arm_width: cross size, metres (tip to tip, and the width of an arm).
    polarity:  "dark" (dark crosses on a light ceiling) or "bright" (bright on dark).
    base_z:    height of the base ceiling plane.
    regions:   ceiling rectangles with their own height (bulkheads below base_z, recesses above).
    tile_size: tile grid pitch (None: no grid); tile_line_width, tile_origin (2,) position of a line
               crossing.
    lights:    (L, 5) x, y, length, width, angle of rectangular light panels.
    fixtures:  (F, 3) x, y, radius of round fixtures.
    cables:    (C, 5) x0, y0, x1, y1, width of straight cables.
    levels:    grey levels by name (see LEVELS); default from the polarity.
    """

    crosses: np.ndarray
    z: np.ndarray
    arm_length: float = 0.20
    arm_width: float = 0.04
    polarity: str = "dark"
    base_z: float = 2.8
    regions: list[CeilingRegion] = field(default_factory=list)
    tile_size: float | None = None
    tile_line_width: float = 0.008
    tile_origin: tuple[float, float] = (0.0, 0.0)
    lights: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    fixtures: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cables: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    levels: dict | None = None

    def __post_init__(self):
        self.crosses = np.atleast_2d(np.asarray(self.crosses, float)).reshape(-1, 3)
        self.z = np.broadcast_to(np.asarray(self.z, float), (len(self.crosses),)).copy()
        if self.polarity not in POLARITIES:
            raise ValueError(f"polarity must be one of {POLARITIES}, got {self.polarity!r}")
        if not (0 < self.arm_width < self.arm_length):
            raise ValueError(f"need 0 < arm_width < arm_length, got {self.arm_width}, {self.arm_length}")
        self.lights = np.asarray(self.lights, float).reshape(-1, 5)
        self.fixtures = np.asarray(self.fixtures, float).reshape(-1, 3)
        self.cables = np.asarray(self.cables, float).reshape(-1, 5)
        lv = dict(LEVELS[self.polarity])
        lv.update(self.levels or {})
        self.levels = lv

    # ------------------------------------------------------------------------------ surfaces
    def surface_of(self, xy) -> np.ndarray:
        """(N,) index of the surface holding each point xy (N, 2): -1 base plane, else region index."""
        xy = np.atleast_2d(np.asarray(xy, float))
        out = np.full(len(xy), -1, int)
        for i, r in enumerate(self.regions):
            out[(out < 0) & r.contains(xy)] = i
        return out

    def surface_z(self, index: int) -> float:
        return self.base_z if index < 0 else self.regions[index].z

    def cross_corners(self) -> np.ndarray:
        """(N, 12, 2) world outline of each cross, counter-clockwise, starting at arm 0's tip."""
        a, b = self.arm_length / 2, self.arm_width / 2
        local = np.array([[a, -b], [a, b], [b, b], [b, a], [-b, a], [-b, b],
                          [-a, b], [-a, -b], [-b, -b], [-b, -a], [b, -a], [b, -b]])
        c, s = np.cos(self.crosses[:, 2]), np.sin(self.crosses[:, 2])
        R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
        return np.einsum("nij,kj->nki", R, local) + self.crosses[:, None, :2]

    # ------------------------------------------------------------------------------ random scene
    @classmethod
    def random(cls, rng: np.random.Generator, crosses_xyt, z, *, polarity: str = "dark",
               arm_length: float = 0.20, arm_width: float = 0.04, extent=None,
               tiles: bool = True, light_density: float = 0.08, fixture_density: float = 0.25,
               cable_density: float = 0.03, n_touching_lights: int = 0, n_touching_cables: int = 0,
               regions=(), base_z: float | None = None) -> "CeilingScene":
        """Distractors placed at random around given crosses.

        crosses_xyt: (N, 3); z: scalar or (N,) cross heights (also the base plane height unless
        base_z is given). extent: (xmin, ymin, xmax, ymax) of the area to dress, default the crosses'
        bounding box plus 3 m. Densities are per square metre (cables: per square metre, each a few
        metres long). Lights sit in the tile grid. No distractor covers a cross's centre square (it
        keeps at least arm_width/2 + arm_length/8 from the centre); n_touching_lights and
        n_touching_cables force that many to overlap a cross's arm.
        """
        crosses = np.atleast_2d(np.asarray(crosses_xyt, float)).reshape(-1, 3)
        zz = np.broadcast_to(np.asarray(z, float), (len(crosses),))
        base = float(base_z) if base_z is not None else float(zz[0]) if len(zz) else 2.8
        if extent is None:
            lo = crosses[:, :2].min(0) - 3.0 if len(crosses) else np.array([-3.0, -3.0])
            hi = crosses[:, :2].max(0) + 3.0 if len(crosses) else np.array([3.0, 3.0])
            extent = (lo[0], lo[1], hi[0], hi[1])
        box = tuple(map(float, extent))  # (x0, y0, x1, y1)
        keep = arm_width / 2 + arm_length / 8  # distance a distractor keeps from a cross centre
        tile = 0.6 if tiles else None
        origin = (float(rng.uniform(0, 0.6)), float(rng.uniform(0, 0.6)))

        def clear(dist_fn):
            return len(crosses) == 0 or bool(np.all(dist_fn(crosses[:, :2]) > keep))

        lights = _random_lights(rng, crosses, box, tiles, origin, light_density,
                                n_touching_lights, arm_length, clear)
        fixtures = _random_fixtures(rng, box, fixture_density, clear)
        cables = _random_cables(rng, crosses, box, cable_density, n_touching_cables, arm_length,
                                clear)
        return cls(crosses=crosses, z=zz.copy(), arm_length=arm_length, arm_width=arm_width,
                   polarity=polarity, base_z=base, regions=list(regions), tile_size=tile,
                   tile_origin=origin, lights=np.array(lights).reshape(-1, 5),
                   fixtures=np.array(fixtures).reshape(-1, 3), cables=np.array(cables).reshape(-1, 5))


def _area(box) -> float:
    x0, y0, x1, y1 = box
    return (x1 - x0) * (y1 - y0)


def _random_lights(rng, crosses, box, tiles, origin, density, n_touching, arm_length,
                   clear) -> list:
    """Light panels (x, y, length, width, angle): ``density`` per m^2 in box (in the tile grid
    when ``tiles``), then ``n_touching`` that overlap a cross's arm; those ``clear`` keeps."""
    x0, y0, x1, y1 = box
    lights = []
    for _ in range(rng.poisson(density * _area(box))):
        w = 0.6 if tiles else rng.uniform(0.3, 0.6)
        ln = rng.choice([0.6, 1.2]) if tiles else rng.uniform(0.6, 1.2)
        ang = 0.0 if tiles else rng.uniform(0, np.pi)
        if tiles:
            i = rng.integers(np.floor((x0 - origin[0]) / 0.6), np.ceil((x1 - origin[0]) / 0.6))
            j = rng.integers(np.floor((y0 - origin[1]) / 0.6), np.ceil((y1 - origin[1]) / 0.6))
            cx, cy = origin[0] + (i + ln / 1.2) * 0.6, origin[1] + (j + 0.5) * 0.6
            ln, w = ln - 0.03, w - 0.03
        else:
            cx, cy = rng.uniform(x0, x1), rng.uniform(y0, y1)
        L = np.array([cx, cy, ln, w, ang])
        if clear(lambda p: _rect_distance(p, L)):
            lights.append(L)
    for _ in range(n_touching):
        if len(crosses) == 0:
            break
        k, arm = _random_arm(rng, crosses)
        reach = rng.uniform(0.7, 0.95) * arm_length / 2  # light edge this far from the centre
        ln, w = rng.uniform(0.4, 1.2), rng.uniform(0.2, 0.6)
        off = rng.uniform(-0.3, 0.3) * ln
        d = np.array([np.cos(arm), np.sin(arm)])
        n = np.array([-d[1], d[0]])
        c = crosses[k, :2] + d * (reach + w / 2) + n * off
        L = np.array([c[0], c[1], ln, w, arm + np.pi / 2])
        if clear(lambda p: _rect_distance(p, L)):
            lights.append(L)
    return lights


def _random_fixtures(rng, box, density, clear) -> list:
    """Round fixtures (x, y, radius): ``density`` per m^2 in box; those ``clear`` keeps."""
    x0, y0, x1, y1 = box
    fixtures = []
    for _ in range(rng.poisson(density * _area(box))):
        F = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(0.03, 0.07)])
        if clear(lambda p: np.hypot(*(p - F[:2]).T) - F[2]):
            fixtures.append(F)
    return fixtures


def _random_cables(rng, crosses, box, density, n_touching, arm_length, clear) -> list:
    """Cables (x0, y0, x1, y1, width): ``density`` per m^2 in box, 2-6 m long, then
    ``n_touching`` across a cross's arm; those ``clear`` keeps."""
    x0, y0, x1, y1 = box
    cables = []
    for _ in range(rng.poisson(density * _area(box))):
        p = rng.uniform([x0, y0], [x1, y1])
        ang, ln = rng.uniform(0, np.pi), rng.uniform(2.0, 6.0)
        C = np.r_[p - ln / 2 * np.array([np.cos(ang), np.sin(ang)]),
                  p + ln / 2 * np.array([np.cos(ang), np.sin(ang)]), rng.uniform(0.006, 0.012)]
        if clear(lambda q: _segment_distance(q, C) - C[4] / 2):
            cables.append(C)
    for _ in range(n_touching):
        if len(crosses) == 0:
            break
        k, arm = _random_arm(rng, crosses)
        d = np.array([np.cos(arm), np.sin(arm)])
        p = crosses[k, :2] + d * rng.uniform(0.55, 0.95) * arm_length / 2
        ang = arm + np.pi / 2 + rng.uniform(-0.6, 0.6)
        u = np.array([np.cos(ang), np.sin(ang)])
        ln = rng.uniform(2.0, 5.0)
        C = np.r_[p - u * ln * rng.uniform(0.2, 0.8), p + u * ln, rng.uniform(0.006, 0.012)]
        if clear(lambda q: _segment_distance(q, C) - C[4] / 2):
            cables.append(C)
    return cables


def light_corners(lights: np.ndarray) -> np.ndarray:
    """(L, 4, 2) corners of light panels (L, 5) x, y, length, width, angle."""
    lights = np.asarray(lights, float).reshape(-1, 5)
    c, s = np.cos(lights[:, 4]), np.sin(lights[:, 4])
    hl, hw = lights[:, 2] / 2, lights[:, 3] / 2
    local = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], float)
    lx, ly = local[None, :, 0] * hl[:, None], local[None, :, 1] * hw[:, None]
    return np.stack([lights[:, None, 0] + c[:, None] * lx - s[:, None] * ly,
                     lights[:, None, 1] + s[:, None] * lx + c[:, None] * ly], -1)


def _random_arm(rng, crosses):
    """(index, world direction) of a random arm of a random cross of ``crosses`` (M, 3)."""
    k = rng.integers(len(crosses))
    return k, crosses[k, 2] + rng.integers(4) * np.pi / 2


def _rect_distance(p, L) -> np.ndarray:
    """(N,) distance from points p (N, 2) to the rotated rectangle L (5,); 0 inside."""
    c, s = np.cos(L[4]), np.sin(L[4])
    d = np.asarray(p) - L[:2]
    lx, ly = np.abs(c * d[:, 0] + s * d[:, 1]) - L[2] / 2, np.abs(-s * d[:, 0] + c * d[:, 1]) - L[3] / 2
    return np.hypot(np.maximum(lx, 0), np.maximum(ly, 0))


def _segment_distance(p, C) -> np.ndarray:
    """(N,) distance from points p (N, 2) to the segment C[:2] - C[2:4]."""
    a, b = C[:2], C[2:4]
    ab = b - a
    t = np.clip(((np.asarray(p) - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
    return np.linalg.norm(np.asarray(p) - (a + t[:, None] * ab), axis=1)
