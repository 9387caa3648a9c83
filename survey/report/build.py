"""``survey report``: check a map against a drive with the runtime localizer; one HTML page.

Steps: (1) detections (given, or the detector over the drive); (2) every frame relocalized with
``ceilnav.localize.drive`` (the localizer the robot runs); (3) each 'ok' frame's detections
matched to the map crosses projected through the localizer's pose (survey.report.residuals);
(4) flags (survey.report.flags); (5) plots and the page (ceilnav.infra.report_html). With true poses
(a simulated drive) the localizer's errors are summarised too (survey.report.relocalization).

    OUTDIR/report.html          self-contained: header, tables, the plots embedded
    OUTDIR/map.png, residuals.png, observations.png, relocalization.png

Example:
    >>> # from ceilnav.formats import read_calib, read_drive, read_map
    >>> # s = build_report(read_map("map.yaml"), read_drive("drive"), read_calib("calib.yaml"),
    >>> #                  None, "report/")
    >>> # print(s.text())
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ceilnav.errors import CeilnavError
from ceilnav.formats import Calibration, Detections, Drive, Map, Poses
from ceilnav.localize.drive import DriveLocalization, localize_drive
from ceilnav.localize.localizer import LocalizerConfig
from ceilnav.infra.report_html import HtmlReport, check_report_folder

from survey.report.flags import FlagRules, flag_landmarks, high_rms_threshold, map_flags_of
from survey.report.plots import (plot_map, plot_observations, plot_relocalization,
                                 plot_residuals)
from survey.report.relocalization import Relocalization, summarize_relocalization, truth_at
from survey.report.residuals import MapResiduals, map_residuals

REPORT_FILES = ("report.html", "map.png", "residuals.png", "observations.png",
                "relocalization.png")


@dataclass(frozen=True)
class ReportOptions:
    """The localizer's settings, the residual match gate and the flag rules."""

    localizer: LocalizerConfig = LocalizerConfig()
    gate_px: float = 30.0
    gate_theta: float = np.radians(10.0)
    flags: FlagRules = FlagRules()


@dataclass
class ReportSummary:
    """What the report found; ``files`` are the paths written (report.html first)."""

    files: list[Path]
    relocalization: Relocalization
    residuals: MapResiduals
    flagged: dict  # id -> flags
    rms_px: float  # over all matched detections
    threshold_px: float  # the high_residual limit
    ellipse_scale: float | None
    n_detections: int
    inputs: dict = field(default_factory=dict)

    @property
    def html(self) -> Path:
        return self.files[0]

    def text(self) -> str:
        """The lines the CLI prints."""
        r = self.relocalization
        lines = [f"relocalization: {r.n_frames} frames, {r.counts['ok']} ok, "
                 f"{r.counts['ambiguous']} ambiguous, {r.counts['lost']} lost"]
        if r.has_truth:
            lines.append(f"against truth (ok frames): position RMS {1e3 * r.position_rms_m:.2f} "
                         f"mm (max {1e3 * r.position_max_m:.2f}), heading RMS "
                         f"{np.degrees(r.heading_rms_rad):.3f} deg")
        lines.append(f"residuals: {len(self.residuals.lm)} of {self.n_detections} detections "
                     f"matched, RMS {self.rms_px:.3f} px")
        if self.flagged:
            lines.append(f"flagged crosses ({len(self.flagged)}): " + ", ".join(
                f"{k} ({' '.join(v)})" for k, v in list(self.flagged.items())[:20])
                + (" ..." if len(self.flagged) > 20 else ""))
        else:
            lines.append("flagged crosses: none")
        return "\n".join(lines)


def check_report_writable(outdir, force: bool = False) -> Path:
    """Fail early (before the long run) when OUTDIR is a file or a report file exists."""
    return check_report_folder(outdir, REPORT_FILES, force, option="-o")


