"""Localization against a map of identical crosses.

- ``pose_from_crosses``: pose from one or two identified crosses (the four-fold ambiguity).
- ``pair_index``, ``global_localization``: a kidnapped robot, by indexing pairs of crosses.
- ``localizer``: the runtime ``Localizer`` (iterated EKF over hypotheses; compiled ``_kernels``).
- ``config``: the localizer's settings file; ``drive``: ``make_localizer``, ``localize_drive``.
- ``map_matching``: projected crosses matched to detections.

    >>> from ceilnav.localize import make_localizer
    >>> make_localizer.__module__
    'ceilnav.localize.drive'
"""

from ceilnav._lazy import lazy_exports

__getattr__, __dir__ = lazy_exports(__name__, {
    "Localizer": "ceilnav.localize.localizer",
    "LocalizerConfig": "ceilnav.localize.localizer",
    "LocalizerOutput": "ceilnav.localize.localizer",
    "GlobalLocalizer": "ceilnav.localize.global_localization",
    "GlobalLocalizationConfig": "ceilnav.localize.global_localization",
    "make_localizer": "ceilnav.localize.drive",
    "localize_drive": "ceilnav.localize.drive",
})
