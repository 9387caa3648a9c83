# Settings of the runtime localizer: `localize --config sample_configs/localizer.yaml ...`
# Flags override these; `localize --print-config` shows the effective settings.
format: ceilnav.localizer-config
version: 1
sigma_px: 0.3            # detection centre standard deviation, pixels (a detections.csv
                         # column sigma_px, when present, wins per detection)
sigma_theta_deg: 0.5     # detection angle standard deviation, degrees
odometry_alpha: [0.002, 0.0005, 0.0004, 0.0001]
                         # Probabilistic Robotics odometry model a1..a4:
                         # rot<-rot (rad^2/rad^2), rot<-trans (rad^2/m^2),
                         # trans<-trans (m^2/m^2), trans<-rot (m^2/rad^2)
gate_p: 1.0e-4           # association gate: chi-square tail probability, 3 dof
kidnap_frames: 3         # contradicted frames in a row before the belief is replaced anyway
ambiguity_ratio: 100     # a rival hypothesis within this likelihood ratio: 'ambiguous'
lost_sigma_xy: 0.5       # m: a position sigma above this is reported 'lost'
no_odometry_sigma_speed: 0.5    # m/s: without odometry, the robot's unknown velocity (constant
                                # over the gap): the position sigma grows by this per second
no_odometry_sigma_turn_deg: 30  # deg/s: and its unknown turn rate
