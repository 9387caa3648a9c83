"""`calib check`: judge a calibration by what the runtime localizer does with it.

The drive is localized by the localizer the robot runs (ceilnav.localize.drive) with the
calibration and the map. Then:

- **Reprojection residuals**: in every frame with a pose ('ok' or 'ambiguous'), each detection
  is paired with the nearest map cross projected through the calibrated camera (``Camera.project``,
  within ``gate_px`` and 3 degrees modulo pi/2); residual = detected - projected, in pixels. RMS
  (per detection, both axes), median, 90th, 99th percentile and maximum of the residual length.
- **Pose consistency against odometry**: for consecutive frames with poses, the increment of the
  localizer's poses is compared with the odometry increment (times the calibration's
  ``odometry_scale`` when it has one): ``e = between(P_i, P_i+1) - (s d_xy, d_theta)``, with
  covariance ``J_i C_i J_i^T + J_i+1 C_i+1 J_i+1^T + Q_i`` (pose covariances C from the
  localizer, Q from the odometry noise model). ``NEES = e^T cov^-1 e`` has 3 degrees of freedom;
  consecutive filter outputs are positively correlated, so a consistent calibration gives a mean
  at or below 3. A wrong mount offset or yaw shows up as large values during rotations in place
  and driving. ``jumps``: increments off by more than 5 cm or 3 degrees.
- **Status**: the share of frames 'ok', 'ambiguous', 'lost', and relocalizations.

Example:
    from ceilnav.formats import read_calib, read_detections, read_drive, read_map
    res = check_calibration(read_drive("drive"), read_calib("calib.yaml"), read_map("bay.yaml"),
                            read_detections("det.csv"))
    print(res.table())
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from ceilnav.model import se2
from ceilnav.model.angles import quarter_diff, wrap_pi
from ceilnav.formats import Calibration, Detections, Drive, Map
from ceilnav.localize.drive import localize_drive
from ceilnav.localize.localizer import LocalizerConfig
from ceilnav.model.odometry import relative_motion


@dataclass
class CheckResult:
    """Numbers of a check; ``residuals_px`` (K, 2) and ``nees`` (E,) for plots."""

    n_frames: int
    share_ok: float
    share_ambiguous: float
    share_lost: float
    relocalizations: int
    n_residuals: int
    rms_px: float
    p50_px: float
    p90_px: float
    p99_px: float
    max_px: float
    rms_theta_deg: float
    n_increments: int
    nees_mean: float
    nees_share_over_p99: float  # share of increments with NEES above the chi2(3) 99 % point
    jumps: int
    residuals_px: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 2)))
    nees: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    poses: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("residuals_px", "nees", "poses"):
            d.pop(k)
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in d.items()}

    def rows(self) -> list[tuple[str, str]]:
        return [
            ("frames", f"{self.n_frames} ({100 * self.share_ok:.1f} % ok, "
                       f"{100 * self.share_ambiguous:.1f} % ambiguous, "
                       f"{100 * self.share_lost:.1f} % lost; {self.relocalizations} relocalizations)"),
            ("reprojection RMS", f"{self.rms_px:.3f} px over {self.n_residuals} detections"),
            ("residual p50 / p90 / p99 / max",
             f"{self.p50_px:.3f} / {self.p90_px:.3f} / {self.p99_px:.3f} / {self.max_px:.3f} px"),
            ("angle residual RMS", f"{self.rms_theta_deg:.3f} deg"),
            ("pose vs odometry NEES mean", f"{self.nees_mean:.2f} over {self.n_increments} "
                                           "increments (<= 3: consistent)"),
            ("NEES above chi2 99 %", f"{100 * self.nees_share_over_p99:.1f} % (1 % expected)"),
            ("jumps (> 5 cm or 3 deg)", f"{self.jumps}"),
        ]

    def table(self) -> str:
        rows = self.rows()
        w = max(len(k) for k, _ in rows)
        return "\n".join(f"{k:<{w}}  {v}" for k, v in rows)


def check_calibration(drive: Drive, calib: Calibration, known_map: Map, detections: Detections,
                      config: LocalizerConfig | None = None, gate_px: float = 5.0,
                      progress=None) -> CheckResult:
    """Localize the drive with the runtime localizer and measure residuals and consistency.

    config: the localizer's settings; by default its defaults with the detection noise the
    calibration estimated (``sigma_px``, ``sigma_theta`` kept in calib.yaml by calib ceiling).
    """
    if config is None:
        config = LocalizerConfig()
        kw = {k: float(calib.extra[k]) for k in ("sigma_px", "sigma_theta")
              if isinstance(calib.extra.get(k), (int, float))}
        config = replace(config, **kw)
    loc = localize_drive(drive, calib, known_map, detections, config, progress)
    poses = loc.poses
    # the filter's own covariances: the map's and the mount's errors are biases that cancel in
    # frame-to-frame increments, so the reported covariance's terms for them do not apply here
    filter_cov = np.array([np.full((3, 3), np.nan) if o.filter_cov is None else o.filter_cov
                           for o in loc.outputs])
    cam = calib.camera
    st = np.array(poses.status)
    n = len(st)
    has = st != "lost"
    # reprojection residuals
    rows = detections.group_by_frame(drive.frame_times)
    depth = cam.depth_of(known_map.z)
    res, res_t = [], []
    for i in np.flatnonzero(has):
        r = rows[i]
        if len(r) == 0:
            continue
        q, th = cam.project(poses.xyt[i][None], known_map.xyt, depth)
        d = np.linalg.norm(detections.uv[r][:, None] - q[None], axis=-1)  # (R, M)
        dt = np.abs(quarter_diff(detections.theta[r][:, None], th[None]))
        d = np.where(dt < np.radians(3.0), d, np.inf)
        j = d.argmin(1)
        ok = d[np.arange(len(r)), j] < gate_px
        res.append(detections.uv[r][ok] - q[j[ok]])
        res_t.append(quarter_diff(detections.theta[r][ok], th[j[ok]]))
    res = np.concatenate(res) if res else np.zeros((0, 2))
    res_t = np.concatenate(res_t) if res_t else np.zeros(0)
    length = np.linalg.norm(res, axis=1)
    pct = (lambda p: float(np.percentile(length, p))) if len(length) else (lambda p: float("nan"))
    # pose increments against odometry
    nees, jumps = [], 0
    if drive.odometry is not None:
        odo = drive.odometry_at(drive.frame_times)
        scale = calib.extra.get("odometry_scale")
        scale = float(scale) if isinstance(scale, (int, float)) else 1.0
        noise = config.odometry_noise
        for i in np.flatnonzero(has[:-1] & has[1:]):
            a, b = poses.xyt[i], poses.xyt[i + 1]
            d = relative_motion(odo[i], odo[i + 1])
            inc = se2.between(a, b)
            e = np.r_[inc[:2] - scale * d[:2], wrap_pi(inc[2] - d[2])]
            c, s = np.cos(a[2]), np.sin(a[2])
            Ja = np.array([[-c, -s, inc[1]], [s, -c, -inc[0]], [0, 0, -1.0]])
            Jb = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])
            Ca, Cb = filter_cov[i], filter_cov[i + 1]
            if not (np.all(np.isfinite(Ca)) and np.all(np.isfinite(Cb))):
                continue
            C = Ja @ Ca @ Ja.T + Jb @ Cb @ Jb.T + noise.covariance(d)
            nees.append(float(e @ np.linalg.solve(C, e)))
            jumps += int(np.hypot(e[0], e[1]) > 0.05 or abs(e[2]) > np.radians(3.0))
    nees = np.array(nees)
    counts = loc.counts
    return CheckResult(
        n_frames=n, share_ok=counts["ok"] / max(n, 1),
        share_ambiguous=counts["ambiguous"] / max(n, 1), share_lost=counts["lost"] / max(n, 1),
        relocalizations=loc.relocalizations, n_residuals=len(res),
        rms_px=float(np.sqrt(np.mean(length ** 2))) if len(res) else float("nan"),
        p50_px=pct(50), p90_px=pct(90), p99_px=pct(99),
        max_px=float(length.max()) if len(res) else float("nan"),
        rms_theta_deg=float(np.degrees(np.sqrt(np.mean(res_t ** 2)))) if len(res_t) else float("nan"),
        n_increments=len(nees), nees_mean=float(nees.mean()) if len(nees) else float("nan"),
        nees_share_over_p99=float(np.mean(nees > chi2.ppf(0.99, 3))) if len(nees) else float("nan"),
        jumps=jumps, residuals_px=res, nees=nees, poses=poses.xyt)
