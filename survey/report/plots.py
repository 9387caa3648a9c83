"""The plots of ``survey report`` (matplotlib, Agg), each returned as PNG bytes.

- ``plot_map``: the crosses (drawn with their arms), their 1-sigma position ellipses scaled up by a
  stated factor, the localized trajectory (and the true one), the building frame's axes, the
  flagged crosses circled and named.
- ``plot_residuals``: per-cross RMS pixel residual (bars, flagged in red, the flag threshold) and
  the histogram of all residual components du, dv.
- ``plot_observations``: matched detections per cross against the frames it was in view.
- ``plot_relocalization``: the localizer's status per frame and, with truth, the position and
  heading errors over the drive.
"""

from __future__ import annotations

import numpy as np

from ceilnav.infra.report_html import figure_png

FLAG_COLOUR = "tab:red"


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def nice_scale(sd_m: float, extent_m: float, target: float = 0.012) -> float:
    """A round factor (1, 2 or 5 x 10^k) that draws a typical sigma ``sd_m`` as about
    ``target`` of the map's extent."""
    if not (sd_m > 0 and np.isfinite(sd_m)):
        return 1.0
    raw = target * extent_m / sd_m
    k = np.floor(np.log10(raw))
    for m in (5.0, 2.0, 1.0):
        if m * 10 ** k <= raw:
            return float(max(m * 10 ** k, 1.0))
    return float(max(10 ** k, 1.0))


def ellipse_xy(cov2, scale: float, n: int = 40) -> np.ndarray:
    """(n, 2) points of the 1-sigma ellipse of a 2x2 covariance, times ``scale``."""
    w, v = np.linalg.eigh(cov2)
    a = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(a), np.sin(a)])  # (2, n)
    return (scale * v @ (np.sqrt(np.clip(w, 0, None))[:, None] * circle)).T


def plot_map(lmap, poses_xyt, ok, flagged: dict, truth_xyt=None, arm_m: float = 0.15) -> tuple:
    """PNG of the map and the drive; returns (png bytes, ellipse scale or None)."""
    plt = _plt()
    xyt = lmap.xyt
    lo = np.nanmin(np.vstack([xyt[:, :2], poses_xyt[ok, :2]]) if ok.any() else xyt[:, :2], 0)
    hi = np.nanmax(np.vstack([xyt[:, :2], poses_xyt[ok, :2]]) if ok.any() else xyt[:, :2], 0)
    extent = float(max(np.max(hi - lo), 1.0))
    span = np.maximum(hi - lo, 1e-3)
    fig, ax = plt.subplots(figsize=(10, float(np.clip(7.0 * span[1] / span[0] + 1.0, 4, 10))))
    if truth_xyt is not None and np.isfinite(truth_xyt).any():
        ax.plot(truth_xyt[:, 0], truth_xyt[:, 1], "--", color="0.75", lw=0.8, label="true path")
    p = np.where(ok[:, None], poses_xyt, np.nan)
    ax.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=0.8, alpha=0.7,
            label="localized path (ok frames)")
    from matplotlib.collections import LineCollection

    flag_idx = [j for j, lid in enumerate(lmap.ids) if lid in flagged]
    is_flag = np.zeros(len(xyt), bool)
    is_flag[flag_idx] = True
    arms = []  # (2M, 2, 2) segments: both arms of every cross
    for a in (xyt[:, 2], xyt[:, 2] + np.pi / 2):
        d = arm_m * np.stack([np.cos(a), np.sin(a)], -1)
        arms.append(np.stack([xyt[:, :2] - d, xyt[:, :2] + d], 1))
    arm_colour = np.where(np.r_[is_flag, is_flag], FLAG_COLOUR, "k")
    ax.add_collection(LineCollection(np.concatenate(arms), colors=list(arm_colour), lw=1.2))
    has_cov = np.all(np.isfinite(lmap.cov), axis=(1, 2))
    scale = None
    if has_cov.any():
        sd = np.sqrt(np.clip(lmap.cov[has_cov][:, [0, 1], [0, 1]], 0, None)).max(1)
        scale = nice_scale(float(np.median(sd)), extent)
        idx = np.flatnonzero(has_cov)
        rings = [ellipse_xy(lmap.cov[j, :2, :2], scale) + xyt[j, :2] for j in idx]
        ax.add_collection(LineCollection(
            rings, lw=1.0, colors=[FLAG_COLOUR if is_flag[j] else "tab:orange" for j in idx]))
        ax.plot([], [], "-", color="tab:orange", label=f"1-sigma ellipses x{scale:g}")
    ax.plot([], [], "-", color="k", label="crosses (arms to scale)")
    for j in flag_idx:
        ax.plot(*xyt[j, :2], "o", ms=16, mfc="none", mec=FLAG_COLOUR, mew=1.5)
        ax.annotate(lmap.ids[j], xyt[j, :2], xytext=(8, 8), textcoords="offset points",
                    color=FLAG_COLOUR, fontsize=8)
    if flag_idx:
        ax.plot([], [], "o", mfc="none", mec=FLAG_COLOUR, label="flagged")
    L = nice_scale(1.0, 0.1 * extent, 1.0) if extent >= 10 else (1.0 if extent >= 5 else 0.5)
    # the building frame: origin and axes of a round length
    ax.plot([L, 0, 0], [0, 0, L], "-", color="tab:green", lw=1.2)  # (also in the limits)
    ax.annotate("", xy=(L, 0), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="tab:green"))
    ax.annotate("", xy=(0, L), xytext=(0, 0), arrowprops=dict(arrowstyle="->", color="tab:green"))
    ax.text(L, 0, " x", color="tab:green", va="center")
    ax.text(0, L, " y", color="tab:green", ha="center", va="bottom")
    title = f"map: {len(lmap)} crosses; building frame axes {L:g} m (green)"
    if scale is not None:
        title += f"; ellipses 1-sigma x{scale:g}"
    ax.margins(0.04)
    ax.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title=title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return figure_png(fig), scale


