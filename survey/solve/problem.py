"""``SurveyProblem``: the inputs of a survey, checked once and prepared for every stage.

What no stage changes: the drive's odometry (N, 3) and detections (K), their sigmas, the
detections on the ceiling through ``Camera.unproject`` (rays, and ``planar_obs``: the ceiling
point ``p`` and arm angle ``phi`` at h_m in the robot frame), the detections grouped by frame,
the odometry factors of the graph, the known crosses (anchors or an existing map) and the
options. ``rebuilt`` makes the same problem with another camera or options (the passes of
``--refine-calib``).

Example:
    pb = SurveyProblem.build(odo, camera, det_frame, det_uv, det_theta)
    pb.n, pb.k, pb.heights, pb.known_name
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ceilnav.errors import CeilnavError
from ceilnav.estimation.residuals import odometry_factors
from ceilnav.formats import Map
from ceilnav.model.camera import Camera, CeilingRays
from ceilnav.model.observations import PlanarObs, planar_obs
from survey.solve.graph import Graph
from survey.solve.options import SurveyOptions


@dataclass(frozen=True, eq=False)
class SurveyProblem:
    """The checked inputs (see the module doc). N frames, K detections."""

    camera: Camera
    odometry: np.ndarray  # (N, 3) odometry poses per frame
    det_frame: np.ndarray  # (K,) frame of each detection
    uv: np.ndarray  # (K, 2) px
    theta: np.ndarray  # (K,) image angles
    sigma_px: np.ndarray  # (K,) the detections' own, or options.sigma_px where none or bad
    sigma_theta: np.ndarray  # (K,) options.sigma_theta
    frame_times: np.ndarray  # (N,) s, for the output poses
    anchors: Map | None
    existing: Map | None
    options: SurveyOptions
    progress: object  # progress(step, n) or None
    rays: CeilingRays  # (K,) the detections through Camera.unproject
    obs: PlanarObs  # (K,) their ceiling points and arm angles at h_m, robot frame
    frame_rows: list  # N arrays: the detections of each frame, in input order
    base: Graph  # the odometry factors and Huber threshold; no crosses yet
    det_sigma_px: object = None  # the given per-detection sigmas, for ``rebuilt``

    @classmethod
    def build(cls, odometry, camera: Camera, det_frame, det_uv, det_theta, det_sigma_px=None,
              frame_times=None, anchors: Map | None = None, existing: Map | None = None,
              options: SurveyOptions = SurveyOptions(), progress=None) -> "SurveyProblem":
        """Check and prepare the inputs of ``solve_survey`` (same arguments); CeilnavError on
        bad input."""
        opt = options
        odo = np.asarray(odometry, float).reshape(-1, 3)
        n = len(odo)
        det_frame = np.asarray(det_frame, int).reshape(-1)
        k = len(det_frame)
        uv = np.asarray(det_uv, float).reshape(k, 2)
        theta = np.asarray(det_theta, float).reshape(k)
        if n < 2:
            raise CeilnavError("survey solve needs a drive of at least 2 frames with odometry")
        if k and (det_frame.min() < 0 or det_frame.max() >= n):
            raise CeilnavError(f"detections refer to frames outside 0..{n - 1}")
        sig = np.full(k, opt.sigma_px) if det_sigma_px is None else np.asarray(det_sigma_px,
                                                                                float)
        sig = np.where(np.isfinite(sig) & (sig > 0), sig, opt.sigma_px)
        sig_t = np.full(k, opt.sigma_theta)
        t_frames = (np.arange(n, dtype=float) if frame_times is None
                    else np.asarray(frame_times, float))
        if anchors is not None and existing is not None:
            raise CeilnavError("give anchors or an existing map, not both (the existing map "
                               "anchors)")
        order = np.argsort(det_frame, kind="stable")
        bounds = np.searchsorted(det_frame[order], np.arange(n + 1))
        frame_rows = [order[bounds[i]:bounds[i + 1]] for i in range(n)]
        rays = camera.unproject(uv, theta)
        obs = planar_obs(camera, rays, sig, sig_t)
        oi, oj, od, osq = odometry_factors(odo, opt.odometry_noise, opt.odometry_inflate)
        base = replace(Graph.empty(n, 0), odo_i=oi, odo_j=oj, odo_delta=od, odo_sqrt_info=osq,
                       huber_k=opt.huber_k)
        return cls(camera, odo, det_frame, uv, theta, sig, sig_t, t_frames, anchors, existing,
                   opt, progress, rays, obs, frame_rows, base, det_sigma_px)

    def rebuilt(self, camera: Camera | None = None,
                options: SurveyOptions | None = None) -> "SurveyProblem":
        """The same drive and known crosses with another camera and / or options."""
        return SurveyProblem.build(self.odometry, camera or self.camera, self.det_frame, self.uv,
                                   self.theta, self.det_sigma_px, self.frame_times, self.anchors,
                                   self.existing, options or self.options, self.progress)

    @property
    def n(self) -> int:
        """N: frames."""
        return len(self.odometry)

    @property
    def k(self) -> int:
        """K: detections."""
        return len(self.det_frame)

    @property
    def heights(self) -> bool:
        """Is every cross's ceiling depth a variable (``SurveyOptions.solve_heights``)?"""
        cam, want = self.camera, self.options.solve_heights
        return cam.h_m is not None and (want if want is not None else cam.mount.z is not None)

    @property
    def start_depth(self) -> float:
        """The depth a cross starts at: the calibration's h_m (NaN without)."""
        return np.nan if self.camera.h_m is None else float(self.camera.h_m)

    @property
    def known(self) -> Map | None:
        """The known crosses: the anchors or the existing map (or None)."""
        return self.anchors if self.anchors is not None else self.existing

    @property
    def known_name(self) -> str:
        return "anchors" if self.anchors is not None else "existing map"

    @property
    def fixed_known(self) -> bool:
        """Are the known crosses fixed variables (an existing map, not ``refine_existing``)?"""
        return self.existing is not None and not self.options.refine_existing

    def stage_progress(self, step: str):
        """progress(n) for a stage named ``step``, or None."""
        p = self.progress
        return (lambda m: p(step, m)) if p else None
