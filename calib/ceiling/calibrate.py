"""`calib ceiling`: f/h (and f, h), principal point, mirroring, mount, tilt and odometry scale
from a drive under known crosses.

Steps (docs/calibration.md, section 2):

1. A rough camera: the given intrinsics, or a pinhole with f = image width, principal point at
   the image centre; mount zero.
2. Scale bootstrap (association.bootstrap_depth): image distances against map distances of
   detection pairs matched by relative angle, voted over all frames.
3. For each mirroring (a discrete unknown: both are solved): global localization of frames with
   two or more crosses names the crosses; the mount's yaw comes from straight driving, the
   other frames' poses from odometry.
4. Joint robust solve (solve.py) of the calibration and every frame's pose, re-association by
   projection after each solve, until the association no longer changes. The detection noise is
   re-estimated from the residuals (pixel and angle separately) between rounds.
5. Observability (observability.py): parameters the data do not determine are fixed at their
   defaults and reported as such, then the rest is solved again. Sigmas are the marginal
   standard deviations at the solution.
6. The mirroring with the lower cost wins; the cost ratio says how clearly.

Example:
    from ceilnav.formats import read_drive, read_map, read_detections
    cal = calibrate_ceiling(read_drive("drive"), read_map("bay.yaml"),
                            read_detections("det.csv"), image_size=(640, 480))
    print(cal.summary_table())
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ceilnav.model.camera import Camera
from ceilnav.errors import CeilnavError
from ceilnav.formats import Detections, Drive, Map
from ceilnav.estimation.residuals import odometry_factors
from ceilnav.model.odometry import OdometryNoise

from calib.ceiling.association import (associate_by_projection, bootstrap_heights, global_fixes,
                                       initial_poses, mount_theta_from_fixes)
from calib.ceiling.observability import (EXPLAIN, marginal_covariance, schur_information,
                                         undetermined)
from calib.ceiling.params import camera_from_params, params_from_camera
from calib.ceiling.solve import Problem, noise_factors, solve

OUTLIER_COST = 25.0  # chi-square units charged per detection no cross explains (mirror choice)
CLEAR_RATIO = 2.0
EARLY_RATIO = 3.0  # after the first solve, a mirroring this much costlier is dropped  # the mirroring is "clear" when the other one costs this much more


@dataclass
class CeilingCalibration:
    """The result: the camera, what is determined (with sigmas), and what is not (and why)."""

    camera: Camera  # h_m always set (nominal when only k is determined)
    f_px: float | None  # None: not determined separately from h
    h_m: float | None
    k_px_per_m: float
    odometry_scale: float | None
    sigmas: dict  # name -> standard deviation, None when not determined
    not_observable: dict  # name -> one-line explanation (fixed at a default)
    mirrored: bool
    mirror_cost_ratio: float  # cost of the other mirroring / this one's (other's first solve
    #                           when it was dropped early)
    params: dict  # every parameter value used (estimated or fixed)
    estimated: list  # names estimated
    covariance: np.ndarray  # (P, P) of ``estimated``
    poses: np.ndarray  # (N, 3) robot poses, world frame
    frame_times: np.ndarray  # (N,)
    det_frame: np.ndarray  # (K,) associated detections: frame index
    det_landmark: np.ndarray  # (K,) map index
    det_rows: np.ndarray  # (K,) row of each in the detections given
    det_uv: np.ndarray  # (K, 2) their pixels
    residuals_px: np.ndarray  # (K, 2) projected - observed
    residuals_theta: np.ndarray  # (K,) rad
    n_detections: int
    sigma_px: float  # detection noise estimated from the residuals
    sigma_theta: float
    iterations: int
    intrinsics_given: bool
    warnings: list = field(default_factory=list)

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean(np.sum(self.residuals_px ** 2, 1))))

    def table_rows(self) -> list[tuple[str, str, str]]:
        """(parameter, value, sigma) rows, in display units (degrees for angles)."""
        deg = {"mount.theta", "tilt.roll", "tilt.pitch"}
        rows = []
        show = [("k_px_per_m", self.k_px_per_m), ("f_px", self.f_px), ("h_m", self.h_m),
                ("cx", self.params["cx"]), ("cy", self.params["cy"]),
                ("mount.x", self.params["mount.x"]), ("mount.y", self.params["mount.y"]),
                ("mount.theta", self.params["mount.theta"]), ("mount.z", self.params.get("mount.z")),
                ("tilt.roll", self.params["tilt.roll"]), ("tilt.pitch", self.params["tilt.pitch"]),
                ("odometry_scale", self.odometry_scale)]
        for name, v in show:
            if name == "mount.z" and v is None:
                continue
            s = self.sigmas.get(name)
            f = (lambda x: f"{np.degrees(x):.4f} deg") if name in deg else (lambda x: f"{x:.6g}")
            val = "null" if v is None else f(v)
            if name in self.not_observable and v is not None:
                val += " (fixed)"
            rows.append((name, val, "-" if s is None else f(s)))
        rows.append(("mirrored", str(self.mirrored), f"cost ratio {self.mirror_cost_ratio:.3g}"))
        return rows

    def summary_table(self) -> str:
        rows = self.table_rows()
        w = max(len(r[0]) for r in rows)
        v = max(len(r[1]) for r in rows)
        lines = [f"{'parameter':<{w}}  {'value':<{v}}  sigma"]
        lines += [f"{a:<{w}}  {b:<{v}}  {c}" for a, b, c in rows]
        lines.append(f"detections used {len(self.det_frame)} of {self.n_detections}, "
                     f"RMS {self.rms_px:.3f} px, noise {self.sigma_px:.3f} px / "
                     f"{np.degrees(self.sigma_theta):.3f} deg")
        for name, why in self.not_observable.items():
            lines.append(f"{name}: {why}")
        lines += [f"warning: {w_}" for w_ in self.warnings]
        return "\n".join(lines)


@dataclass
class _Hypothesis:
    mirrored: bool
    cost: float
    sol: object = None
    prob: object = None
    free: list = field(default_factory=list)
    fixed: list = field(default_factory=list)
    cov: np.ndarray | None = None
    sig: dict = field(default_factory=dict)
    reason: str = ""


def calibrate_ceiling(drive: Drive, known_map: Map, detections: Detections,
                      intrinsics: Camera | None = None, image_size=None,
                      sigma_px: float = 0.2, sigma_theta: float = np.radians(0.3),
                      odometry_noise: OdometryNoise = OdometryNoise(),
                      verbose: bool = False) -> CeilingCalibration:
    """Calibrate the camera on the robot from a drive under known crosses (see the module doc).

    intrinsics: a Camera whose lens (lensmodel, intrinsics, image size) is known, or None for a
    pinhole whose f/h and principal point are estimated (then ``image_size`` (w, h) is needed
    unless the drive's images have the camera's size). Detections may carry ``sigma_px``.
    """
    if drive.odometry is None:
        raise CeilnavError(f"{drive.folder if hasattr(drive, 'folder') else 'drive'}: no "
                           "odometry.csv; calib ceiling needs wheel odometry (the mount is "
                           "observed through it)")
    if len(known_map) < 2:
        raise CeilnavError("the map has fewer than 2 crosses: nothing to calibrate against")
    t = np.asarray(drive.frame_times, float)
    groups = detections.group_by_frame(t)
    n_det = len(detections)
    if n_det == 0:
        raise CeilnavError("no crosses detected in the drive: nothing to calibrate from (check "
                           "the images, or pass --detections)")
    odo = drive.odometry_at(t)
    base = _base_camera(drive, intrinsics, image_size)
    w, h = base.image_size
    uv = np.asarray(detections.uv, float)
    if (uv.min(0) < -0.5).any() or uv[:, 0].max() > w - 0.5 or uv[:, 1].max() > h - 0.5:
        raise CeilnavError(f"detections lie outside the {w}x{h} image: pass the camera's "
                           "--image-size (or --intrinsics)")
    theta = np.asarray(detections.theta, float)
    sig = detections.extra.get("sigma_px")
    sig = np.full(n_det, sigma_px) if sig is None else np.where(np.isfinite(sig), sig, sigma_px)

    xyt, z = known_map.xyt, known_map.z
    has_z, has_ref = bool(np.isfinite(z).any()), bool(np.isnan(z).any())
    cam1 = camera_from_params(base, False, {"h_m": 1.0})
    boot = bootstrap_heights(cam1, uv, theta, groups, xyt, z, base.focal_px)
    if boot is None:
        raise CeilnavError("no pairs of detections match pairs of map crosses: is it the right "
                           "map, and are the crosses in view?")
    f_init, h_init, mz_init, _ = boot
    if intrinsics is not None and has_z:  # the focal length is known: depths scale with it
        s = base.focal_px / f_init
        h_init = None if h_init is None else h_init * s
        zs = z[np.isfinite(z)]
        mz_init = float(np.median(zs)) - s * (float(np.median(zs)) - mz_init)
        f_init = base.focal_px
    if (has_ref and h_init is None) or (has_z and mz_init is None):
        raise CeilnavError("could not find the scale of every ceiling level from the detections")
    params0 = params_from_camera(base)
    params0.update({"h_m": h_init if has_ref else None, "mount.theta": 0.0,
                    "odometry_scale": 1.0, "f_px": f_init})
    if has_z:
        params0["mount.z"] = mz_init
    if intrinsics is None:
        base = camera_from_params(base, False, {"f_px": f_init})
    free = ([] if intrinsics is not None else ["f_px", "cx", "cy"]) + ["tilt.roll", "tilt.pitch"]
    free += (["h_m"] if has_ref else []) + (["mount.z"] if has_z else [])
    free += ["mount.x", "mount.y", "mount.theta", "odometry_scale"]
    _, _, odo_d, odo_L = odometry_factors(odo, odometry_noise)
    data = dict(base=base, xyt=xyt, z=z, uv=uv, theta=theta, groups=groups, sig=sig,
                sigma_theta=sigma_theta, odo=odo, odo_d=odo_d, odo_L=odo_L)
    # both mirrorings to a first solve; the clearly worse one stops there
    hyps = sorted((_start_hypothesis(m, params0, free, data, verbose) for m in (False, True)),
                  key=lambda hy: hy.cost)
    best, other = hyps
    if best.sol is None:
        raise CeilnavError("global localization placed too few frames against the map with "
                           f"either mirroring ({best.reason}): check the map, the detections "
                           "and --image-size")
    if other.sol is not None and other.cost < EARLY_RATIO * best.cost:
        hyps = sorted((_finish_hypothesis(hy, data, verbose) for hy in hyps),
                      key=lambda hy: hy.cost)
        best, other = hyps
    else:
        best = _finish_hypothesis(best, data, verbose)
    ratio = other.cost / max(best.cost, 1e-300)
    return _result(best, ratio, intrinsics is not None, has_z, has_ref, t, n_det, base)


def _base_camera(drive, intrinsics, image_size) -> Camera:
    if intrinsics is not None:
        if image_size is not None and tuple(image_size) != tuple(intrinsics.image_size):
            raise CeilnavError(f"--image-size {image_size[0]}x{image_size[1]} differs from the "
                               f"intrinsics' {intrinsics.image_size[0]}x{intrinsics.image_size[1]}")
        return Camera(intrinsics.lensmodel, intrinsics.intrinsics, intrinsics.image_size)
    if image_size is None:
        img = drive.load_image(0)
        image_size = (img.shape[1], img.shape[0])
    w, h = (int(s) for s in image_size)
    return Camera.pinhole(float(w), (w - 1) / 2, (h - 1) / 2, (w, h))


def _progress(it, verbose, desc):
    if not verbose:
        return it
    from tqdm import tqdm

    return tqdm(it, desc=desc, leave=False)


def _problem(data, assign, mirrored, sp_scale, st_scale):
    rows = np.flatnonzero(assign >= 0)
    frame = np.empty(len(data["uv"]), int)
    for i, g in enumerate(data["groups"]):
        frame[g] = i
    return Problem(data["base"], mirrored, data["xyt"], data["z"], frame[rows], assign[rows],
                   data["uv"][rows], data["theta"][rows], data["sig"][rows] * sp_scale,
                   data["sigma_theta"] * st_scale, data["odo_d"], data["odo_L"],
                   len(data["groups"])), rows


def _comparison_cost(sol, rows, n_det, sp_s, st_s) -> float:
    """Cost with the nominal noise, capped per detection, plus a charge per unexplained one."""
    m2 = np.sum((sol.det_residual * np.r_[sp_s, sp_s, st_s]) ** 2, 1)
    return float(np.minimum(m2, OUTLIER_COST).sum() + OUTLIER_COST * (n_det - len(rows)))


def _start_hypothesis(mirrored, params0, free, data, verbose=False) -> _Hypothesis:
    """Global fixes, initial poses, a first solve and re-association; its comparison cost."""
    n_det = len(data["uv"])
    n = len(data["groups"])
    params = dict(params0)
    cam = camera_from_params(data["base"], mirrored, params)
    fixes = global_fixes(cam, data["xyt"], data["z"], data["uv"], data["theta"], data["groups"],
                         verbose=verbose)
    if len(fixes) < max(3, 0.02 * n):
        return _Hypothesis(mirrored, OUTLIER_COST * n_det,
                           reason=f"{len(fixes)} frames placed with mirrored={mirrored}")
    mt = mount_theta_from_fixes(fixes, data["odo"])
    params["mount.theta"] = 0.0 if mt is None else mt
    poses = initial_poses(fixes, data["odo"], params["mount.theta"])
    assign = np.full(n_det, -1)
    for _, rows, a in fixes.values():
        assign[rows] = a
    for gate_px, gate_deg in ((25.0, 4.0), (10.0, 2.0)):  # two rounds: solve, re-associate
        prob, rows = _problem(data, assign, mirrored, 1.0, 1.0)
        sol = solve(prob, poses, params, free, max_iterations=15)
        poses, params = sol.poses, sol.params
        assign = associate_by_projection(prob.camera(params), poses, data["xyt"], data["z"],
                                         data["uv"], data["theta"], data["groups"], gate_px,
                                         np.radians(gate_deg))
    hy = _Hypothesis(mirrored, _comparison_cost(sol, rows, n_det, 1.0, 1.0), sol, prob,
                     list(free))
    hy.assign, hy.sp_s, hy.st_s = assign, 1.0, 1.0
    return hy


def _finish_hypothesis(hy: _Hypothesis, data, verbose) -> _Hypothesis:
    """Solve and re-associate until stable; fix what is undetermined; solve again."""
    n_det, n = len(data["uv"]), len(data["groups"])
    mirrored, free = hy.mirrored, list(hy.free)
    poses, params, assign = hy.sol.poses, dict(hy.sol.params), hy.assign
    sp_s, st_s = hy.sp_s, hy.st_s
    fixed: list[str] = []
    for stage in _progress(range(2), verbose, f"solve (mirrored={mirrored})"):
        for rnd in range(6):
            prob, rows = _problem(data, assign, mirrored, sp_s, st_s)
            sol = solve(prob, poses, params, free)
            poses, params = sol.poses, sol.params
            if len(rows) > 10:  # detection noise from the residuals, pixels and angle apart
                fp, ft = noise_factors(sol, len(rows))
                sp_s, st_s = sp_s * fp, st_s * ft
            cam = prob.camera(params)
            gate_px = max(6 * sp_s * float(np.median(data["sig"])), 1.0)
            gate_t = max(6 * st_s * data["sigma_theta"], np.radians(0.5))
            new = associate_by_projection(cam, poses, data["xyt"], data["z"], data["uv"],
                                          data["theta"], data["groups"], gate_px, gate_t)
            if np.array_equal(new, assign):
                break
            assign = new
        if stage == 0:
            S = schur_information(sol.J, n)
            fixed = undetermined(S, free, params)
            if not fixed:
                break
            defaults = _defaults(data["base"], params)
            for name in fixed:
                params[name] = defaults[name]
            free = [f for f in free if f not in fixed]
    prob, rows = _problem(data, assign, mirrored, sp_s, st_s)
    sol = solve(prob, poses, params, free)
    S = schur_information(sol.J, n)
    cov, sig = marginal_covariance(S, free, sol.params)
    cost = _comparison_cost(sol, rows, n_det, sp_s, st_s)
    hy = _Hypothesis(mirrored, cost, sol, prob, free, fixed, cov, sig)
    hy.rows = rows
    return hy


def _defaults(base: Camera, params: dict) -> dict:
    w, h = base.image_size
    return {"cx": (w - 1) / 2, "cy": (h - 1) / 2, "f_px": base.focal_px, "tilt.roll": 0.0,
            "tilt.pitch": 0.0, "mount.x": 0.0, "mount.y": 0.0, "mount.theta": 0.0,
            "odometry_scale": 1.0, "h_m": params.get("h_m"), "mount.z": params.get("mount.z")}


def _result(hy: _Hypothesis, ratio, intrinsics_given, has_z, has_ref, t, n_det, base):
    sol, prob = hy.sol, hy.prob
    p = dict(sol.params)
    cam = prob.camera(p)
    sig = dict(hy.sig)
    not_obs = {name: EXPLAIN[name] for name in hy.fixed}
    f_known = intrinsics_given or "f_px" in hy.free
    # the reference ceiling: h_m, or with heights only the median depth of the crosses seen
    if has_ref:
        h_ref = p["h_m"]
    else:
        h_ref = float(np.median(cam.depth_of(prob.map_z[prob.landmark])))
        sig["h_m"] = sig.get("mount.z")
    cam = Camera(cam.lensmodel, cam.intrinsics, cam.image_size, cam.mirrored, cam.mount,
                 cam.tilt, h_ref)
    k = cam.focal_px / h_ref
    # sigma of k = f / h from the covariance of (f, h)
    g = np.zeros(len(hy.free))
    if "f_px" in hy.free:
        g[hy.free.index("f_px")] = 1.0 / h_ref
    if "h_m" in hy.free:
        g[hy.free.index("h_m")] = -k / h_ref
    if "mount.z" in hy.free and not has_ref:
        g[hy.free.index("mount.z")] = k / h_ref
    sig["k_px_per_m"] = float(np.sqrt(g @ hy.cov @ g)) if g.any() else None
    for name in hy.fixed:
        sig[name] = None
    f_px, h_m = (cam.focal_px, h_ref) if f_known else (None, None)
    if not f_known:
        sig["f_px"] = sig["h_m"] = None
        not_obs.setdefault("h_m", EXPLAIN["h_m"])
        not_obs.setdefault("f_px", EXPLAIN["f_px"])
    odo_scale = p.get("odometry_scale") if "odometry_scale" not in hy.fixed else None
    warnings = []
    if ratio < CLEAR_RATIO:
        warnings.append(f"the mirroring is not clear: the other one costs only {ratio:.3g} "
                        "times more; drive more under the crosses")
    r = sol.det_residual
    sp = float(np.median(prob.sigma_px))
    return CeilingCalibration(
        camera=cam, f_px=f_px, h_m=h_m, k_px_per_m=float(k), odometry_scale=odo_scale,
        sigmas=sig, not_observable=not_obs, mirrored=hy.mirrored, mirror_cost_ratio=float(ratio),
        params=p, estimated=list(hy.free), covariance=hy.cov, poses=sol.poses, frame_times=t,
        det_frame=prob.frame, det_landmark=prob.landmark, det_rows=hy.rows, det_uv=prob.uv,
        residuals_px=sol.pixel_residual,
        residuals_theta=r[:, 2] * prob.sigma_theta, n_detections=n_det, sigma_px=sp,
        sigma_theta=float(prob.sigma_theta), iterations=sol.iterations,
        intrinsics_given=intrinsics_given, warnings=warnings)
