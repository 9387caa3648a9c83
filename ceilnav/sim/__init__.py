"""Simulator: ceiling scenes, rendered camera frames, trajectories, odometry, detections, and
calibration bays (``bay``)."""
