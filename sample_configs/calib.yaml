# Settings of the camera calibration: `calib intrinsics|ceiling|check --config sample_configs/calib.yaml`.
# One section per command; every key is optional, flags given on the command line win, and
# `calib ceiling --print-config` (etc.) shows the effective settings. Unknown keys are an error.
format: ceilnav.calib-config
version: 1

intrinsics:                  # calib intrinsics: the lens, from board images (mrcal)
  board: chessboard:9x6      # chessboard:COLSxROWS (inner corners), charuco:COLSxROWS (squares)
                             #   or acircles:COLSxROWS
  square: 0.03               # m: square size (chessboard, charuco) or circle spacing (acircles)
  model: opencv8             # opencv4, opencv5, opencv8, opencv12, splined or LENSMODEL_...
  dictionary: DICT_4X4_50    # ArUco dictionary of a charuco board
  marker_ratio: 0.75         # charuco marker side / square side
  focal: null                # seed focal length, px (null: try 0.5, 1 and 2 image widths)
  uncertainty_distance: .inf # m: distance of the points of the uncertainty map (.inf: infinity)
  board_warp: false          # also fit the board's deviation from flat
  jobs: 2                    # detection worker processes

ceiling:                     # calib ceiling: f/h, principal point, mount, tilt, mirroring
  intrinsics: null           # the lens (.cameramodel or calib.yaml); null: fit a pinhole
  image_size: null           # WIDTHxHEIGHT, needed without intrinsics when the images are not
                             #   the camera's
  detector_config: null      # detector settings (sample_configs/detector.yaml) when detecting
  sigma_px: 0.2              # detection centre noise at the start, px (re-estimated)
  sigma_theta_deg: 0.3       # detection angle noise at the start, degrees (re-estimated)

check:                       # calib check: localize a drive, residuals and consistency
  detector_config: null
  localizer_config: null     # sample_configs/localizer.yaml; null: defaults with the noise
                             #   calib ceiling estimated
  gate_px: 5.0               # residuals beyond this many pixels count as outliers
