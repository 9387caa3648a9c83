"""Render what an upward camera sees of a CeilingScene, exactly, and the truth of that frame.

A horizontal plane at depth ``d`` above the optical centre, seen by a pinhole, is a homography:

    p_robot = A [X, Y, 1]^T,  A = [[c, s, -(c x_r + s y_r) - m_x],
                                   [-s, c,  s x_r - c y_r - m_y],
                                   [0, 0, d]]                     (robot pose x_r, y_r, theta_r)
    p_cam   = R_robot_cam^T p_robot,   canvas pixel ~ K_canvas p_cam,   H = K_canvas R^T A

so every world polygon maps to a polygon. The frame is built in three steps:

1. An undistorted "canvas" image (a pinhole camera with the lens's fx, fy, large enough to hold the
   whole distorted field of view) is painted at ``supersample`` x resolution with cv2.fillPoly
   (sub-pixel shift bits), surface by surface back to front (recesses, the base plane, bulkheads:
   a bulkhead's walls are the convex hull of its box's 8 projected corners), then area-averaged.
   Crosses are then composited at canvas resolution with their exact area coverage (each cross is
   bar A + bar B - centre square, each a convex quad clipped against every pixel square), times the
   visibility of their surface, so their edges carry no rasterisation error.
2. The lens: every output pixel is unprojected with mrcal (cached per camera); the canvas is
   sampled (cv2.remap, bilinear) on a 2x finer grid of output positions and area-averaged 2x2.
   A pinhole camera skips this step.
3. Gaussian blur, vignetting ``1 - vignetting * (r / r_corner)^2``, Gaussian sensor noise, an
   optional JPEG round trip, rounding to uint8.

Example:
    >>> import numpy as np
    >>> from ceilnav.model.camera import Camera, Mount
    >>> from ceilnav.sim.scene import CeilingScene
    >>> cam = Camera.pinhole(500.0, 319.5, 239.5, (640, 480), mount=Mount(z=0.3), h_m=2.5)
    >>> scene = CeilingScene(np.array([[0.5, 0.2, 0.3]]), z=2.8)
    >>> img = render_frame(cam, np.zeros(3), scene, np.random.default_rng(0))
    >>> img.shape, img.dtype
    ((480, 640), dtype('uint8'))
    >>> ids, q, th, full = frame_truth(cam, np.zeros(3), scene)
    >>> ids.tolist(), np.round(q, 2).tolist(), bool(full[0])
    ([0], [[419.5, 279.5]], True)
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import mrcal
import numpy as np

from ceilnav.model.camera import Camera
from ceilnav.sim.scene import CeilingScene, light_corners

SHIFT = 6  # fixed-point bits for cv2.fillPoly
_CANVAS_CACHE: dict = {}


# ================================================================================== geometry
def camera_height(camera: Camera, scene: CeilingScene) -> float:
    """Height of the optical centre above the floor: mount.z, else base_z - h_m."""
    if camera.mount.z is not None:
        return float(camera.mount.z)
    if camera.h_m is None:
        raise ValueError("rendering needs the camera height: set camera.mount.z or camera.h_m")
    return scene.base_z - float(camera.h_m)


@dataclass(frozen=True)
class Canvas:
    """The undistorted pinhole image the scene is painted on before the lens is applied.

    K: (3, 3) canvas intrinsics; size (w, h); map_u, map_v: (h_out, w_out) float32 canvas pixel
    sampled by each output pixel, or None when the camera is a pinhole (canvas == output).
    """

    K: np.ndarray
    size: tuple[int, int]
    map_u: np.ndarray | None
    map_v: np.ndarray | None
    map_u2: np.ndarray | None = None  # the same maps at 2x the output resolution
    map_v2: np.ndarray | None = None


def canvas_for(camera: Camera) -> Canvas:
    """The (cached) canvas of a camera's lens."""
    key = (camera.lensmodel, camera.intrinsics.tobytes(), tuple(camera.image_size))
    if key in _CANVAS_CACHE:
        return _CANVAS_CACHE[key]
    fx, fy, cx, cy = camera.intrinsics[:4]
    w, h = camera.image_size
    if camera.lensmodel == "LENSMODEL_PINHOLE":
        cv = Canvas(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), (w, h), None, None)
    else:
        uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        ray = mrcal.unproject(np.stack([uu, vv], -1).reshape(-1, 2), camera.lensmodel,
                              camera.intrinsics)
        if np.any(ray[:, 2] <= 1e-6):
            raise ValueError("the lens sees 90 degrees or more off axis: no pinhole canvas holds it")
        xn, yn = ray[:, 0] / ray[:, 2], ray[:, 1] / ray[:, 2]
        scale = min(1.0, 2.5 * w / (fx * np.ptp(xn)), 2.5 * h / (fy * np.ptp(yn)))
        fxc, fyc = fx * scale, fy * scale
        ox, oy = np.floor(fxc * xn.min()) - 3, np.floor(fyc * yn.min()) - 3
        K = np.array([[fxc, 0, -ox], [0, fyc, -oy], [0, 0, 1.0]])
        size = (int(np.ceil(fxc * xn.max() - ox)) + 4, int(np.ceil(fyc * yn.max() - oy)) + 4)
        mu, mv = (fxc * xn - ox).reshape(h, w), (fyc * yn - oy).reshape(h, w)
        # 2x maps by interpolating the exact ones (cv2.resize's pixel-centre convention matches);
        # the lens mapping is smooth, so this is exact to ~1e-4 px
        mu2 = cv2.resize(mu, (2 * w, 2 * h), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        mv2 = cv2.resize(mv, (2 * w, 2 * h), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        cv = Canvas(K, size, mu.astype(np.float32), mv.astype(np.float32), mu2, mv2)
    _CANVAS_CACHE[key] = cv
    return cv


def robot_from_world(T_world_robot, camera: Camera, depth: float) -> np.ndarray:
    """(3, 3) A: world (X, Y, 1) on a plane at ``depth`` above the optical centre -> p_robot."""
    xr, yr, tr = np.asarray(T_world_robot, float)
    c, s = np.cos(tr), np.sin(tr)
    return np.array([[c, s, -(c * xr + s * yr) - camera.mount.x],
                     [-s, c, s * xr - c * yr - camera.mount.y],
                     [0.0, 0.0, depth]])


def homography(camera: Camera, T_world_robot, depth: float, K: np.ndarray) -> np.ndarray:
    """(3, 3) H = K R_robot_cam^T A: world (X, Y, 1) at ``depth`` -> homogeneous canvas pixel."""
    return K @ camera.R_robot_cam.T @ robot_from_world(T_world_robot, camera, depth)


def _apply(H, xy) -> tuple[np.ndarray, np.ndarray]:
    """Map points xy (..., 2) by H: returns pixels (..., 2) and the homogeneous w (...,)."""
    p = np.asarray(xy, float) @ H[:, :2].T + H[:, 2]
    w = p[..., 2]
    return p[..., :2] / np.where(np.abs(w) < 1e-12, 1e-12, w)[..., None], w


def _footprint(H, size, margin=8.0):
    """World bounding box (xmin, ymin, xmax, ymax) seen through a canvas of ``size`` by H."""
    w, h = size
    corners = np.array([[-margin, -margin, 1], [w + margin, -margin, 1],
                        [w + margin, h + margin, 1], [-margin, h + margin, 1]], float)
    p = corners @ np.linalg.inv(H).T
    if np.any(p[:, 2] <= 0):  # H^-1 (u, v, 1) = (X, Y, 1) / w with w > 0 in front of the camera
        return None
    xy = p[:, :2] / p[:, 2:]
    return np.r_[xy.min(0), xy.max(0)]


def _clip_box(poly, box):
    """Sutherland-Hodgman: clip polygon (M, 2) to the box (xmin, ymin, xmax, ymax)."""
    out = np.asarray(poly, float)
    for axis, val, keep_ge in ((0, box[0], True), (0, box[2], False), (1, box[1], True),
                               (1, box[3], False)):
        if len(out) == 0:
            break
        d = (out[:, axis] - val) * (1 if keep_ge else -1)
        nxt, dn = np.roll(out, -1, 0), np.roll(d, -1)
        pts = []
        for p, q, a, b in zip(out, nxt, d, dn):
            if a >= 0:
                pts.append(p)
            if (a >= 0) != (b >= 0):
                pts.append(p + a / (a - b) * (q - p))
        out = np.array(pts).reshape(-1, 2)
    return out


# ================================================================================== exact coverage
def _clip_halfplanes(P, dist_fns, vmax):
    """Clip polygons P (n, V, 2) by half-planes; each dist_fn(P) (n, V) is >= 0 inside."""
    n = len(P)
    valid = np.ones(P.shape[:2], bool)  # slots past a polygon's count repeat its last vertex
    for fn in dist_fns:
        d = fn(P)
        Pn, dn = np.roll(P, -1, 1), np.roll(d, -1, 1)
        inside, cross = (d >= 0) & valid, (d >= 0) != (dn >= 0)
        t = d / np.where(cross, d - dn, 1.0)
        inter = P + t[..., None] * (Pn - P)
        V = P.shape[1]
        out = np.stack([P, inter], 2).reshape(n, 2 * V, 2)
        emit = np.stack([inside, cross], 2).reshape(n, 2 * V)
        order = np.argsort(~emit, axis=1, kind="stable")
        cnt = emit.sum(1)
        idx = np.minimum(np.arange(2 * V)[None], np.maximum(cnt - 1, 0)[:, None])
        idx = np.take_along_axis(order, idx, 1)[:, :vmax]
        P = np.take_along_axis(out, idx[..., None], 1)
        valid = np.arange(P.shape[1])[None] < cnt[:, None]
    return P


def convex_coverage(poly, x0: int, y0: int, w: int, h: int) -> np.ndarray:
    """(h, w) exact fraction of each pixel square covered by the convex polygon poly (M, 2).

    Pixel (i, j) of the window is the square centred on (x0 + j, y0 + i), side 1. Pixels fully
    inside or outside are decided from the edge distances; only the boundary ones are clipped.
    """
    poly = np.asarray(poly, float)
    if (poly[1, 0] - poly[0, 0]) * (poly[2, 1] - poly[0, 1]) - (poly[1, 1] - poly[0, 1]) * (
            poly[2, 0] - poly[0, 0]) < 0:
        poly = poly[::-1]
    e = np.roll(poly, -1, 0) - poly
    nrm = np.stack([-e[:, 1], e[:, 0]], -1) / np.linalg.norm(e, axis=1, keepdims=True)  # inward
    off = np.einsum("ij,ij->i", nrm, poly)
    jj, ii = np.meshgrid(np.arange(w) + x0, np.arange(h) + y0)
    c = np.stack([jj.ravel(), ii.ravel()], -1).astype(float)
    dist = c @ nrm.T - off  # (P, M) signed distance of pixel centres, >= 0 inside
    cov = np.zeros(len(c))
    cov[np.all(dist >= 0.7072, 1)] = 1.0
    edge = np.all(dist > -0.7072, 1) & ~np.all(dist >= 0.7072, 1)
    if np.any(edge):
        ce = c[edge]
        P = np.broadcast_to(poly, (len(ce),) + poly.shape).copy()
        fns = [lambda P, a=ce[:, 0] - 0.5: P[..., 0] - a[:, None],
               lambda P, a=ce[:, 0] + 0.5: a[:, None] - P[..., 0],
               lambda P, a=ce[:, 1] - 0.5: P[..., 1] - a[:, None],
               lambda P, a=ce[:, 1] + 0.5: a[:, None] - P[..., 1]]
        P = _clip_halfplanes(P, fns, len(poly) + 4)
        x, y = P[..., 0], P[..., 1]
        cov[edge] = 0.5 * np.abs(np.sum(x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y, 1))
    return cov.reshape(h, w)


# ================================================================================== painting
class _Painter:
    """Fills world polygons on a supersampled canvas window through a homography."""

    def __init__(self, img, s: int, origin=(0, 0)):
        self.img, self.s, self.origin = img, s, np.asarray(origin, float)
        h, w = img.shape
        # the window in canvas pixels, with a margin: polygons are clipped to it before filling
        lo = (self.origin + 0.5) / s - 0.5 - 2
        self.box = np.r_[lo, lo + np.array([w, h]) / s + 4]

    def fill(self, H, polys_world, value):
        pts = []
        for poly in polys_world:
            if len(poly) < 3:
                continue
            q, wz = _apply(H, poly)
            if np.any(wz <= 0) or not np.all(np.isfinite(q)):
                continue
            if q.min(0)[0] < self.box[0] or q.min(0)[1] < self.box[1] or \
                    q.max(0)[0] > self.box[2] or q.max(0)[1] > self.box[3]:
                q = _clip_box(q, self.box)
                if len(q) < 3:
                    continue
            ss = (q + 0.5) * self.s - 0.5 - self.origin
            pts.append(np.round(ss * (1 << SHIFT)).astype(np.int32))
        if pts:
            cv2.fillPoly(self.img, pts, float(value), cv2.LINE_8, SHIFT)

    def fill_canvas_poly(self, q, value):
        ss = (np.asarray(q) + 0.5) * self.s - 0.5 - self.origin
        cv2.fillPoly(self.img, [np.round(ss * (1 << SHIFT)).astype(np.int32)], float(value),
                     cv2.LINE_8, SHIFT)


def _disc(x, y, r, n=28):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([x + r * np.cos(a), y + r * np.sin(a)], -1)


def _cable_poly(C):
    a, b, w = C[:2], C[2:4], C[4]
    d = (b - a) / max(np.linalg.norm(b - a), 1e-12)
    n = np.array([-d[1], d[0]]) * w / 2
    return np.array([a - n, b - n, b + n, a + n])


def _paint_surface(painter: _Painter, H, scene: CeilingScene, index: int, box):
    """Paint the distractors of surface ``index`` (-1 base), clipped to the world box."""
    lv = scene.levels
    if scene.tile_size:
        T, lw, (ox, oy) = scene.tile_size, scene.tile_line_width, scene.tile_origin
        polys = []
        for k in range(int(np.floor((box[0] - ox) / T)), int(np.ceil((box[2] - ox) / T)) + 1):
            x = ox + k * T
            polys.append(_clip_box([[x - lw / 2, box[1]], [x + lw / 2, box[1]],
                                    [x + lw / 2, box[3]], [x - lw / 2, box[3]]], box))
        for k in range(int(np.floor((box[1] - oy) / T)), int(np.ceil((box[3] - oy) / T)) + 1):
            y = oy + k * T
            polys.append(_clip_box([[box[0], y - lw / 2], [box[2], y - lw / 2],
                                    [box[2], y + lw / 2], [box[0], y + lw / 2]], box))
        painter.fill(H, polys, lv["tile_line"])
    if len(scene.lights):
        on = scene.surface_of(scene.lights[:, :2]) == index
        painter.fill(H, [_clip_box(p, box) for p in light_corners(scene.lights[on])], lv["light"])
    if len(scene.fixtures):
        on = scene.surface_of(scene.fixtures[:, :2]) == index
        f = scene.fixtures[on]
        painter.fill(H, [_clip_box(_disc(x, y, r), box) for x, y, r in f], lv["fixture_ring"])
        painter.fill(H, [_clip_box(_disc(x, y, 0.75 * r), box) for x, y, r in f], lv["fixture"])
    if len(scene.cables):
        mid = 0.5 * (scene.cables[:, :2] + scene.cables[:, 2:4])
        on = scene.surface_of(mid) == index
        painter.fill(H, [_clip_box(_cable_poly(c), box) for c in scene.cables[on]], lv["cable"])


def _paint_pinhole(camera, T_world_robot, scene, canvas: Canvas, s: int):
    """The supersampled canvas (uint8) and surface ids (uint8, 0 base, i+1 region i, 255 wall)."""
    wc, hc = canvas.size
    cam_z = camera_height(camera, scene)
    img = np.full((hc * s, wc * s), scene.levels["background"], np.uint8)
    sid = np.zeros_like(img) if scene.regions else None
    H_base = homography(camera, T_world_robot, scene.base_z - cam_z, canvas.K)
    big = 1e3
    fp = _footprint(H_base, canvas.size)
    box = fp if fp is not None else np.array([-big, -big, big, big])
    _paint_surface(_Painter(img, s), H_base, scene, -1, box)

    def window(q):
        lo = np.floor((q.min(0) + 0.5) * s - 1).astype(int).clip(0, [wc * s, hc * s])
        hi = np.ceil((q.max(0) + 0.5) * s + 1).astype(int).clip(0, [wc * s, hc * s])
        return lo, hi

    order = sorted(range(len(scene.regions)), key=lambda i: -scene.regions[i].z)
    recesses = [i for i in order if scene.regions[i].z > scene.base_z]
    bulkheads = [i for i in order if scene.regions[i].z <= scene.base_z]
    for i in recesses + bulkheads:
        r = scene.regions[i]
        if r.z - cam_z <= 0:
            raise ValueError(f"ceiling region {i} is below the camera")
        H_r = homography(camera, T_world_robot, r.z - cam_z, canvas.K)
        q_top, w1 = _apply(H_base, r.corners)
        q_bot, w2 = _apply(H_r, r.corners)
        if np.any(w1 <= 0) or np.any(w2 <= 0):
            continue
        if r.z > scene.base_z:  # recess: walls and bottom seen through the opening
            outline = q_top
        else:  # bulkhead: the whole box
            outline = cv2.convexHull(np.r_[q_top, q_bot].astype(np.float32))[:, 0].astype(float)
        lo, hi = window(outline)
        if np.any(hi - lo <= 0):
            continue
        o = lo
        sub = np.full((hi[1] - lo[1], hi[0] - lo[0]), scene.levels["background"], np.uint8)
        sub_box = np.array([r.x0, r.y0, r.x1, r.y1])
        if fp is not None:
            sub_box = np.r_[np.maximum(sub_box[:2], fp[:2] - 2), np.minimum(sub_box[2:], fp[2:] + 2)]
        _paint_surface(_Painter(sub, s, o), H_r, scene, i, sub_box)
        m_out = np.zeros_like(sub)
        _Painter(m_out, s, o).fill_canvas_poly(outline, 255)
        m_bot = np.zeros_like(sub)
        _Painter(m_bot, s, o).fill_canvas_poly(q_bot, 255)
        m_bot &= m_out
        win = (slice(lo[1], hi[1]), slice(lo[0], hi[0]))
        wall = (m_out > 0) & (m_bot == 0)
        img[win][wall] = int(scene.levels["wall"])
        img[win][m_bot > 0] = sub[m_bot > 0]
        sid[win][wall] = 255
        sid[win][m_bot > 0] = i + 1
    return img, sid


def _composite_crosses(camera, T_world_robot, scene, canvas: Canvas, pin, sid, s):
    """Add the crosses to the canvas image pin (float32, canvas size) with exact coverage."""
    if len(scene.crosses) == 0:
        return
    cam_z = camera_height(camera, scene)
    wc, hc = canvas.size
    a, b = scene.arm_length / 2, scene.arm_width / 2
    quads = np.array([[[a, -b], [a, b], [-a, b], [-a, -b]], [[b, -a], [b, a], [-b, a], [-b, -a]],
                      [[b, -b], [b, b], [-b, b], [-b, -b]]])  # bar A, bar B, centre square
    surf = scene.surface_of(scene.crosses[:, :2])
    level = scene.levels["marker"]
    for k, (x, y, th) in enumerate(scene.crosses):
        H = homography(camera, T_world_robot, scene.z[k] - cam_z, canvas.K)
        c, sn = np.cos(th), np.sin(th)
        world = quads @ np.array([[c, sn], [-sn, c]]) + [x, y]
        q, wz = _apply(H, world.reshape(-1, 2))
        if np.any(wz <= 0) or not np.all(np.isfinite(q)):
            continue
        q = q.reshape(3, 4, 2)
        lo = np.floor(q.reshape(-1, 2).min(0) - 1).astype(int)
        hi = np.ceil(q.reshape(-1, 2).max(0) + 1).astype(int) + 1
        lo, hi = np.maximum(lo, 0), np.minimum(hi, [wc, hc])
        if np.any(hi - lo <= 0):
            continue
        w, h = hi - lo
        cov = (convex_coverage(q[0], lo[0], lo[1], w, h) + convex_coverage(q[1], lo[0], lo[1], w, h)
               - convex_coverage(q[2], lo[0], lo[1], w, h))
        if sid is not None:
            vis = (sid[lo[1] * s:hi[1] * s, lo[0] * s:hi[0] * s] == surf[k] + 1)
            cov *= vis.reshape(h, s, w, s).mean((1, 3))
        win = pin[lo[1]:hi[1], lo[0]:hi[0]]
        win += (level - win) * cov.astype(np.float32)


def render_frame(camera: Camera, T_world_robot, scene: CeilingScene, rng: np.random.Generator, *,
                 blur_px: float = 0.8, noise_sigma: float = 2.0, vignetting: float = 0.2,
                 jpeg_quality: int | None = None, supersample: int = 4) -> np.ndarray:
    """(h, w) uint8 grey image of the scene seen from robot pose T_world_robot (3,).

    blur_px: Gaussian blur sigma (pixels); noise_sigma: sensor noise (grey levels); vignetting:
    fractional darkening at the image corners; jpeg_quality: JPEG round trip when not None;
    supersample: canvas supersampling factor for the distractors (crosses are exact anyway).
    Deterministic given the rng state (only the noise draws from it).
    """
    T_world_robot = np.asarray(T_world_robot, float).reshape(3)
    if supersample < 1 or int(supersample) != supersample:
        raise ValueError(f"supersample must be a positive integer, got {supersample}")
    s = int(supersample)
    canvas = canvas_for(camera)
    ss_img, sid = _paint_pinhole(camera, T_world_robot, scene, canvas, s)
    if s > 1:
        pin = cv2.resize(ss_img, canvas.size, interpolation=cv2.INTER_AREA).astype(np.float32)
    else:
        pin = ss_img.astype(np.float32)
    _composite_crosses(camera, T_world_robot, scene, canvas, pin, sid, s)
    if canvas.map_u is not None:
        # sample the canvas at 2x the output resolution and area-average: an output pixel is the
        # mean over its footprint, also where the lens compresses the canvas
        img2 = cv2.remap(pin, canvas.map_u2, canvas.map_v2, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        img = cv2.resize(img2, camera.image_size, interpolation=cv2.INTER_AREA)
    else:
        img = pin
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if vignetting:
        img = img * _vignette(camera.image_size, camera.intrinsics[2:4], vignetting)
    if noise_sigma > 0:
        img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise_sigma)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out


_VIGNETTE_CACHE: dict = {}


def _vignette(size, centre, amount) -> np.ndarray:
    key = (tuple(size), tuple(np.round(centre, 6)), float(amount))
    if key not in _VIGNETTE_CACHE:
        w, h = size
        uu, vv = np.meshgrid(np.arange(w) - centre[0], np.arange(h) - centre[1])
        r2 = uu ** 2 + vv ** 2
        _VIGNETTE_CACHE[key] = (1.0 - amount * r2 / r2.max()).astype(np.float32)
    return _VIGNETTE_CACHE[key]


# ================================================================================== truth
def _occluded(camera, T_world_robot, scene: CeilingScene, pts_xyz) -> np.ndarray:
    """(P,) True where the segment from the optical centre to points (P, 3) is blocked."""
    xr, yr, tr = T_world_robot
    c, s = np.cos(tr), np.sin(tr)
    C = np.array([xr + c * camera.mount.x - s * camera.mount.y,
                  yr + s * camera.mount.x + c * camera.mount.y, camera_height(camera, scene)])
    D = pts_xyz - C  # (P, 3)
    occ = np.zeros(len(D), bool)
    for r in scene.regions:
        if r.z <= scene.base_z:  # bulkhead box [x0, x1] x [y0, y1] x [z, base_z]
            lo, hi = np.array([r.x0, r.y0, r.z]), np.array([r.x1, r.y1, scene.base_z])
            with np.errstate(divide="ignore", invalid="ignore"):
                t1, t2 = (lo - C) / D, (hi - C) / D
            tmin = np.nanmax(np.minimum(t1, t2), 1)
            tmax = np.nanmin(np.maximum(t1, t2), 1)
            occ |= (tmin < tmax) & (tmax > 0) & (tmin < 1 - 1e-9)
    above = pts_xyz[:, 2] > scene.base_z + 1e-9  # in a recess: must pass through its opening
    if np.any(above):
        t = (scene.base_z - C[2]) / D[above, 2]
        xy = C[:2] + t[:, None] * D[above, :2]
        inside = np.zeros(len(xy), bool)
        for r in scene.regions:
            if r.z > scene.base_z:
                inside |= r.contains(xy)
        occ[np.flatnonzero(above)[~inside]] = True
    return occ


def frame_truth(camera: Camera, T_world_robot, scene: CeilingScene, margin_px: float = 2.0):
    """Which crosses are in the frame, where (Camera.project) and whether they are whole.

    Returns ids (K,) of crosses whose centre projects inside the image (in front of the camera),
    q_px (K, 2) raw pixels, theta_i (K,) image angle (Camera.project's, in [0, pi/2)) and
    fully_visible (K,): every outline corner and edge midpoint is inside the image by margin_px,
    no height step hides any of them, and every outline corner lies on the ceiling surface that
    holds the centre (``scene.surface_of``; the renderer cuts a cross at its surface's edge).
    """
    T_world_robot = np.asarray(T_world_robot, float).reshape(3)
    n = len(scene.crosses)
    empty = (np.zeros(0, int), np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool))
    if n == 0:
        return empty
    cam_z = camera_height(camera, scene)
    depth = scene.z - cam_z
    if np.any(depth <= 0):
        raise ValueError("a cross is below the camera")
    # in front of the camera: p_cam z > 0
    A = np.stack([robot_from_world(T_world_robot, camera, d) for d in depth])
    p_cam = np.einsum("ij,nj->ni", camera.R_robot_cam.T,
                      np.einsum("nij,nj->ni", A, np.c_[scene.crosses[:, :2], np.ones(n)]))
    q, th = camera.project(T_world_robot[None], scene.crosses, depth)
    ok = (p_cam[:, 2] > 1e-6) & camera.in_image(q)
    ids = np.flatnonzero(ok)
    if len(ids) == 0:
        return empty
    outline = scene.cross_corners()[ids]  # (K, 12, 2)
    pts = np.concatenate([outline, 0.5 * (outline + np.roll(outline, -1, 1))], 1)  # (K, 24, 2)
    K, M = pts.shape[:2]
    d_pts = np.repeat(depth[ids], M)
    q_pts, _ = camera.project(T_world_robot[None], np.c_[pts.reshape(-1, 2), np.zeros(K * M)], d_pts)
    inside = camera.in_image(q_pts, margin_px).reshape(K, M)
    occ = _occluded(camera, T_world_robot, scene,
                    np.c_[pts.reshape(-1, 2), np.repeat(scene.z[ids], M)]).reshape(K, M)
    # the renderer draws a cross only on the surface holding its centre: a cross overhanging
    # that surface's edge (an arm past a bulkhead's edge) is drawn cut, so it is not whole
    surf = scene.surface_of(outline.reshape(-1, 2)).reshape(K, -1)
    same = (surf == scene.surface_of(scene.crosses[ids, :2])[:, None]).all(1)
    full = inside.all(1) & ~occ.any(1) & same
    return ids, q[ids], th[ids], full