def _bars(ax, x, h, colours, label=None):
    """A bar chart drawn as one collection (fast with hundreds of crosses)."""
    from matplotlib.collections import PolyCollection

    w = 0.4
    boxes = [[(xi - w, 0), (xi - w, hi), (xi + w, hi), (xi + w, 0)] for xi, hi in zip(x, h)]
    ax.add_collection(PolyCollection(boxes, facecolors=colours, edgecolors="none", label=label))
    ax.set_xlim(-1, len(x))
    ax.set_ylim(0, max(float(np.max(h)) * 1.05, 1e-3) if len(h) else 1)


def _id_ticks(ax, ids, max_labels: int = 30):
    n = len(ids)
    step = max(1, int(np.ceil(n / max_labels)))
    ax.set_xticks(np.arange(0, n, step))
    ax.set_xticklabels(ids[::step], rotation=90, fontsize=6)


def plot_residuals(ids, rms_px, flagged: dict, threshold_px: float, r_px, lm) -> bytes:
    """PNG: per-cross RMS bar chart and the histogram of the residuals of the unflagged crosses.

    r_px (K, 2) residuals, lm (K,) their map index.
    """
    plt = _plt()
    fig, (ax, axh) = plt.subplots(1, 2, figsize=(13, 4.5), gridspec_kw={"width_ratios": [1.7, 1]})
    x = np.arange(len(ids))
    col = [FLAG_COLOUR if lid in flagged else "tab:blue" for lid in ids]
    _bars(ax, x, np.nan_to_num(rms_px), col)
    ax.axhline(threshold_px, color=FLAG_COLOUR, ls="--", lw=1,
               label=f"flag threshold {threshold_px:.2f} px")
    finite = rms_px[np.isfinite(rms_px)]
    if len(finite) and finite.max() > 20 * max(np.median(finite), 1e-9):
        ax.set_yscale("log")
        ax.set_ylim(0.5 * max(finite.min(), 1e-3), 2 * finite.max())
    _id_ticks(ax, ids)
    ax.set(ylabel="RMS |projected - detected| (px)", title="residual RMS per cross")
    ax.legend(fontsize=8)
    is_flagged = np.array([lid in flagged for lid in ids], bool)
    keep = ~is_flagged[lm] if len(lm) else np.zeros(0, bool)
    r = r_px[keep]
    if len(r):
        rms = float(np.sqrt(np.mean(np.sum(r ** 2, 1))))
        axh.hist(r[:, 0], 60, alpha=0.6, label="du")
        axh.hist(r[:, 1], 60, alpha=0.6, label="dv")
        axh.set_title(f"unflagged crosses: {len(r)} detections, RMS {rms:.3f} px"
                      + (f"\n({(~keep).sum()} detections of flagged crosses not shown)"
                         if (~keep).any() else ""), fontsize=9)
        axh.legend(fontsize=8)
    axh.set(xlabel="projected - detected (px)", ylabel="count")
    fig.tight_layout()
    return figure_png(fig)


