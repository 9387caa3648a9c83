"""``survey solve --refine-calib``: the calibration refined jointly with the survey's map.

After the survey's bundle adjustment (survey.solve.ba) has converged with the given calibration,
one Levenberg-Marquardt runs over every free pose, cross and depth (``x``, F columns, sparse) and
the calibration parameters that a survey can see (``c``, P columns, dense):

    f_px (k = f / h at the crosses' depths: the map's scale, pinned by anchors), cx, cy,
    mount.x, mount.y, mount.theta, tilt.roll, tilt.pitch     (ceilnav.model.calib_params)

Only the detection rows depend on ``c``; their columns ``dr/dc`` (3K, P) are central finite
differences of ``detection_residuals`` through cameras from ``camera_from_params`` (steps
``calib_params.step_of``). With the robust row weights W of the BA's linearisation,

    H_xx = J_x^T W J_x (sparse),  H_xc = J_x^T W J_c (F, P),  H_cc = J_c^T W J_c (P, P)

and the damped step solves ``[A_xx H_xc; H_cx A_cc] [dx; dc] = -[g_x; g_c]`` with
``A = H + lambda diag(H)`` by a Schur complement: one sparse factorisation of A_xx per try,
solved for the P + 1 right-hand sides ``[g_x, H_xc]``, then

    S_lambda = A_cc - H_xc^T A_xx^-1 H_xc,   dc = -S_lambda^-1 (g_c - H_xc^T A_xx^-1 g_x),
    dx = -A_xx^-1 (g_x + H_xc dc)

(ceilnav.estimation.sparse_schur, the linear-solver part of the estimation core's
Levenberg-Marquardt driver, ceilnav.estimation.lm). Damping: from lambda = 1e-5, tenfold up on a
failed step, tenfold down (to 1e-12 at least) on a kept one; a step must keep every depth > 0.

Observability: at lambda = 0, ``S = H_cc - H_xc^T H_xx^-1 H_xc`` is the calibration's marginal
information with poses, crosses and depths marginalised (the gauge is the graph's: anchors or the
first pose). Before the refinement and again at its solution, the parameters whose marginal sigma
exceeds their scale (calib_params.SCALE) are fixed at the given calibration's values, one at a
time in calib_params.FIX_ORDER (ceilnav.estimation.observability.undetermined, as `calib
ceiling` does), and reported as not observable with the reason (``EXPLAIN``); the others get
the marginal sigmas of S at the solution. The map's covariances stay those of the survey given the refined calibration.

Example:
    ref = refine_calibration(camera, res.graph, res.poses.xyt, res.map.xyt[:m], res.depth)
    ref.camera, ref.sigmas, ref.not_observable, ref.cost_before, ref.cost_after
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ceilnav.estimation import lm
from ceilnav.estimation.normal import normal_equations
from ceilnav.estimation.observability import marginal_covariance, undetermined
from ceilnav.estimation.sparse_schur import DampedSchur, SchurSystem
from ceilnav.model.calib_params import camera_from_params, params_from_camera, step_of
from ceilnav.model.camera import Camera
from survey.solve.ba import _Linearizer, apply_step, total_cost
from survey.solve.graph import Graph
from survey.solve.residuals import detection_residuals

# the calibration parameters a survey refines, in column order
SURVEY_NAMES = ("f_px", "cx", "cy", "mount.x", "mount.y", "mount.theta", "tilt.roll",
                "tilt.pitch")

_PP = ("kept at the calibration's value: with one ceiling height the principal point trades off "
       "exactly against the mount offset (mount.x, y then carry the effective offset, exact for "
       "localization)")
_MOUNT = ("not observable: without turns in the drive the camera's offset on the robot is "
          "indistinguishable from the robot's position; turn the robot (in place or on curves) "
          "under the crosses")
_TILT = ("kept at the calibration's value: the drive does not resolve the tilt (it trades off "
         "with the principal point and the mount offset)")
EXPLAIN = {
    "f_px": "kept at the calibration's value: nothing in the survey fixes its scale k = f/h; "
            "give --anchors (or --map) with known positions",
    "cx": _PP, "cy": _PP, "mount.x": _MOUNT, "mount.y": _MOUNT,
    "mount.theta": "not observable: the camera's yaw on the robot needs driving with odometry "
                   "(translation) under the crosses",
    "tilt.roll": _TILT, "tilt.pitch": _TILT,
}


@dataclass
class RefinedCalibration:
    """The refined camera, what the drive determined (sigmas) and what it did not (and why).

    values: every name of SURVEY_NAMES -> its value (the fixed ones at the input's value);
    estimated: the names that were refined, the order of ``covariance`` (P', P');
    sigmas: name -> marginal standard deviation (None for the fixed), plus ``k_px_per_m``;
    sigmas_start: the same at the start (the given calibration), before fixing anything;
    poses (N, 3), landmarks (M, 3), depth (M,) or None, det_residuals (K, 3): the joint solution.
    """

    camera: Camera
    start: Camera
    values: dict
    estimated: list
    covariance: np.ndarray
    sigmas: dict
    sigmas_start: dict
    not_observable: dict
    cost_before: float
    cost_after: float
    iterations: int
    converged: bool
    poses: np.ndarray
    landmarks: np.ndarray
    depth: np.ndarray | None
    det_residuals: np.ndarray
    history: list = field(default_factory=list)
    rms_px: tuple = (np.nan, np.nan)  # RMS pixel residual (before, after)
    passes: list = field(default_factory=list)  # per pass: detections, rms_px, cost (calib_stage.py)

    def changes(self) -> dict:
        """name -> (start value, refined value), in calib.yaml units."""
        p0 = params_from_camera(self.start)
        return {n: (p0[n], self.values[n]) for n in SURVEY_NAMES}

    def summary(self) -> str:
        """Lines for the survey's summary: the refined parameters with sigmas, the fixed ones."""
        deg = ("mount.theta", "tilt.roll", "tilt.pitch")
        parts = []
        for n, (a, b) in self.changes().items():
            if n not in self.estimated:
                continue
            s = self.sigmas[n]
            if n in deg:
                parts.append(f"{n} {np.degrees(b):.4f} deg (+-{np.degrees(s):.4f}, was "
                             f"{np.degrees(a):.4f})")
            elif n.startswith("mount"):
                parts.append(f"{n} {1e3 * b:.2f} mm (+-{1e3 * s:.2f}, was {1e3 * a:.2f})")
            else:
                parts.append(f"{n} {b:.3f} (+-{s:.3f}, was {a:.3f})")
        k = self.camera.k_px_per_m
        sk = self.sigmas.get("k_px_per_m")
        lines = [f"calibration refined: k {k:.4f} px/m"
                 + (f" (+-{sk:.4f})" if sk is not None else "") + "; " + "; ".join(parts)]
        for i, p in enumerate(self.passes or [dict(detections=len(self.det_residuals),
                                                   rms_px=self.rms_px,
                                                   cost=(self.cost_before, self.cost_after))]):
            lines.append(f"  pass {i + 1}: {p['detections']} detections, RMS {p['rms_px'][0]:.3f}"
                         f" -> {p['rms_px'][1]:.3f} px, cost {p['cost'][0]:.6g} -> "
                         f"{p['cost'][1]:.6g}")
        if self.not_observable:
            lines.append("not observable (kept): " + ", ".join(self.not_observable))
        return "\n".join(lines)


def calibration_columns(camera: Camera, g: Graph, poses, lms, depth, names) -> np.ndarray:
    """(3K, P) d r_det / d c: central differences of the whitened detection residuals.

    The residuals are ``detection_residuals`` (rows ordered as the BA's: 3 per detection) at
    cameras ``camera_from_params(camera, mirrored, {name: value +- step})``.
    """
    p0 = params_from_camera(camera)
    out = np.empty((3 * g.n_detections, len(names)))
    for c, n in enumerate(names):
        h = step_of(n, p0[n])
        r = []
        for s in (1.0, -1.0):
            cam = camera_from_params(camera, camera.mirrored, {n: p0[n] + s * h})
            r.append(detection_residuals(cam, poses, lms, g.det_pose, g.det_lm, g.det_uv,
                                         g.det_theta, g.det_sigma_px, g.det_sigma_theta, depth,
                                         jacobians=False).ravel())
        out[:, c] = (r[0] - r[1]) / (2 * h)
    return out


class _Joint(SchurSystem):
    """The joint normal equations at one linearisation point (see the module doc): a
    SchurSystem over the free poses, crosses and depths (x) and the named parameters (c), with
    the gradient ``g = [g_x, g_c]``."""

    def __init__(self, lin: _Linearizer, camera, g, poses, lms, depth, names):
        r, J, _, w = lin.linearize(camera, poses, lms, depth)
        Jc = np.zeros((len(r), len(names)))
        Jc[:3 * g.n_detections] = calibration_columns(camera, g, poses, lms, depth, names)
        WJc = w[:, None] * Jc
        super().__init__(normal_equations(J, w),  # (F, F) csc
                         np.asarray(J.T @ WJc),  # (F, P)
                         Jc.T @ WJc)  # (P, P)
        self.gx = J.T @ (w * r)  # (F,)
        self.gc = Jc.T @ (w * r)  # (P,)

    @property
    def gradient(self) -> np.ndarray:
        """(F + P,) g = [g_x, g_c]."""
        return np.concatenate([self.gx, self.gc])


def _fix_undetermined(joint: _Joint, names, values) -> list:
    """The names (of ``names``) that the marginal information does not determine, in order."""
    if not names:
        return []
    idx = [SURVEY_NAMES.index(n) for n in names]
    S = joint.marginal_information()[np.ix_(idx, idx)]
    return undetermined(S, names, values)


def _refine_pass(lin: _Linearizer, g: Graph, cam_of, x0, free, cost0, damping, max_iterations,
                 rel_tol) -> lm.LMResult:
    """One Levenberg-Marquardt over the state x = (poses, crosses, depths, values) with the
    calibration parameters ``free``; values: name -> value of every SURVEY_NAMES parameter."""
    F = len(lin.free)

    def linearize(x):
        joint = _Joint(lin, cam_of(x[3]), g, *x[:3], free)
        return lm.NormalEquations(joint, joint.gradient)

    def retract(x, dx):
        p, m, d = apply_step(g, x[0], x[1], dx[:F], lin.free, x[2])
        v = dict(x[3])
        for n, dc in zip(free, dx[F:]):
            v[n] += float(dc)
        return p, m, d, v

    return lm.minimize(x0, lambda x: total_cost(cam_of(x[3]), g, *x[:3]), linearize,
                       DampedSchur(), retract, damping, max_iterations, rel_tol,
                       accept=lambda x: x[2] is None or not np.any(x[2] <= 0), cost0=cost0)


def refine_calibration(camera: Camera, g: Graph, poses, lms, depth=None,
                       names=SURVEY_NAMES, max_iterations: int = 30, rel_tol: float = 1e-10,
                       lam0: float = 1e-5) -> RefinedCalibration:
    """Refine ``names`` of ``camera`` jointly with the graph's poses (N, 3), crosses (M, 3) and
    depths (M,) or None, from a converged survey solution (see the module doc)."""
    unknown = [n for n in names if n not in SURVEY_NAMES]
    if unknown:
        raise ValueError(f"refine_calibration: {unknown} are not among {SURVEY_NAMES}")
    if camera.h_m is None:
        raise ValueError("refine_calibration needs a camera with h_m (the reference depth)")
    poses, lms = np.array(poses, float), np.array(lms, float)
    depth = None if depth is None else np.array(depth, float)
    start = camera
    values = {n: float(v) for n, v in params_from_camera(camera).items() if n in SURVEY_NAMES}
    lin = _Linearizer(g)
    cost0 = total_cost(camera, g, poses, lms, depth)
    rms0 = _rms_px(detection_residuals(camera, poses, lms, g.det_pose, g.det_lm, g.det_uv,
                                       g.det_theta, g.det_sigma_px, g.det_sigma_theta, depth,
                                       jacobians=False), g)

    def cam_of(vals):
        return camera_from_params(start, start.mirrored, vals)

    joint = _Joint(lin, camera, g, poses, lms, depth, SURVEY_NAMES)
    S_all = joint.marginal_information()
    _, sig0 = marginal_covariance(S_all, list(SURVEY_NAMES), values)
    fixed = []
    if not (len(g.prior_lm) or g.fixed_lm.any()) and "f_px" in names:
        fixed = ["f_px"]  # the map's scale is the calibration's own: nothing to refine it by
    fixed += _fix_undetermined(joint, [n for n in names if n not in fixed], values)
    history, it_total, converged = [cost0], 0, False
    cost = cost0
    damping = lm.Damping(initial=lam0, floor=1e-12)
    for _ in range(3):  # refine; re-examine at the solution; refine again without what is not
        free = [n for n in names if n not in fixed]
        res = _refine_pass(lin, g, cam_of, (poses, lms, depth, values), free, cost, damping,
                           max_iterations, rel_tol)
        poses, lms, depth, values = res.x
        cost, converged = res.cost, res.converged
        history += res.history[1:]
        it_total += res.accepted
        values["mount.theta"] = float((values["mount.theta"] + np.pi) % (2 * np.pi) - np.pi)
        joint = _Joint(lin, cam_of(values), g, poses, lms, depth, SURVEY_NAMES)
        more = _fix_undetermined(joint, free, values)
        if not more:
            break
        p0 = params_from_camera(start)
        for n in more:  # back to the given value; the map follows in the next pass
            values[n] = float(p0[n])
        fixed = fixed + more
        cost = total_cost(cam_of(values), g, poses, lms, depth)
    free = [n for n in names if n not in fixed]
    idx = [SURVEY_NAMES.index(n) for n in free]
    S = joint.marginal_information()[np.ix_(idx, idx)]
    cov, sig = marginal_covariance(S, free, values)
    cam = cam_of(values)
    sigmas = {n: (sig[n] if n in sig else None) for n in names}
    sigmas["k_px_per_m"] = sig["f_px"] / cam.h_m if "f_px" in sig else None
    not_obs = {n: EXPLAIN[n] for n in fixed}
    rd = detection_residuals(cam, poses, lms, g.det_pose, g.det_lm, g.det_uv, g.det_theta,
                             g.det_sigma_px, g.det_sigma_theta, depth, jacobians=False)
    return RefinedCalibration(cam, start, values, free, cov, sigmas, sig0, not_obs, cost0, cost,
                              it_total, converged, poses, lms, depth, rd, history,
                              (rms0, _rms_px(rd, g)))


def _rms_px(r, g: Graph) -> float:
    """RMS pixel residual of whitened detection residuals r (K, 3)."""
    px = r[:, :2] * g.det_sigma_px[:, None]
    return float(np.sqrt(np.mean(np.sum(px ** 2, 1)))) if len(px) else float("nan")


def to_calibration(given, ref: RefinedCalibration):
    """The ceilnav.formats.Calibration to write (``write_calib``) for a refined calibration.

    given: the Calibration the survey started from. The refined parameters get the survey's
    marginal sigmas; the others (and those the drive did not determine, kept at their given
    value) keep the given file's sigmas. ``not_observable`` merges the given file's entries and
    the survey's (name -> reason); ``refined_by`` records the survey's passes. f_px / h_m stay
    null when the given file has them null (only k = f/h known): k_px_per_m is the refined one.
    """
    from ceilnav.formats import Calibration

    cam = ref.camera
    sig = dict(given.sigmas)
    sig.update({n: float(s) for n, s in ref.sigmas.items() if s is not None})
    f_known = given.f_px is not None
    if not f_known:
        sig.pop("f_px", None)
    extra = dict(given.extra)
    not_obs = dict(extra.get("not_observable") or {})
    not_obs.update({n: f"survey solve --refine-calib: {why}"
                    for n, why in ref.not_observable.items()})
    extra["not_observable"] = not_obs or None
    extra["refined_by"] = {
        "tool": "survey solve --refine-calib",
        "estimated": list(ref.estimated),
        "passes": [{"detections": int(p["detections"]),
                    "rms_px": [float(p["rms_px"][0]), float(p["rms_px"][1])],
                    "cost": [float(p["cost"][0]), float(p["cost"][1])]} for p in ref.passes]}
    return Calibration(camera=cam, f_px=cam.focal_px if f_known else None, h_m=given.h_m,
                       k_px_per_m=float(cam.k_px_per_m), sigmas=sig, extra=extra)
