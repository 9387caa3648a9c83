"""What `calib ceiling --report DIR` writes: the parameter table, plots and the check.

- ``report.md``: the parameter table (value, sigma; "fixed" and the reason for what the data do
  not determine), the mirroring and its cost ratio, the residual statistics, and the check
  (calib/check.py) when given.
- ``report.json``: the same, machine-readable, plus the parameter covariance.
- ``residuals.png``: pixel residuals (projected - detected) over the image as vectors, their
  scatter, and histograms of u, v and the angle residual.
- ``trajectory.png``: the estimated robot path over the known crosses.
- ``report.html``: all of the above on one self-contained page (ceilnav.infra.report_html).

Every file is written atomically and an existing one is only replaced with ``force``.

Example:
    >>> # paths = write_report(cal, "report/", force=True, check=check_result, known_map=bay)
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from ceilnav.formats.atomic import atomic_write_bytes, atomic_write_text
from ceilnav.infra.report_html import HtmlReport, check_report_folder

from calib.ceiling.calibrate import CeilingCalibration

REPORT_FILES = ("report.md", "report.json", "residuals.png", "trajectory.png", "report.html")


def check_report_writable(folder, force: bool = False) -> Path:
    """Fail early (before a long run) when a report file exists and force is off."""
    return check_report_folder(folder, REPORT_FILES, force)


def report_dict(cal: CeilingCalibration, check=None) -> dict:
    """A JSON-ready summary of the calibration (and of the check)."""
    r = np.linalg.norm(cal.residuals_px, axis=1)
    out = {
        "parameters": {name: {"value": value, "sigma": sigma}
                       for name, value, sigma in _values(cal)},
        "not_observable": cal.not_observable,
        "mirrored": cal.mirrored,
        "mirror_cost_ratio": cal.mirror_cost_ratio,
        "estimated": cal.estimated,
        "covariance": cal.covariance.tolist(),
        "detections": {"total": cal.n_detections, "used": int(len(cal.det_frame))},
        "residuals_px": {"rms": cal.rms_px, "p50": float(np.percentile(r, 50)),
                         "p90": float(np.percentile(r, 90)), "p99": float(np.percentile(r, 99)),
                         "max": float(r.max())},
        "noise_estimated": {"sigma_px": cal.sigma_px, "sigma_theta_rad": cal.sigma_theta},
        "warnings": cal.warnings,
    }
    if check is not None:
        out["check"] = check.to_dict()
    return out


def _values(cal: CeilingCalibration):
    p = cal.params
    rows = [("k_px_per_m", cal.k_px_per_m), ("f_px", cal.f_px), ("h_m", cal.h_m)]
    rows += [(n, p.get(n)) for n in ("cx", "cy", "mount.x", "mount.y", "mount.theta", "mount.z",
                                     "tilt.roll", "tilt.pitch")]
    rows.append(("odometry_scale", cal.odometry_scale))
    return [(n, None if v is None else float(v), cal.sigmas.get(n)) for n, v in rows]


def report_markdown(cal: CeilingCalibration, check=None) -> str:
    lines = ["# calib ceiling report", "", "| parameter | value | sigma |", "| --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in cal.table_rows()]
    lines += ["", f"Detections used: {len(cal.det_frame)} of {cal.n_detections}; reprojection "
                  f"RMS {cal.rms_px:.3f} px; estimated noise {cal.sigma_px:.3f} px, "
                  f"{np.degrees(cal.sigma_theta):.3f} deg.", ""]
    if cal.not_observable:
        lines += ["## Not determined by this drive", ""]
        lines += [f"- `{n}`: {why}" for n, why in cal.not_observable.items()] + [""]
    if cal.warnings:
        lines += ["## Warnings", ""] + [f"- {w}" for w in cal.warnings] + [""]
    if check is not None:
        lines += ["## Check (the runtime localizer with this calibration)", "",
                  "| quantity | value |", "| --- | --- |"]
        lines += [f"| {a} | {b} |" for a, b in check.rows()] + [""]
    lines += ["![residuals](residuals.png)", "", "![trajectory](trajectory.png)", ""]
    return "\n".join(lines)


def report_page(cal: CeilingCalibration, residuals_png: bytes, trajectory_png: bytes,
                check=None, inputs: dict | None = None) -> HtmlReport:
    """The HTML page: the same content as report.md, the plots embedded."""
    page = HtmlReport("calib ceiling report", inputs=dict(inputs or {}))
    page.heading("Parameters")
    page.table(["parameter", "value", "sigma"], cal.table_rows())
    page.text(f"Detections used: {len(cal.det_frame)} of {cal.n_detections}; reprojection RMS "
              f"{cal.rms_px:.3f} px; estimated noise {cal.sigma_px:.3f} px, "
              f"{np.degrees(cal.sigma_theta):.3f} deg.")
    if cal.not_observable:
        page.heading("Not determined by this drive")
        page.table(["parameter", "why"], list(cal.not_observable.items()))
    if cal.warnings:
        page.heading("Warnings")
        for w in cal.warnings:
            page.text(w, css_class="flag")
    if check is not None:
        page.heading("Check (the runtime localizer with this calibration)")
        page.table(["quantity", "value"], check.rows())
    page.heading("Plots")
    page.figure("residuals.png", residuals_png, "Pixel residuals (projected - detected) over "
                "the image (scaled), their scatter, and histograms of du, dv.")
    page.figure("trajectory.png", trajectory_png, "The estimated robot path over the known "
                "crosses.")
    return page


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    return buf.getvalue()


def _plot_residuals(cal: CeilingCalibration, uv_used) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = cal.residuals_px
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    w, h = cal.camera.image_size
    scale = 0.05 * w / max(float(np.percentile(np.linalg.norm(r, axis=1), 95)), 1e-9)
    ax[0].quiver(uv_used[:, 0], uv_used[:, 1], r[:, 0] * scale, -r[:, 1] * scale,
                 angles="xy", scale_units="xy", scale=1, width=0.002)
    ax[0].set(xlim=(0, w), ylim=(h, 0), aspect="equal", title="residuals over the image (scaled)",
              xlabel="u (px)", ylabel="v (px)")
    ax[1].plot(r[:, 0], r[:, 1], ".", ms=2)
    ax[1].set(aspect="equal", title="projected - detected (px)", xlabel="du", ylabel="dv")
    ax[2].hist(r[:, 0], 50, alpha=0.6, label="du (px)")
    ax[2].hist(r[:, 1], 50, alpha=0.6, label="dv (px)")
    ax[2].legend()
    ax[2].set(title=f"RMS {cal.rms_px:.3f} px")
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def _plot_trajectory(cal: CeilingCalibration, known_map) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 7))
    if known_map is not None and len(known_map):
        xyt = known_map.xyt
        for x, y, t in xyt:
            for a in (t, t + np.pi / 2):
                c, s = 0.1 * np.cos(a), 0.1 * np.sin(a)
                ax.plot([x - c, x + c], [y - s, y + s], "k-", lw=1.5)
    p = cal.poses
    ax.plot(p[:, 0], p[:, 1], "-", lw=1, label="robot (estimated)")
    step = max(1, len(p) // 60)
    ax.quiver(p[::step, 0], p[::step, 1], np.cos(p[::step, 2]), np.sin(p[::step, 2]),
              width=0.003, scale=30)
    ax.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title="trajectory and known crosses")
    ax.legend()
    fig.tight_layout()
    data = _png(fig)
    plt.close(fig)
    return data


def write_report(cal: CeilingCalibration, folder, force: bool = False, check=None,
                 known_map=None, inputs: dict | None = None) -> list[Path]:
    """Write the report files into ``folder`` (created); returns their paths.

    inputs: name -> value for the HTML page's header (the command's inputs).
    """
    folder = check_report_writable(folder, force)
    folder.mkdir(parents=True, exist_ok=True)
    uv_used = cal.det_uv
    paths = [folder / n for n in REPORT_FILES]
    atomic_write_text(paths[0], report_markdown(cal, check), force=force)
    atomic_write_text(paths[1], json.dumps(report_dict(cal, check), indent=2) + "\n", force=force)
    res_png, traj_png = _plot_residuals(cal, uv_used), _plot_trajectory(cal, known_map)
    atomic_write_bytes(paths[2], res_png, force=force)
    atomic_write_bytes(paths[3], traj_png, force=force)
    report_page(cal, res_png, traj_png, check, inputs).write(folder, paths[4].name, force=force,
                                                     write_images=False)
    return paths