def build_report(lmap: Map, drive: Drive, calib: Calibration, detections: Detections | None,
                 outdir, truth: Poses | None = None, options: ReportOptions = ReportOptions(),
                 force: bool = False, progress: Callable[[str, int], None] | None = None,
                 inputs: dict | None = None,
                 localization: DriveLocalization | None = None) -> ReportSummary:
    """Relocalize every frame, compute the residuals and flags, write OUTDIR/report.html and PNGs.

    detections None: the detector runs over the drive's images. truth: true poses per frame (any
    superset of the frame times), for the error statistics. progress(step, n) is called with
    step 'detect' or 'localize' after n frames. inputs: name -> value for the page's header.
    localization: ``localize_drive(drive, calib, lmap, detections, options.localizer)`` when the
    caller has already run it (survey demo), so it is not run twice.
    """
    outdir = check_report_writable(outdir, force)
    if len(drive) == 0:
        raise CeilnavError(f"{drive.folder}: the drive has no frames")
    tick = (lambda step: (lambda n: progress(step, n))) if progress else (lambda step: None)
    if detections is None:
        from ceilnav.detect.drive import detect_drive

        detections = detect_drive(drive, calib, progress=tick("detect"))
    loc = localization
    if loc is None:
        loc = localize_drive(drive, calib, lmap, detections, options.localizer, tick("localize"))
    elif len(loc.poses) != len(drive):
        raise ValueError(f"localization has {len(loc.poses)} frames, the drive {len(drive)}")
    ok = np.array([s == "ok" for s in loc.poses.status])
    rows = detections.group_by_frame(drive.frame_times)
    res = map_residuals(calib.camera, lmap, loc.poses.xyt, ok, rows, detections.uv,
                        detections.theta, options.gate_px, options.gate_theta)
    flagged = flag_landmarks(lmap.ids, res.rms_px, res.n_obs, res.n_expected,
                             map_flags_of(lmap.extra), options.flags)
    threshold = high_rms_threshold(res.rms_px, options.flags)
    reloc = summarize_relocalization(loc.poses, loc.relocalizations, truth)
    truth_xyt = None if truth is None else truth_at(truth, drive.frame_times)
    rms = float(np.sqrt(np.mean(np.sum(res.r_px ** 2, 1)))) if len(res.r_px) else float("nan")

    page = HtmlReport("survey report", inputs=dict(inputs or {}))
    map_png, scale = plot_map(lmap, loc.poses.xyt, ok, flagged, truth_xyt)
    summary = ReportSummary([outdir / REPORT_FILES[0]], reloc, res, flagged, rms, threshold,
                            scale, len(detections), dict(inputs or {}))
    figures = [
        ("map.png", map_png,
         "The map: crosses with their 1-sigma position ellipses "
         + (f"drawn {scale:g} times larger, " if scale else "(the map has no covariances), ")
         + "the localized path (ok frames), the building frame's axes at the origin; flagged "
           "crosses circled in red."),
        ("residuals.png", plot_residuals(lmap.ids, res.rms_px, flagged, threshold, res.r_px,
                                        res.lm),
         "Left: RMS pixel residual (projected through the localizer's pose - detected) per "
         "cross, flagged crosses in red, the high_residual threshold dashed. Right: the residual "
         "components of the unflagged crosses."),
        ("observations.png", plot_observations(lmap.ids, res.n_obs, res.n_expected, flagged,
                                               options.flags.min_obs),
         "Matched detections per cross (bars) and the frames in which it projects at least 40 "
         "px inside the image (black ticks)."),
        ("relocalization.png",
         plot_relocalization(loc.poses.status, reloc, [o.n_matched for o in loc.outputs],
                             [i for i, o in enumerate(loc.outputs) if o.event == "relocalized"]),
         "The runtime localizer's status per frame (global relocalizations dotted)"
         + (" and its errors against the true poses." if reloc.has_truth
            else " and the crosses it matched per frame.")),
    ]
    _fill_page(page, summary, lmap, options, figures)
    page.write(outdir, REPORT_FILES[0], force=force)
    summary.files = [outdir / n for n in REPORT_FILES]
    return summary


def _fill_page(page: HtmlReport, s: ReportSummary, lmap: Map, options: ReportOptions,
               figures) -> None:
    r = s.relocalization
    page.heading("Summary")
    page.preformatted(s.text())
    page.heading("Relocalization (the runtime localizer, every frame)")
    page.table(["quantity", "value"], r.rows())
    page.heading("Flagged crosses")
    rules = options.flags
    page.text(f"high_residual: RMS above {s.threshold_px:.3f} px (max of "
              f"{rules.high_rms_factor:g} x the median and {rules.high_rms_floor_px:g} px); "
              f"few_observations: well in view in {rules.min_obs} frames or more but matched "
              f"fewer times; other "
              f"flags come from the map file. Match gate {options.gate_px:g} px, "
              f"{np.degrees(options.gate_theta):g} deg.")
    res = s.residuals
    idx = {lid: j for j, lid in enumerate(lmap.ids)}

    def row(lid, flags):
        j = idx[lid]
        return [lid, " ".join(flags), int(res.n_obs[j]), int(res.n_expected[j]),
                float(res.rms_px[j]), float(res.mean_px[j, 0]), float(res.mean_px[j, 1])]

    head = ["id", "flags", "n_obs", "in view", "rms (px)", "mean du (px)", "mean dv (px)"]
    if s.flagged:
        page.table(head, [row(k, v) for k, v in s.flagged.items()])
    else:
        page.text("None.")
    page.heading("Plots")
    for name, png, caption in figures:
        page.figure(name, png, caption)
    page.heading("Every cross")
    sd = np.sqrt(np.clip(lmap.cov[:, [0, 1, 2], [0, 1, 2]], 0, None))
    rows = []
    for j, lid in enumerate(lmap.ids):
        rows.append([lid, float(lmap.xyt[j, 0]), float(lmap.xyt[j, 1]),
                     float(np.degrees(lmap.xyt[j, 2])), 1e3 * float(sd[j, 0]),
                     1e3 * float(sd[j, 1]), float(np.degrees(sd[j, 2]))]
                    + row(lid, s.flagged.get(lid, []))[1:5])
    page.table(["id", "x (m)", "y (m)", "theta (deg)", "sd x (mm)", "sd y (mm)",
                "sd theta (deg)", "flags", "n_obs", "in view", "rms (px)"], rows)