def plot_observations(ids, n_obs, n_expected, flagged: dict, min_obs: int) -> bytes:
    """PNG: matched detections per cross, and the frames in which it was in view."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(13, 3.8))
    x = np.arange(len(ids))
    col = [FLAG_COLOUR if lid in flagged else "tab:blue" for lid in ids]
    _bars(ax, x, n_obs, col, label="matched detections")
    ax.plot(x, n_expected, "_", color="k", ms=7, mew=1.5, label="frames well in view")
    ax.axhline(min_obs, color=FLAG_COLOUR, ls="--", lw=1, label=f"min_obs {min_obs}")
    _id_ticks(ax, ids)
    ax.set(ylabel="count", title="observations per cross")
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return figure_png(fig)


STATUS_COLOURS = {"ok": "tab:green", "ambiguous": "tab:orange", "lost": "tab:red"}


def plot_relocalization(status, reloc, n_matched, relocalized=()) -> bytes:
    """PNG: status per frame, and the errors against truth (or the matched crosses per frame);
    relocalized: frame indices where global localization replaced the hypotheses (marked)."""
    plt = _plt()
    n = len(status)
    rows = 3 if reloc.has_truth else 2
    fig, axes = plt.subplots(rows, 1, figsize=(12, 1.2 + 1.7 * rows), sharex=True,
                             gridspec_kw={"height_ratios": [0.35] + [1] * (rows - 1)})
    st = np.array(status)
    names = {"ok": "green", "ambiguous": "orange", "lost": "red"}
    from matplotlib.colors import ListedColormap

    code = np.select([st == s for s in STATUS_COLOURS], range(len(STATUS_COLOURS)), 0)
    axes[0].imshow(code[None, :], aspect="auto", interpolation="nearest", vmin=0, vmax=2,
                   cmap=ListedColormap(list(STATUS_COLOURS.values())),
                   extent=(-0.5, n - 0.5, 0, 1))
    counts = ", ".join(f"{s} {int((st == s).sum())} ({names[s]})" for s in STATUS_COLOURS)
    axes[0].set(yticks=[], xlim=(-0.5, n - 0.5), title=f"localizer status per frame: {counts}")
    if reloc.has_truth:
        axes[1].plot(1e3 * reloc.err_xy_m, ".", ms=2)
        axes[1].set(ylabel="position error (mm)", yscale="log")
        axes[2].plot(np.degrees(reloc.err_theta), ".", ms=2)
        axes[2].set(ylabel="heading error (deg)")
    else:
        axes[1].plot(n_matched, ".", ms=2)
        axes[1].set(ylabel="crosses matched")
    for k, f in enumerate(relocalized):
        for ax in axes[1:]:
            ax.axvline(f, color="tab:purple", lw=0.8, ls=":",
                       label="global relocalization" if k == 0 and ax is axes[1] else None)
    if len(relocalized):
        axes[1].legend(fontsize=7, loc="upper right")
    axes[-1].set(xlabel="frame")
    fig.tight_layout()
    return figure_png(fig)
