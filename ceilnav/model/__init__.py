"""The planar camera/marker model: the one place the measurement is written.

- ``camera``: ``Camera.project`` (robot pose, cross -> pixel and symmetric image angle), its
  inverse ``unproject`` and gradients; the mount and tilt; mirroring.
- ``se2``, ``angles``: planar poses; angles modulo 2 pi and modulo pi/2.
- ``odometry``: relative motion and the odometry noise model.
- ``observations``, ``factors``: a detection in the robot's frame; the planar cross factor and
  the planar relative-pose algebra (``planar_between``) the odometry factor shares.
- ``seed``: the reference derivation's closed forms (docs/conventions.md).
- ``calib_params``: the calibration's parameter vector and ``camera_from_params``.

Nothing is imported here: ``from ceilnav.model.camera import Camera``.
"""
