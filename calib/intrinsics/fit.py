"""Fit a lens model to board detections with mrcal, staged as ``mrcal-calibrate-cameras`` does.

One camera, Nimages board observations. The cost is mrcal's: the sum over every board point seen
of ``|project(T_cam_board_k p_ij) - q_kij|^2`` (pixels, unit weights) plus mrcal's regularisation
terms (always on: a splined model does not factorise without them).

Stages (each an ``mrcal.optimize`` call on the same arrays):

1. ``mrcal.seed_stereographic``: LENSMODEL_STEREOGRAPHIC core from a focal guess and a PnP pose per
   image (several focal guesses are tried when none is given; the best core solve wins);
2. geometry only (board poses), stereographic core fixed, no outlier rejection, no regularisation;
3. geometry and the stereographic core ``fx, fy, cx, cy``;
4. the full model: the core carried over, new distortion terms ~1e-6 (OpenCV's rational terms
   1e-9), outlier rejection and regularisation on; for splined models the core stays fixed (it
   is redundant with the spline) as in mrcal-calibrate-cameras;
5. optionally (``board_warp``) the board's flatness deviation as well.

The RMS reported here is per point, ``sqrt(mean |r|^2)`` over inliers, the same figure
``cv2.calibrateCamera`` returns (mrcal's own ``rms_reproj_error__pixels`` is per coordinate).

Example (see tests/test_calib_intrinsics.py for real data):
    >>> from calib.intrinsics.board import parse_board
    >>> board = parse_board("acircles:4x11", 0.02)
    >>> # result = fit_intrinsics(corners_per_image, board, (640, 512), "opencv5")
    >>> # result.model.write("camera.cameramodel")
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mrcal
import numpy as np

from calib.intrinsics.board import BoardSpec, board_grid_nodes, grid_observations
from calib.intrinsics.detect import detect_images
from calib.intrinsics.lensmodels import resolve_lensmodel
from calib.intrinsics.uncertainty import UncertaintyGrid, uncertainty_grid
from ceilnav.errors import CeilnavError

MIN_IMAGES = 3


@dataclass
class IntrinsicsResult:
    """The outcome of an intrinsics calibration.

    model:            mrcal.cameramodel holding the solve's optimization_inputs.
    lensmodel:        mrcal lens model name; intrinsics (Nintrinsics,) in mrcal order.
    image_size:       (width, height).
    rms_px:           per-point RMS reprojection error over inliers, pixels.
    n_points:         board points observed (all images); n_outliers: of them rejected by mrcal.
    image_paths:      the images used, in order (labels when fitted from corners).
    per_image_rms_px: (Nimages,) per-point RMS residual of each image over its inliers.
    residuals_px:     list of (N, 2) residuals (projected minus observed; NaN where unseen).
    inliers:          list of (N,) bool, True for a point seen and kept.
    observed_px:      list of (N, 2) detections the fit used.
    failed:           images in which the board was not found.
    uncertainty:      projection uncertainty over the image (None when not computed).
    rms_stage_px:     per-point RMS after each stage, for the report.
    """

    model: mrcal.cameramodel
    lensmodel: str
    intrinsics: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    n_points: int
    n_outliers: int
    image_paths: list[str]
    per_image_rms_px: np.ndarray
    residuals_px: list[np.ndarray]
    inliers: list[np.ndarray]
    observed_px: list[np.ndarray]
    failed: list[str] = field(default_factory=list)
    uncertainty: UncertaintyGrid | None = None
    rms_stage_px: dict[str, float] = field(default_factory=dict)

    @property
    def focal_px(self) -> tuple[float, float]:
        return float(self.intrinsics[0]), float(self.intrinsics[1])

    @property
    def principal_point_px(self) -> tuple[float, float]:
        return float(self.intrinsics[2]), float(self.intrinsics[3])

    def worst_images(self, n: int = 5) -> list[tuple[str, float]]:
        """The n images with the largest per-image RMS, worst first."""
        order = np.argsort(-self.per_image_rms_px)[:n]
        return [(self.image_paths[i], float(self.per_image_rms_px[i])) for i in order]


def _rms_per_point(optimization_inputs, x) -> float:
    r = mrcal.measurements_board(optimization_inputs, x=x)  # (Ninliers, 2), unit weights
    return float(np.sqrt(np.sum(r**2) / max(1, len(r))))


def _board_residual_grid(optimization_inputs, x) -> np.ndarray:
    """(Nobs, H, W, 2) board measurements (the first block of x), zero at outliers."""
    shape = optimization_inputs["observations_board"].shape[:-1] + (2,)
    return np.asarray(x[: int(np.prod(shape))]).reshape(shape)


def _expand_intrinsics(intrinsics_core: np.ndarray, lensmodel: str, rng) -> np.ndarray:
    """(1, 4) core -> (1, Nintrinsics): tiny random distortions, as mrcal-calibrate-cameras does."""
    n_new = mrcal.lensmodel_num_params(lensmodel) - intrinsics_core.shape[-1]
    new = (rng.random((1, n_new)) - 0.5) * 2e-6
    if lensmodel.startswith("LENSMODEL_OPENCV") and int(lensmodel[16:]) >= 8:
        new[:, 5:8] *= 1e-3  # keep the rational denominator ~1 (no 0/0 scale)
    return np.concatenate([intrinsics_core, new], axis=-1)


def _seed(observations, indices_frame_camera, imagersizes, spacing, focal_guesses):
    """Stages 1-3 for each focal guess; returns the best (intrinsics_core, rt_ref_frame, rms)."""
    ifcc = np.concatenate([indices_frame_camera, indices_frame_camera[:, 1:] - 1], axis=1)
    best = None
    for f in focal_guesses:
        try:
            intr, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
                imagersizes=imagersizes, focal_estimate=f, indices_frame_camera=indices_frame_camera,
                observations=observations, object_spacing=spacing)
            common = dict(intrinsics=intr, rt_cam_ref=rt_cam_ref, rt_ref_frame=rt_ref_frame,
                          observations_board=observations,
                          indices_frame_camintrinsics_camextrinsics=ifcc,
                          lensmodel="LENSMODEL_STEREOGRAPHIC", imagersizes=imagersizes,
                          do_optimize_intrinsics_distortions=False,
                          do_optimize_calobject_warp=False, calibration_object_spacing=spacing,
                          do_apply_outlier_rejection=False, do_apply_regularization=False,
                          verbose=False)
            mrcal.optimize(**common, do_optimize_intrinsics_core=False)
            stats = mrcal.optimize(**common, do_optimize_intrinsics_core=True)
        except Exception:  # a hopeless focal guess can make the seed's PnP or the solve fail
            continue
        rms = _rms_per_point(common, stats["x"])
        if np.isfinite(rms) and (best is None or rms < best[2]):
            best = (intr.copy(), rt_ref_frame.copy(), rms)
    if best is None:
        raise CeilnavError("the calibration seed failed for every focal guess; pass a focal "
                           "length estimate (pixels)")
    return best, ifcc


def fit_intrinsics(corners_px, board: BoardSpec, image_size, model: str = "opencv8", *,
                   focal_estimate_px: float | None = None, outlier_rejection: bool = True,
                   board_warp: bool = False, spline_nx: int = 12,
                   uncertainty_distance_m: float | None = np.inf,
                   uncertainty_grid_n: tuple[int, int] = (16, 13), image_paths=None,
                   seed: int = 0) -> IntrinsicsResult:
    """Fit a lens model to board detections (list of (N, 2), NaN rows unseen) of one camera.

    model: short name (opencv4/5/8/12, splined) or a mrcal LENSMODEL_* name.
    focal_estimate_px: seed focal length; None tries 0.5, 1 and 2 image widths.
    uncertainty_distance_m: distance of the points for the uncertainty map (inf: at infinity;
        None: skip it).
    """
    resolve_lensmodel(model, image_size, 1000.0, spline_nx=spline_nx)  # a bad name fails here
    corners_px = [np.asarray(c, float).reshape(board.n_points, 2) for c in corners_px]
    if len(corners_px) < MIN_IMAGES:
        raise CeilnavError(f"only {len(corners_px)} usable board image(s); need at least {MIN_IMAGES}")
    w, h = (int(v) for v in image_size)
    labels = [str(p) for p in image_paths] if image_paths is not None else \
        [f"image{k:03d}" for k in range(len(corners_px))]
    observations = np.stack([grid_observations(board, c) for c in corners_px])  # (Nobs, H, W, 3)
    seen_in = observations[..., 2] > 0
    n_obs = len(observations)
    indices_frame_camera = np.stack([np.arange(n_obs), np.zeros(n_obs)], -1).astype(np.int32)
    imagersizes = np.array([[w, h]], np.int32)
    guesses = [focal_estimate_px] if focal_estimate_px else [0.5 * w, 1.0 * w, 2.0 * w]

    (core, rt_ref_frame, rms_seed), ifcc = _seed(observations, indices_frame_camera, imagersizes,
                                                  board.spacing_m, guesses)
    lensmodel = resolve_lensmodel(model, (w, h), float(np.mean(core[0, :2])), spline_nx=spline_nx)
    splined = lensmodel.startswith("LENSMODEL_SPLINED")
    rng = np.random.default_rng(seed)
    inputs = dict(intrinsics=_expand_intrinsics(core, lensmodel, rng), rt_cam_ref=np.zeros((0, 6)),
                  rt_ref_frame=rt_ref_frame, points=None, observations_board=observations,
                  indices_frame_camintrinsics_camextrinsics=ifcc, observations_point=None,
                  indices_point_camintrinsics_camextrinsics=None, lensmodel=lensmodel,
                  imagersizes=imagersizes, calobject_warp=None,
                  do_optimize_intrinsics_core=not splined, do_optimize_intrinsics_distortions=True,
                  do_optimize_extrinsics=False, do_optimize_frames=True,
                  do_optimize_calobject_warp=False, calibration_object_spacing=board.spacing_m,
                  do_apply_outlier_rejection=outlier_rejection, do_apply_regularization=True,
                  verbose=False, imagepaths=labels)
    stats = mrcal.optimize(**inputs)
    stages = {"stereographic core": rms_seed, "full model": _rms_per_point(inputs, stats["x"])}
    if board_warp:
        inputs.update(calobject_warp=np.zeros(2), do_optimize_calobject_warp=True)
        stats = mrcal.optimize(**inputs)
        stages["full model + board warp"] = _rms_per_point(inputs, stats["x"])

    cameramodel = mrcal.cameramodel(optimization_inputs=inputs, icam_intrinsics=0)
    x = stats["x"]
    r_grid = _board_residual_grid(inputs, x)  # (Nobs, H, W, 2)
    kept_grid = inputs["observations_board"][..., 2] > 0
    nodes = board_grid_nodes(board)
    residuals, inliers, per_image = [], [], np.zeros(n_obs)
    for k in range(n_obs):
        kept = kept_grid[k, nodes[:, 0], nodes[:, 1]]
        r = np.where(np.isfinite(corners_px[k]), r_grid[k, nodes[:, 0], nodes[:, 1]], np.nan)
        residuals.append(r)
        inliers.append(kept)
        per_image[k] = np.sqrt(np.sum(r[kept] ** 2) / kept.sum()) if kept.any() else np.nan
    n_points = int(seen_in.sum())
    n_outliers = int(np.count_nonzero(seen_in & ~kept_grid))
    result = IntrinsicsResult(
        model=cameramodel, lensmodel=lensmodel, intrinsics=inputs["intrinsics"][0].copy(),
        image_size=(w, h), rms_px=_rms_per_point(inputs, x), n_points=n_points,
        n_outliers=n_outliers, image_paths=labels, per_image_rms_px=per_image,
        residuals_px=residuals, inliers=inliers, observed_px=corners_px, rms_stage_px=stages)
    if uncertainty_distance_m is not None:
        sigma = float(np.std(mrcal.measurements_board(inputs, x=x)))  # per coordinate, inliers
        result.uncertainty = uncertainty_grid(cameramodel, uncertainty_distance_m,
                                              uncertainty_grid_n, observed_pixel_uncertainty=sigma)
    return result


def calibrate_intrinsics(image_paths, board: BoardSpec, model: str = "opencv8", *, jobs: int = 2,
                         progress: bool = True, **fit_options) -> IntrinsicsResult:
    """Detect the board in every image, skip those where it is not found, fit (see fit_intrinsics)."""
    image_paths = [str(p) for p in image_paths]
    if not image_paths:
        raise CeilnavError("no images given")
    resolve_lensmodel(model, (640, 480), 1000.0)  # fail on a bad model name before detecting
    det = detect_images(image_paths, board, jobs=jobs, progress=progress)
    if len(det.paths) < MIN_IMAGES:
        raise CeilnavError(f"board {board} found in {len(det.paths)} of {len(image_paths)} image(s); "
                           f"need at least {MIN_IMAGES}")
    result = fit_intrinsics(det.corners_px, board, det.image_size, model, image_paths=det.paths,
                            **fit_options)
    result.failed = det.failed
    return result
