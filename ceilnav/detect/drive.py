"""Detect the crosses in every frame of a drive, in parallel, with progress and debug images.

``detect_drive(drive, calib)`` returns the drive's detections in the documented CSV layout
(``ceilnav.formats.Detections``: t, u, v, theta plus sigma_px and score columns). With a
calibration the detector fits the arm edges in the undistorted ceiling plane (unbiased centres
under lens distortion); without one it works in raw pixels. Without settings, the crosses' size
ranges and polarity are measured on 12 of the drive's frames first (``config_for_drive``,
``ceilnav.detect.autosize``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ceilnav.detect.autosize import sample_frames, sized_config
from ceilnav.detect.config import DetectorConfig
from ceilnav.detect.detector import detect_crosses
from ceilnav.formats import Calibration, Detections, Drive
from ceilnav.formats.atomic import atomic_write_bytes
from ceilnav.infra.parallel import process_map


def detect_drive(drive: Drive, calib: Calibration | None = None,
                 config: DetectorConfig | None = None, jobs: int | None = None,
                 progress=None, debug_dir=None) -> Detections:
    """Detections of every frame. config: the detector's settings (default: ``config_for_drive``);
    jobs: processes (default: the machine's cores; frames go in chunks of 16); progress(n) after
    each chunk; debug_dir: frames with detections drawn."""
    camera = calib.camera if calib is not None else None
    if config is None:
        config, _ = config_for_drive(drive, calib)
    n = len(drive)
    idx = list(range(n))
    size = 16
    chunks = [(drive, camera, config, idx[i:i + size], None if debug_dir is None else
               str(debug_dir)) for i in range(0, n, size)]
    if debug_dir is not None:
        Path(debug_dir).mkdir(parents=True, exist_ok=True)
    results = process_map(_detect_chunk, chunks, jobs, progress, weight=lambda c: len(c[3]),
                          describe=lambda c: f"frames {c[3][0]}-{c[3][-1]} of {drive.folder} "
                                             f"({drive.image_paths[c[3][0]].name}, ...)")
    rows = [row for chunk in results for row in chunk]
    if not rows:
        return Detections(np.zeros(0), np.zeros((0, 2)), np.zeros(0),
                          extra={"sigma_px": np.zeros(0), "score": np.zeros(0)})
    t, uv, th, sig, score = (np.array(x) for x in zip(*rows))
    return Detections(t, uv, th, extra={"sigma_px": sig, "score": score})


# arm width / length of the search a sample falls back on when base finds too few crosses
WIDE_WIDTH_RATIO = (0.06, 0.55)


def config_for_drive(drive: Drive, calib: Calibration | None = None,
                     base: DetectorConfig = DetectorConfig(),
                     k: int = 12) -> tuple[DetectorConfig, int]:
    """(settings, crosses measured): ``autosize.sized_config`` on k frames spread over the drive,
    with base, or with base's width ratios widened to ``WIDE_WIDTH_RATIO`` (arms 0.06 to 0.55 of
    the length) where base finds too few crosses; (base, 0) where neither does."""
    camera = calib.camera if calib is not None else None
    images = [drive.load_image(i) for i in sample_frames(len(drive), k)]
    config, n = sized_config(images, camera, base)
    if n == 0:
        (r0, r1), (w0, w1) = base.width_ratio, WIDE_WIDTH_RATIO
        config, n = sized_config(images, camera, base.with_(width_ratio=(min(r0, w0), max(r1, w1))))
    return (config, n) if n else (base, 0)


def describe_config(config: DetectorConfig) -> str:
    """One line: the size ranges and polarity of detector settings."""
    (l0, l1), (r0, r1) = config.arm_length_px, config.width_ratio
    return (f"crosses {l0:.0f}-{l1:.0f} px, arm width {r0:.2f}-{r1:.2f} of the length, "
            f"{config.polarity}")


def _detect_chunk(args):
    """Detections (t, uv, theta, sigma, score) rows for frames ``indices`` of a drive."""
    import cv2

    drive, camera, config, indices, debug_dir = args
    cv2.setNumThreads(1)
    rows = []
    for i, img in drive.load_images(indices):  # a recording streams them in one pass
        det = detect_crosses(img, config, camera=camera)
        t = float(drive.frame_times[i])
        rows += [(t, det.uv[k], det.theta[k], det.sigma_px[k], det.score[k])
                 for k in range(len(det))]
        if debug_dir is not None:
            out = draw_detections(img, det.uv, det.theta)
            ok, buf = cv2.imencode(".png", out)
            atomic_write_bytes(Path(debug_dir) / f"{drive.debug_name(i)}.png",
                               buf.tobytes(), force=True)
    return rows


def draw_detections(image, uv, theta, arm_px: float = 18.0) -> np.ndarray:
    """A colour copy of a grey image with each detection's centre and arm directions drawn."""
    import cv2

    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    for (u, v), th in zip(uv, theta):
        for k in range(4):
            a = th + k * np.pi / 2
            tip = (u + arm_px * np.cos(a), v + arm_px * np.sin(a))
            color = (0, 0, 255) if k == 0 else (0, 200, 0)  # red: the reported arm
            cv2.line(out, (int(round(u * 16)), int(round(v * 16))),
                     (int(round(tip[0] * 16)), int(round(tip[1] * 16))), color, 1, cv2.LINE_AA, 4)
        cv2.circle(out, (int(round(u * 16)), int(round(v * 16))), 3 * 16, (0, 255, 255), 1,
                   cv2.LINE_AA, 4)
    return out
