"""Lens model names: the short names the CLI takes, resolved to mrcal's ``LENSMODEL_*`` strings.

- ``opencv4``, ``opencv5``, ``opencv8``, ``opencv12``: OpenCV's distortion models
  (mrcal ``LENSMODEL_OPENCVn``: ``fx, fy, cx, cy, k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4]]]``).
- ``splined``: ``LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=NX_Ny=NY_fov_x_deg=FOV``, mrcal's
  rich model for wide lenses. ``FOV`` comes from the stereographic seed (r = 2 f tan(theta/2), so
  the horizontal field of view is ``4 atan(W / (4 f))``) plus a margin, rounded up to a degree;
  ``NY`` keeps the knots about square: ``round(NX H / W)``.
- any full ``LENSMODEL_...`` name mrcal knows, passed through.

Example:
    >>> resolve_lensmodel("opencv8", (640, 480), 500.0)
    'LENSMODEL_OPENCV8'
    >>> resolve_lensmodel("splined", (640, 480), 500.0)
    'LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=12_Ny=9_fov_x_deg=79'
"""

from __future__ import annotations

import math

import mrcal

from ceilnav.errors import CeilnavError

SHORT_NAMES = ("opencv4", "opencv5", "opencv8", "opencv12", "splined")


def resolve_lensmodel(name: str, image_size, focal_px: float, *, spline_nx: int = 12,
                      fov_margin: float = 1.1) -> str:
    """Short or full lens model name -> mrcal ``LENSMODEL_*`` string (see the module docstring).

    focal_px: a stereographic focal length for the lens, used only to size a splined model.
    """
    key = name.strip()
    if key.lower() in ("opencv4", "opencv5", "opencv8", "opencv12"):
        return f"LENSMODEL_OPENCV{key[6:]}"
    if key.lower() == "splined":
        w, h = image_size
        fov = math.degrees(4.0 * math.atan(w / (4.0 * focal_px))) * fov_margin
        ny = max(2, round(spline_nx * h / w))
        return (f"LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx={spline_nx}_Ny={ny}"
                f"_fov_x_deg={min(math.ceil(fov), 179)}")
    if key.startswith("LENSMODEL_"):
        try:
            mrcal.lensmodel_num_params(key)
        except Exception:
            raise CeilnavError(f"lens model {name!r}: mrcal does not know it") from None
        return key
    raise CeilnavError(f"lens model {name!r}: expected one of {', '.join(SHORT_NAMES)} "
                       "or a mrcal LENSMODEL_... name")
