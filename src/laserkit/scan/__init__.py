"""Conveyor scanning (pickcell): profiles -> point cloud -> height map -> pieces."""
