"""Simulator: ceiling scenes, rendered camera frames, trajectories, odometry and detections."""
