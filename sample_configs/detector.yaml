# Settings of the cross detector: `survey detect --detector-config sample_configs/detector.yaml`
# (the same option of localize, calib ceiling, calib check and survey solve, when they run the
# detector; or the key detector_config of their --config file).
format: ceilnav.detector-config
version: 1
polarity: auto          # dark crosses on a light ceiling, bright (retroreflective) on dark, or auto
arm_length_m: 0.25      # tip-to-tip size of the crosses on the ceiling, metres; with --calib the
arm_width_m: 0.05       #   pixel ranges follow from the camera; without, give arm_length_px
# arm_length_px: [24, 320]   # (min, max) tip-to-tip length in the image
# width_ratio: [0.12, 0.35]  # (min, max) arm width / length: tile-grid crossings are far thinner
# arm_width_px: [4, 40]      # (min, max) arm width in the image (default: length times ratio)
# Without this file the sizes and the polarity are measured on a sample of the drive's frames;
# `survey detect --drive DIR --print-detector-config` prints what that measures, as a file like
# this one.
threshold_offset: 30    # a pixel is marker when this many grey levels beyond its local background
min_contrast: 35        # minimum marker-to-background step along an edge profile
max_residual_px: 0.4    # RMS of edge points from the fitted outline
min_edge_fraction: 0.6  # share of edge profiles that must find an edge
border_margin_px: 2     # every arm tip this far inside the image
