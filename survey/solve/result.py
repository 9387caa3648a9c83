"""``SurveyResult``: what ``solve_survey`` returns, and the summary ``survey solve`` prints.

Example:
    res = solve_survey(odo, camera, det_frame, det_uv, det_theta)
    print(res.summary()); write_map("map.yaml", res.map)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ceilnav.formats import Map, Poses
from survey.solve.graph import Graph


@dataclass
class SurveyResult:
    """The surveyed map (with covariances and flags), the poses and the residual statistics."""

    map: Map
    poses: Poses
    landmark_cov: np.ndarray  # (M, 3, 3)
    assoc: np.ndarray  # (K,) index into map per detection, -1: not used
    rms_px: float  # RMS pixel residual of the used detections
    landmark_rms_px: np.ndarray  # (M,) NaN for crosses without detections
    landmark_n_obs: np.ndarray  # (M,)
    flags: dict  # id -> list of flags ('unseen', 'anchor', 'existing', 'new')
    iterations: int
    cost: float
    rounds: int
    n_loop_closures: int
    verification: list = field(default_factory=list)  # stats per round
    timings: dict = field(default_factory=dict)
    graph: Graph | None = None  # the final factor graph (variables: poses, then map[:M])
    initial: tuple | None = None  # (poses (N, 3), crosses (M, 3)): front-end start for `graph`
    depth: np.ndarray | None = None  # (M,) solved ceiling depths above the optical centre
    depth_sigma: np.ndarray | None = None  # (M,) their marginal sigmas (NaN: not a variable)
    height_resolved: np.ndarray | None = None  # (M,) bool: off the reference ceiling, resolved
    calibration: object | None = None  # refine_calib: survey.solve.refine_calib.RefinedCalibration

    def summary(self, worst: int = 5) -> str:
        n_used = int((self.assoc >= 0).sum())
        lines = [f"landmarks: {len(self.map)} ({sum('new' in f for f in self.flags.values())} new)",
                 f"detections used: {n_used} of {len(self.assoc)}; loop closures: "
                 f"{self.n_loop_closures}; solve rounds: {self.rounds}, LM iterations: "
                 f"{self.iterations}",
                 f"RMS residual: {self.rms_px:.3f} px"]
        if self.height_resolved is not None and self.height_resolved.any():
            z = self.map.z[:len(self.height_resolved)][self.height_resolved]
            lines.append(f"crosses off the reference ceiling: {int(self.height_resolved.sum())}"
                         + (f" (z {np.nanmin(z):.3f} to {np.nanmax(z):.3f} m)"
                            if np.any(np.isfinite(z)) else " (no mount.z: heights not written)"))
        ok = np.isfinite(self.landmark_rms_px)
        order = np.flatnonzero(ok)[np.argsort(-self.landmark_rms_px[ok])][:worst]
        if len(order):
            lines.append("worst landmarks: " + ", ".join(
                f"{self.map.ids[j]} {self.landmark_rms_px[j]:.2f} px ({self.landmark_n_obs[j]} obs)"
                for j in order))
        if self.calibration is not None:
            lines.append(self.calibration.summary())
        unseen = [i for i, f in self.flags.items() if "unseen" in f]
        if unseen:
            lines.append(f"existing crosses not seen where the map says ({len(unseen)}): "
                         + ", ".join(unseen[:20]) + (" ..." if len(unseen) > 20 else ""))
        return "\n".join(lines)
