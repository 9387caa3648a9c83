"""Detector settings measured from a drive's own frames, for a drive run without a settings file.

The default ``DetectorConfig`` accepts crosses of 24 to 320 px with arms 0.12 to 0.35 of their
length, of either polarity. Such wide ranges cost recall and time: the top-hat's square must hold
the widest cross allowed, so light panels narrower than it stay in the candidate mask and merge
with the crosses near them, and the opening can be no wider than the thinnest arm allowed, so it
leaves tile lines that the narrow ranges would erase.

``sized_config`` measures those ranges instead: it runs the wide default on a few frames spread
over the drive and keeps, from the crosses it finds there,

- ``arm_length_px``: the 2nd to 98th percentile of their tip-to-tip lengths, widened by
  ``margin`` (1.3) either side (crosses at other ceiling heights or at the image's edges are
  longer or shorter than the median one);
- ``arm_width_px`` and ``width_ratio``: the same for the arm widths and width / length (the
  widest arm allowed sets the top-hat's square, so it is measured, not length times ratio);
- ``polarity``: "dark" or "bright" when every cross found is so (else "auto").

With fewer than ``min_crosses`` (10) crosses found the base settings are returned unchanged
(``ceilnav.detect.drive.config_for_drive`` then tries a wider search).
Every other setting comes from ``base``. Why measure: the wide defaults' top-hat square must
hold the widest cross they allow, so light panels narrower than that stay in the mask and merge
with the crosses near them, and the opening can be no wider than the thinnest arm allowed; ranges
measured on the drive are narrow, so the detector is both faster and finds more
(``benchmarks/bench_detect_settings.py``, docs/performance.md: 99.8 % against the defaults'
92.5 %, at a twentieth of their time). ``tests/test_detect_autosize.py`` checks two rendered
drives against truth.

Example:
    >>> import numpy as np, cv2
    >>> img = np.full((240, 320), 200, np.uint8)
    >>> for x in (80, 240):
    ...     _ = cv2.rectangle(img, (x - 20, 116), (x + 20, 124), 40, -1)
    ...     _ = cv2.rectangle(img, (x - 4, 100), (x + 4, 140), 40, -1)
    >>> c, n = sized_config([img] * 3, min_crosses=4)
    >>> n, c.polarity, [round(v, 1) for v in c.arm_length_px]
    (6, 'dark', [31.5, 53.3])
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ceilnav.detect.config import DetectorConfig
from ceilnav.detect.detector import detect_crosses


def sized_config(images: Iterable[np.ndarray], camera=None,
                 base: DetectorConfig = DetectorConfig(), margin: float = 1.3,
                 min_crosses: int = 10) -> tuple[DetectorConfig, int]:
    """(settings, number of crosses they were measured on) from sample frames (uint8 (h, w)
    each), detected with ``base`` (and the camera, if given); see the module docstring. With
    fewer than min_crosses found: (base, 0)."""
    lengths, widths, polarity = [], [], []
    for img in images:
        det = detect_crosses(img, base, camera=camera)
        lengths.append(det.length_px)
        widths.append(det.width_px)
        polarity.append(det.polarity)
    n = int(sum(len(x) for x in lengths))
    if n < min_crosses:
        return base, 0
    L, W, pol = np.concatenate(lengths), np.concatenate(widths), np.concatenate(polarity)

    def spread(x, lo=0.0, hi=np.inf):  # the 2nd to 98th percentile, widened by margin
        a, b = np.percentile(x, [2, 98])
        return float(max(lo, a / margin)), float(min(hi, b * margin))

    length = spread(L, lo=4.0)
    kind = base.polarity
    if np.all(pol == pol[0]):
        kind = "bright" if pol[0] > 0 else "dark"
    return base.with_(arm_length_px=length, width_ratio=spread(W / L, 0.02, 0.95),
                      arm_width_px=spread(W, hi=length[1]), polarity=kind), n


def sample_frames(n_frames: int, k: int = 12) -> list[int]:
    """Indices of k frames spread evenly over a drive of n_frames (all of them if fewer).

    >>> sample_frames(100, 4), sample_frames(3)
    ([0, 33, 66, 99], [0, 1, 2])
    """
    if n_frames <= k:
        return list(range(n_frames))
    return [int(round(x)) for x in np.linspace(0, n_frames - 1, k)]
