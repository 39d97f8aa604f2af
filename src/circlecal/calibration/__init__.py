"""Calibration: pose and camera estimation."""
