# Settings of the survey: `survey solve|detect|simulate|demo --config sample_configs/survey.yaml`.
# One section per command; every key is optional, flags given on the command line win, and
# `survey solve --print-config` (etc.) shows the effective settings. Unknown keys are an error.
# The detector's own settings are a file of their own (sample_configs/detector.yaml), named here
# or given with --detector-config.
format: ceilnav.survey-config
version: 1

solve:
  detector_config: null        # detector settings file when no --detections is given
                               #   (null: sizes measured on a sample of the frames)
  jobs: null                   # detection processes (null: one per core)
  sigma_px: 0.3                # detection centre sigma, px (a sigma_px column wins per detection)
  sigma_theta_deg: 0.5         # image-angle sigma of a detection, degrees
  odometry_alpha: [0.002, 0.0005, 0.0004, 0.0001]
                               # Probabilistic Robotics odometry noise a1..a4
  odometry_inflate: 1.0        # scale of the odometry covariance in the bundle adjustment
  huber_k: 3.0                 # Huber threshold on the whitened detection residual norm
  outlier_p: 1.0e-4            # verification gate: chi-square tail probability, 3 dof
  min_observations: 3          # detections a cross needs to be kept
  merge_m: 0.05                # crosses this close ...
  merge_deg: 2.0               # ... and this parallel are merged
  max_rounds: 5                # solve / verify rounds
  max_iterations: 50           # Levenberg-Marquardt iterations per solve
  anchor_sigma_xy: 1.0e-4      # m: prior sigma of anchors without a covariance of their own
  anchor_sigma_theta_deg: 0.01 # degrees
  align_tol_m: 0.25            # matching the survey to anchors / an existing map
  align_tol_deg: 3.0
  unseen_margin_px: 40.0       # an existing cross this far inside an image is expected
  refine_existing: false       # with --map: the existing crosses move (priors)
  pose_covariances: false      # with --poses: fill the covariance columns
  refine_calib: false          # also refine the calibration (with --calib-out; see docs/survey.md)

detect:
  detector_config: null        # detector settings file (sample_configs/detector.yaml); null:
                               #   sizes and polarity measured on a sample of the frames
  jobs: null                   # detection processes (null: one per core)

simulate:
  seed: 0
  fps: 5.0                     # frames per second
  mirrored: false              # a flipped image
  jobs: null                   # rendering processes (null: one per core)

demo:
  seed: 0
