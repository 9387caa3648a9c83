"""``SurveyOptions``: the noise models, robust loss, verification and gauge of ``survey solve``.

Example:
    opt = SurveyOptions(sigma_px=0.2, pose_covariances=True)
    res = solve_survey(odo, camera, det_frame, det_uv, det_theta, options=opt)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ceilnav.model.odometry import OdometryNoise
from survey.solve.frontend import FrontendOptions


@dataclass(frozen=True)
class SurveyOptions:
    """Noise models, robust loss, verification and the gauge. Units: m, rad, px."""

    sigma_px: float = 0.3  # detection centre sigma when the detections carry none
    sigma_theta: float = np.radians(0.5)  # image-angle sigma
    odometry_noise: OdometryNoise = OdometryNoise()
    odometry_inflate: float = 1.0  # scales the odometry covariance in the bundle adjustment
    huber_k: float = 3.0  # Huber threshold on the whitened detection residual norm
    outlier_p: float = 1e-4  # verification gate (chi-square, 3 dof)
    min_observations: int = 3  # a cross needs this many detections
    merge_m: float = 0.05
    merge_rad: float = np.radians(2.0)
    max_rounds: int = 5  # solve / verify rounds
    max_iterations: int = 50  # LM iterations per solve
    anchor_sigma_xy: float = 1e-4  # anchors without a covariance of their own
    anchor_sigma_theta: float = np.radians(0.01)
    align_tol_m: float = 0.25  # matching the survey to anchors / an existing map
    align_tol_rad: float = np.radians(3.0)
    refine_existing: bool = False  # existing crosses move (as priors with their covariance)
    pose_covariances: bool = False
    unseen_margin_px: float = 40.0  # an existing cross this far inside an image is expected
    solve_heights: bool | None = None  # per-cross depth as a variable; None: when the calib
    # has h_m and mount.z (so heights can be written); True: whenever it has h_m
    height_prior_sigma: float = 0.002  # m: the prior toward h_m (about the calibration's own)
    height_prior_k: float = 2.0  # its Huber threshold (whitened): linear beyond 4 mm
    height_sigma_max: float = 0.005  # m: a height is written only with a marginal sigma below
    refine_calib: bool = False  # refine the calibration too (survey.solve.refine_calib)
    frontend: FrontendOptions = field(default_factory=FrontendOptions)
