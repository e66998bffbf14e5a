"""Laser projection markers (inspect): beam rigs, subject view, objective view, accuracy
bounds, rig design, wall mapping."""
