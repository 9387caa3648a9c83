"""The ``--report DIR`` of survey solve: a summary, per-cross statistics and a picture.

    DIR/summary.txt     what the command printed, plus the timings
    DIR/landmarks.csv   id, x, y, theta, n_obs, rms_px, sd_x, sd_y, sd_theta, flags
    DIR/map.png         the robot's path and the crosses, coloured by RMS residual
    DIR/report.html     all of the above on one self-contained page (ceilnav.infra.report_html)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ceilnav.formats import atomic_write_bytes, atomic_write_text
from ceilnav.formats.csvtable import format_csv
from ceilnav.infra.report_html import HtmlReport

HEADER = ["id", "x", "y", "theta", "n_obs", "rms_px", "sd_x", "sd_y", "sd_theta", "flags"]


def write_report(folder, result, force: bool = False, inputs: dict | None = None) -> None:
    """Write the report files of a SurveyResult into ``folder`` (created).

    inputs: name -> value for the HTML page's header (the command's inputs).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    text = result.summary(worst=10) + "\n" + "timings: " + ", ".join(
        f"{k} {v:.2f} s" for k, v in result.timings.items()) + "\n"
    atomic_write_text(folder / "summary.txt", text, force=force)
    m = len(result.landmark_n_obs)
    rows = []
    lm = result.map
    for j, lid in enumerate(lm.ids):
        c = lm.cov[j]
        sd = np.sqrt(np.clip(np.diag(c), 0, None)) if np.all(np.isfinite(c)) else [np.nan] * 3
        n_obs = int(result.landmark_n_obs[j]) if j < m else 0
        rms = float(result.landmark_rms_px[j]) if j < m else float("nan")
        rows.append([lid, float(lm.xyt[j, 0]), float(lm.xyt[j, 1]), float(lm.xyt[j, 2]), n_obs,
                     rms, float(sd[0]), float(sd[1]), float(sd[2]),
                     " ".join(result.flags.get(lid, []))])
    atomic_write_text(folder / "landmarks.csv", format_csv(HEADER, rows), force=force)
    png = _plot(result)
    atomic_write_bytes(folder / "map.png", png, force=force)
    page = HtmlReport("survey solve report", inputs=dict(inputs or {}))
    page.heading("Summary")
    page.preformatted(text)
    page.figure("map.png", png, "The robot's path and the crosses, coloured by their RMS "
                "reprojection residual; existing crosses not seen where the map says: red x.")
    page.heading("Crosses (landmarks.csv)")
    page.table(HEADER, rows)
    page.write(folder, "report.html", force=force, write_images=False)


def _plot(result) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 6))
    p = result.poses.xyt
    ax.plot(p[:, 0], p[:, 1], "-", color="0.7", lw=0.8, label="robot path")
    m = len(result.landmark_n_obs)
    xy = result.map.xyt[:m]
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=result.landmark_rms_px, s=18, cmap="viridis",
                    label="crosses")
    fig.colorbar(sc, ax=ax, label="RMS residual (px)")
    unseen = [j for j, lid in enumerate(result.map.ids) if "unseen" in result.flags.get(lid, [])]
    if unseen:
        u = result.map.xyt[unseen]
        ax.plot(u[:, 0], u[:, 1], "rx", label="existing, unseen")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=8)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()
