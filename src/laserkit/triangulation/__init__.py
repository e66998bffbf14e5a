"""Triangulation: ray-plane (laser sheet), two-view (stereo), laser-plane calibration."""
