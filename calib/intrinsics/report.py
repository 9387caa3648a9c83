"""What an intrinsics calibration reports: a printed summary, ``report.json`` and two PNG plots.

- ``report.json``: lens model, intrinsics, RMS (per point, px), outliers, per-image RMS, the
  images that failed detection, the uncertainty grid (pixels, worst-direction 1-sigma).
- ``residuals.png``: residual vectors (projected minus observed, scaled) at every board point over
  the image, outliers in red, and a histogram of the residual coordinates.
- ``uncertainty.png``: mrcal's projection uncertainty over the image at the chosen distance.
- ``report.html``: the summary, tables and plots on one self-contained page
  (ceilnav.infra.report_html).

Example:
    >>> # print(summary_text(result)); write_report(result, "report/", force=True)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from calib.intrinsics.fit import IntrinsicsResult
from calib.intrinsics.output import write_atomic
from ceilnav.infra.report_html import HtmlReport, check_report_folder

REPORT_FILES = ("report.json", "residuals.png", "uncertainty.png", "report.html")


def _distance_label(d: float) -> str:
    return "infinity" if not np.isfinite(d) else f"{d:g} m"


def report_dict(result: IntrinsicsResult, n_worst: int = 5) -> dict:
    """A JSON-ready dict of the result (floats, lists; infinity as the string "inf")."""
    unc = result.uncertainty
    fx, fy = result.focal_px
    cx, cy = result.principal_point_px
    out = {
        "lensmodel": result.lensmodel,
        "image_size": list(result.image_size),
        "intrinsics": [float(v) for v in result.intrinsics],
        "focal_px": [fx, fy],
        "principal_point_px": [cx, cy],
        "rms_px": result.rms_px,
        "rms_definition": "sqrt(mean over inlier points of |projected - observed|^2), pixels",
        "rms_by_stage_px": result.rms_stage_px,
        "n_images": len(result.image_paths),
        "n_points": result.n_points,
        "n_outliers": result.n_outliers,
        "failed_images": [os.path.basename(p) for p in result.failed],
        "per_image": [{"image": os.path.basename(p), "rms_px": float(r),
                       "n_inliers": int(k.sum())}
                      for p, r, k in zip(result.image_paths, result.per_image_rms_px,
                                         result.inliers)],
        "worst_images": [{"image": os.path.basename(p), "rms_px": r}
                         for p, r in result.worst_images(n_worst)],
    }
    if unc is not None:
        s = unc.stdev_px
        out["uncertainty"] = {
            "distance_m": "inf" if not np.isfinite(unc.distance_m) else unc.distance_m,
            "what": "worst-direction 1-sigma projection uncertainty, pixels",
            "observed_pixel_uncertainty_px": unc.observed_pixel_uncertainty,
            "min_px": float(s.min()), "median_px": float(np.median(s)), "max_px": float(s.max()),
            "center_px": float(s[s.shape[0] // 2, s.shape[1] // 2]),
            "grid_u_px": unc.q_px[0, :, 0].tolist(), "grid_v_px": unc.q_px[:, 0, 1].tolist(),
            "stdev_px": s.tolist(),
        }
    return out


def summary_text(result: IntrinsicsResult, n_worst: int = 5) -> str:
    """The few lines the CLI prints."""
    fx, fy = result.focal_px
    cx, cy = result.principal_point_px
    lines = [
        f"lens model: {result.lensmodel}  ({result.image_size[0]}x{result.image_size[1]})",
        f"images used: {len(result.image_paths)}; board not found in {len(result.failed)}"
        + (": " + ", ".join(os.path.basename(p) for p in result.failed) if result.failed else ""),
        f"fx, fy = {fx:.3f}, {fy:.3f} px   cx, cy = {cx:.3f}, {cy:.3f} px",
        f"distortion: {np.array2string(result.intrinsics[4:], precision=5, max_line_width=200)}"
        if len(result.intrinsics) <= 16 else
        f"distortion: {len(result.intrinsics) - 4} spline parameters",
        f"RMS reprojection error: {result.rms_px:.4f} px over {result.n_points - result.n_outliers}"
        f" points; outliers rejected: {result.n_outliers} of {result.n_points}",
        "worst images (RMS px): " + ", ".join(f"{os.path.basename(p)} {r:.4f}"
                                              for p, r in result.worst_images(n_worst)),
    ]
    if result.uncertainty is not None:
        s = result.uncertainty.stdev_px
        lines.append(f"projection uncertainty at {_distance_label(result.uncertainty.distance_m)}"
                     f" (worst-direction 1-sigma): centre {s[s.shape[0] // 2, s.shape[1] // 2]:.3f}"
                     f" px, median {np.median(s):.3f} px, max {s.max():.3f} px")
    return "\n".join(lines)


def check_report_writable(folder, force: bool = False) -> Path:
    """Fail early if a report file exists in ``folder`` and force is off (folder may not exist)."""
    return check_report_folder(folder, REPORT_FILES, force)


def _plot_residuals(result: IntrinsicsResult, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = np.concatenate(result.observed_px)  # (M, 2)
    r = np.concatenate(result.residuals_px)
    kept = np.concatenate(result.inliers)
    seen = np.all(np.isfinite(q), axis=1)
    w, h = result.image_size
    fig, (ax, axh) = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1.4, 1]})
    rin = r[kept]
    scale = 0.05 * w / max(np.percentile(np.linalg.norm(rin, axis=1), 99), 1e-9) if len(rin) else 1
    ax.quiver(q[kept, 0], q[kept, 1], r[kept, 0], r[kept, 1], angles="xy", scale_units="xy",
              scale=1.0 / scale, width=0.002, color="tab:blue")
    out = seen & ~kept
    if out.any():
        ax.plot(q[out, 0], q[out, 1], "rx", ms=5, label=f"outliers ({out.sum()})")
        ax.legend(loc="upper right")
    ax.set_xlim(0, w - 1)
    ax.set_ylim(h - 1, 0)
    ax.set_aspect("equal")
    ax.set_title(f"residuals (projected - observed), arrows x{scale:.0f}; RMS {result.rms_px:.3f} px")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    axh.hist(rin.ravel(), bins=60, color="tab:blue")
    axh.set_title(f"{result.lensmodel[10:40]}: residual coordinates")
    axh.set_xlabel("residual (px)")
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)


def _plot_uncertainty(result: IntrinsicsResult, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    unc = result.uncertainty
    w, h = result.image_size
    fig, ax = plt.subplots(figsize=(8, 6))
    u, v = unc.q_px[0, :, 0], unc.q_px[:, 0, 1]
    levels = np.linspace(0, np.percentile(unc.stdev_px, 98), 15)
    cs = ax.contourf(u, v, np.clip(unc.stdev_px, 0, levels[-1]), levels=levels, cmap="viridis")
    fig.colorbar(cs, ax=ax, label="worst-direction 1-sigma (px)")
    q = np.concatenate(result.observed_px)
    ax.plot(q[:, 0], q[:, 1], ".", ms=1, color="white", alpha=0.5)
    ax.set_xlim(0, w - 1)
    ax.set_ylim(h - 1, 0)
    ax.set_aspect("equal")
    ax.set_title(f"projection uncertainty at {_distance_label(unc.distance_m)}")
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)


def report_page(result: IntrinsicsResult, pngs: dict, inputs: dict | None = None) -> HtmlReport:
    """The HTML page: the printed summary, per-image table, uncertainty, the plots embedded.

    pngs: file name -> PNG bytes of the plots written.
    """
    d = report_dict(result)
    page = HtmlReport("calib intrinsics report", inputs=dict(inputs or {}))
    page.heading("Summary")
    page.preformatted(summary_text(result))
    page.table(["quantity", "value"], [
        ("lens model", d["lensmodel"]), ("image size", f"{d['image_size'][0]} x "
                                                       f"{d['image_size'][1]}"),
        ("intrinsics", ", ".join(f"{v:.6g}" for v in d["intrinsics"][:16])
         + (" ..." if len(d["intrinsics"]) > 16 else "")),
        ("RMS (px)", d["rms_px"]), ("points", d["n_points"]), ("outliers", d["n_outliers"]),
        ("images without a board", ", ".join(d["failed_images"]) or "none")])
    if "uncertainty" in d:
        u = d["uncertainty"]
        page.heading(f"Projection uncertainty at {_distance_label(result.uncertainty.distance_m)}")
        page.table(["worst-direction 1-sigma", "px"],
                   [("centre", u["center_px"]), ("median", u["median_px"]), ("min", u["min_px"]),
                    ("max", u["max_px"])])
    page.heading("Plots")
    captions = {"residuals.png": "Residuals (projected - observed) at every board point, "
                                 "scaled; outliers red; histogram of the residual coordinates.",
                "uncertainty.png": "mrcal's projection uncertainty over the image."}
    for name, png in pngs.items():
        page.figure(name, png, captions.get(name, name))
    page.heading("Per image")
    page.table(["image", "rms (px)", "inlier points"],
               [(p["image"], p["rms_px"], p["n_inliers"]) for p in d["per_image"]])
    return page


def write_report(result: IntrinsicsResult, folder, force: bool = False,
                 inputs: dict | None = None) -> list[Path]:
    """Write report.json, residuals.png, (with an uncertainty grid) uncertainty.png and
    report.html (inputs: name -> value for its header)."""
    folder = check_report_writable(folder, force)
    folder.mkdir(parents=True, exist_ok=True)
    text = json.dumps(report_dict(result), indent=1)
    written = [write_atomic(folder / "report.json", lambda t: Path(t).write_text(text + "\n"), force),
               write_atomic(folder / "residuals.png", lambda t: _plot_residuals(result, t), force)]
    if result.uncertainty is not None:
        written.append(write_atomic(folder / "uncertainty.png",
                                    lambda t: _plot_uncertainty(result, t), force))
    pngs = {p.name: p.read_bytes() for p in written if p.suffix == ".png"}
    page = report_page(result, pngs, inputs)
    written.append(page.write(folder, "report.html", force=force, write_images=False))
    return written
