"""How well the runtime localizer relocalizes every frame of a drive against the map.

Counts of the statuses ('ok', 'ambiguous', 'lost') and of global relocalizations; with true poses
(a simulated drive's ``truth/poses.csv``), the errors of the 'ok' frames:

    position error  e_xy = |p_xy - p_true_xy|           (m)
    heading error   e_th = wrap_pi(p_theta - p_true_theta)  (rad)

twice: as they are (the map's frame must then be the truth's, e.g. an anchored survey or the true
map), and after the best rigid motion of the plane that takes the localized positions onto the
true ones (Kabsch in 2-D), which removes a map gauge (a survey without anchors is in the frame of
its first pose) and leaves the shape error.

Example:
    >>> # s = summarize_relocalization(loc.poses, loc.relocalizations, truth_poses)
    >>> # s.counts["ok"], s.position_rms_m
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ceilnav.model.angles import wrap_pi
from ceilnav.formats import Poses

TRUTH_TIME_TOL = 1e-4  # s: a truth pose belongs to a frame within this


@dataclass
class Relocalization:
    """Status counts and, with truth, error statistics of the 'ok' frames (NaN without)."""

    n_frames: int
    counts: dict  # status -> frames
    relocalizations: int
    has_truth: bool = False
    err_xy_m: np.ndarray | None = None  # (N,) per frame, NaN where not ok or no truth
    err_theta: np.ndarray | None = None  # (N,) rad
    position_rms_m: float = float("nan")
    position_median_m: float = float("nan")
    position_p95_m: float = float("nan")
    position_max_m: float = float("nan")
    heading_rms_rad: float = float("nan")
    heading_max_rad: float = float("nan")
    aligned_position_rms_m: float = float("nan")
    aligned_heading_rms_rad: float = float("nan")

    def rows(self) -> list[tuple[str, str]]:
        """(quantity, value) rows for a table."""
        c = self.counts
        out = [("frames", str(self.n_frames)),
               ("ok / ambiguous / lost", f"{c['ok']} / {c['ambiguous']} / {c['lost']}"),
               ("global relocalizations", str(self.relocalizations))]
        if self.has_truth:
            mm = 1e3
            out += [("position error RMS (ok frames)", f"{mm * self.position_rms_m:.2f} mm"),
                    ("position error median / p95 / max",
                     f"{mm * self.position_median_m:.2f} / {mm * self.position_p95_m:.2f} / "
                     f"{mm * self.position_max_m:.2f} mm"),
                    ("heading error RMS / max",
                     f"{np.degrees(self.heading_rms_rad):.3f} / "
                     f"{np.degrees(self.heading_max_rad):.3f} deg"),
                    ("after a rigid alignment: position / heading RMS",
                     f"{mm * self.aligned_position_rms_m:.2f} mm / "
                     f"{np.degrees(self.aligned_heading_rms_rad):.3f} deg")]
        else:
            out.append(("errors against truth", "no truth poses for this drive"))
        return out


def find_truth(drive_folder) -> Path | None:
    """The true poses of a simulated drive: DRIVE/truth/poses.csv or DRIVE/../truth/poses.csv
    (``survey simulate`` writes OUTDIR/drive and OUTDIR/truth), else None."""
    drive_folder = Path(drive_folder)
    for p in (drive_folder / "truth" / "poses.csv", drive_folder.parent / "truth" / "poses.csv"):
        if p.is_file():
            return p
    return None


def truth_at(truth: Poses, t) -> np.ndarray:
    """(N, 3) true poses at the frame times t, NaN where truth has no pose within the tolerance."""
    t = np.asarray(t, float)
    out = np.full((len(t), 3), np.nan)
    if len(truth) == 0:
        return out
    j = np.clip(np.searchsorted(truth.t, t), 0, len(truth) - 1)
    jl = np.clip(j - 1, 0, len(truth) - 1)
    j = np.where(np.abs(truth.t[jl] - t) < np.abs(truth.t[j] - t), jl, j)
    ok = np.abs(truth.t[j] - t) <= TRUTH_TIME_TOL
    out[ok] = truth.xyt[j[ok]]
    return out


def rigid_fit_2d(a, b) -> tuple[np.ndarray, np.ndarray]:
    """R (2, 2), t (2,) minimising sum |R a_i + t - b_i|^2 (Kabsch; a, b (N, 2), N >= 2)."""
    ca, cb = a.mean(0), b.mean(0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    R = vt.T @ np.diag([1.0, d]) @ u.T
    return R, cb - R @ ca


def summarize_relocalization(poses: Poses, relocalizations: int,
                             truth: Poses | None = None) -> Relocalization:
    """Counts, and with ``truth`` the error statistics; see the module doc."""
    st = np.array(poses.status)
    counts = {s: int((st == s).sum()) for s in ("ok", "ambiguous", "lost")}
    rep = Relocalization(len(poses), counts, int(relocalizations))
    if truth is None:
        return rep
    tr = truth_at(truth, poses.t)
    ok = (st == "ok") & np.all(np.isfinite(tr), axis=1)
    rep.has_truth = True
    rep.err_xy_m = np.full(len(poses), np.nan)
    rep.err_theta = np.full(len(poses), np.nan)
    if not ok.any():
        return rep
    e = poses.xyt[ok] - tr[ok]
    exy = np.hypot(e[:, 0], e[:, 1])
    eth = wrap_pi(e[:, 2])
    rep.err_xy_m[ok], rep.err_theta[ok] = exy, eth
    rep.position_rms_m = float(np.sqrt(np.mean(exy ** 2)))
    rep.position_median_m = float(np.median(exy))
    rep.position_p95_m = float(np.percentile(exy, 95))
    rep.position_max_m = float(exy.max())
    rep.heading_rms_rad = float(np.sqrt(np.mean(eth ** 2)))
    rep.heading_max_rad = float(np.abs(eth).max())
    if ok.sum() >= 2:
        R, t = rigid_fit_2d(poses.xyt[ok, :2], tr[ok, :2])
        a = poses.xyt[ok, :2] @ R.T + t
        rep.aligned_position_rms_m = float(np.sqrt(np.mean(np.sum((a - tr[ok, :2]) ** 2, 1))))
        dth = wrap_pi(eth + np.arctan2(R[1, 0], R[0, 0]))
        rep.aligned_heading_rms_rad = float(np.sqrt(np.mean(dth ** 2)))
    return rep
